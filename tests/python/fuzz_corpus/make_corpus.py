"""Regenerate the fuzz corpus: a small exposure (with and without a weight extension), a
PSF, and a run directory's manifest and tile file of one tile of three groups. Run from
this directory; the files are committed."""

import json

import numpy as np
from astropy.io import fits


def exposure(name, extension=False):
    rng = np.random.default_rng(1)
    image = rng.normal(100.0, 3.0, (40, 40)).astype("float32")
    header = fits.Header()
    for key, value in [("CTYPE1", "RA---TAN"), ("CTYPE2", "DEC--TAN"), ("CRPIX1", 20.5),
                       ("CRPIX2", 20.5), ("CRVAL1", 150.0), ("CRVAL2", 2.0),
                       ("CD1_1", -2.7778e-5), ("CD1_2", 0.0), ("CD2_1", 0.0),
                       ("CD2_2", 2.7778e-5), ("GAIN", 3.1), ("EXPTIME", 565.0),
                       ("MAGZP", 24.6), ("BIAS", 100.0)]:
        header[key] = value
    hdus = [fits.PrimaryHDU(image, header=header)]
    if extension:
        hdus.append(fits.ImageHDU(np.full((40, 40), 0.1, "float32"), name="WEIGHT"))
    fits.HDUList(hdus).writeto(name, overwrite=True)


def psf(name):
    y, x = np.indices((15, 15)) - 7
    image = np.exp(-0.5 * (x**2 + y**2) / 2.0**2)
    header = fits.Header()
    header["OVERSAMP"] = 3
    fits.PrimaryHDU((image / image.sum()).astype("float32"), header=header).writeto(
        name, overwrite=True)


#: The run of the tile corpus: its fingerprint, and three tasks (the second a pair) of
#: objects 10..13 in one tile (fuzz_loaders.py uses the same).
FINGERPRINT = "0" * 64
MEMBERS = ((0, [10], 0), (1, [11, 12], 1), (2, [13], 2))


def tile(name):
    from lensmc.pipeline.checkpoint import RUN_FORMAT_VERSION
    from lensmc.pipeline.rows import plain_row
    from lensmc.record import empty_row

    lines = [json.dumps({"lensmc_tile": RUN_FORMAT_VERSION, "fingerprint": FINGERPRINT,
                         "tile": 0, "tasks": [0, 1, 2]})]
    for task, members, group in MEMBERS:
        rows = [plain_row(empty_row(m, group, len(members))) for m in members]
        record = {"task": task, "rows": rows}
        if task == 1:
            record["chains"] = {"11": [[0.1, 0.0, 0.3, 0.0, 0.0]] * 2}
        lines.append(json.dumps(record))
    with open(name, "w") as handle:
        handle.write("\n".join(lines) + "\n")


def manifest(name):
    from lensmc.pipeline.checkpoint import RunDirectory
    from lensmc.pipeline.tasks import GroupTask

    tasks = [GroupTask(0, 0, 1, (0,)), GroupTask(1, 1, 2, (1, 2)), GroupTask(2, 2, 1, (3,))]
    with open(name, "w") as handle:
        json.dump(RunDirectory(".", FINGERPRINT, None).manifest([tasks], 4), handle, indent=1)
        handle.write("\n")


if __name__ == "__main__":
    # psf_with_naxis_1e20.fits is not made here: it is a finding of the fuzzer, kept.
    exposure("exposure_plain.fits")
    exposure("exposure_with_extension.fits", extension=True)
    psf("psf_oversampled.fits")
    tile("tile_three_groups.jsonl")
    manifest("manifest_one_tile.json")
