#!/usr/bin/env python3
"""Peak memory of one worker: the same 500 objects on a 2k x 2k and on a 12k x 12k exposure.

Each exposure is a FITS file (float32, TAN WCS at 0.1"/pixel) of zeros into which 500
round exponential galaxies on a 25 x 20 grid spread over the whole image are painted, each
with a 72 x 72 patch of Gaussian noise around it (the pixels a stamp and its background
estimate read; the rest of the image is never looked at, so it costs nothing to leave it
zero and the 12k file is written in seconds). The run is MAP only, in one fresh child
process of this interpreter that opens the exposure by windows
(:func:`lensmc.pipeline.open_exposure_file`) and measures every object in 60" tiles, as a
worker does; its peak resident set (``VmHWM`` of /proc/self/status, Linux: everything the
process held, the interpreter, lensmc and the template bank included; not ``ru_maxrss``,
which Linux carries over from the parent that forked the child) is reported with the exposure's
in-memory size for comparison::

    .venv/bin/python benchmarks/worker_memory.py [--objects 500] [--json out.json]

With ``--in-memory`` the child also runs the same objects from the whole image loaded as
an array (the path the exposure took before windowed reads), for contrast.
"""

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

CHILD = r"""
import json, sys, time
import numpy as np
from astropy.table import Table
from lensmc import MeasureConfig
from lensmc.pipeline import (PSFInput, PipelineConfig, load_exposure, measure_catalogue,
                             open_exposure_file)

path, catalogue, mode = sys.argv[1], sys.argv[2], sys.argv[3]
y, x = np.mgrid[-31:32, -31:32] / 3.0
psf = np.exp(-0.5 * (x**2 + y**2) / 0.8**2)
config = MeasureConfig()
config.map_only = True
exposures = open_exposure_file(path) if mode == "windowed" else [load_exposure(path)]
start = time.perf_counter()
table = measure_catalogue(exposures, [PSFInput(image=psf / psf.sum(), oversampling=3)],
                          Table.read(catalogue), measure_config=config,
                          config=PipelineConfig(tile_size=60.0), progress=False)
# VmHWM, not ru_maxrss: Linux carries the parent's peak across exec into ru_maxrss.
status = dict(line.split(":", 1) for line in open("/proc/self/status"))
print(json.dumps({"peak_rss_mb": int(status["VmHWM"].split()[0]) / 1024,
                  "seconds": time.perf_counter() - start, "objects": len(table),
                  "flagged": int((table["FIT_FLAGS"] != 0).sum())}))
"""


def write_exposure(path, side, objects, seed):
    """A `side` x `side` float32 FITS image with `objects` galaxies on a grid over the
    whole image; returns the catalogue (OBJECT_ID, RA, DEC)."""
    import numpy as np
    from astropy.io import fits
    from astropy.table import Table
    from astropy.wcs import WCS

    wcs = WCS(naxis=2)
    wcs.wcs.ctype = ["RA---TAN", "DEC--TAN"]
    wcs.wcs.crval = [150.0, 2.0]
    wcs.wcs.crpix = [side / 2 + 0.5, side / 2 + 0.5]
    wcs.wcs.cdelt = [-0.1 / 3600, 0.1 / 3600]
    header = fits.PrimaryHDU(np.zeros((1, 1), dtype=">f4")).header
    header["NAXIS1"], header["NAXIS2"] = side, side
    header.update(wcs.to_header())
    header["ZP"], header["GAIN"], header["EXPTIME"] = 24.0, 1.0, 1.0
    text = header.tostring().encode()
    data_bytes = side * side * 4
    with open(path, "wb") as f:  # a sparse file: the zeros are not written
        f.write(text)
        f.truncate(len(text) + -(-data_bytes // 2880) * 2880)
    pixels = np.memmap(path, dtype=">f4", mode="r+", offset=len(text), shape=(side, side))
    rng = np.random.default_rng(seed)
    columns = 25
    rows = -(-objects // columns)
    step_x, step_y = side / columns, side / rows
    yy, xx = np.mgrid[-36:36, -36:36]
    ras, decs = [], []
    for k in range(objects):
        cx = int((k % columns + 0.5) * step_x)
        cy = int((k // columns + 0.5) * step_y)
        dx, dy = rng.uniform(-0.5, 0.5, 2)
        r = np.hypot(xx - dx, yy - dy)
        patch = 40.0 * np.exp(-r / 2.5) + rng.normal(0.0, 1.0, r.shape)
        pixels[cy - 36:cy + 36, cx - 36:cx + 36] = patch
        ra, dec = wcs.pixel_to_world_values(cx + dx, cy + dy)
        ras.append(float(ra))
        decs.append(float(dec))
    pixels.flush()
    del pixels
    return Table({"OBJECT_ID": np.arange(1, objects + 1), "RA": ras, "DEC": decs})


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", type=int, default=500)
    parser.add_argument("--sides", type=int, nargs="+", default=[2048, 12288])
    parser.add_argument("--in-memory", action="store_true")
    parser.add_argument("--json", metavar="FILE")
    args = parser.parse_args()
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for side in args.sides:
            image = Path(tmp) / f"exposure_{side}.fits"
            catalogue = Path(tmp) / f"catalogue_{side}.fits"
            write_exposure(image, side, args.objects, seed=1).write(catalogue)
            modes = ["windowed"] + (["in-memory"] if args.in_memory else [])
            for mode in modes:
                out = subprocess.run([sys.executable, "-c", CHILD, str(image), str(catalogue),
                                      mode], check=True, capture_output=True, text=True)
                result = json.loads(out.stdout.strip().splitlines()[-1])
                result.update(side=side, mode=mode,
                              image_float64_mb=side * side * 8 / 2**20)
                results.append(result)
                print(f"{side:6d}^2 {mode:9s}: peak RSS {result['peak_rss_mb']:7.1f} MB "
                      f"(whole image as float64: {result['image_float64_mb']:7.1f} MB), "
                      f"{result['objects']} objects ({result['flagged']} flagged) in "
                      f"{result['seconds']:.1f} s", flush=True)
            image.unlink()
    windowed = [r for r in results if r["mode"] == "windowed"]
    if len(windowed) >= 2:
        ratio = windowed[-1]["peak_rss_mb"] / windowed[0]["peak_rss_mb"]
        print(f"windowed peak RSS, largest / smallest image: {ratio:.3f} (goal <= 1.20)")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
