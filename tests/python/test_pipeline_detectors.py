"""Exposures read by windows from their files, and multi-extension (detector) exposures.

A simulated 4 x 4 grid field is measured three ways (MAP only): from in-memory arrays, from
its file read by windows, and cut into 2 x 2 detectors with 12-pixel gaps written as a MEF
(each detector with its own WCS; a weight MEF in the same layout). Read by windows the
rows are identical. On detectors, every object whose stamp lies inside one detector has the
same row: integer columns and flags exactly, the rest to the optimiser's tolerance. Its
stamp holds the same pixels; the detector's WCS differs from the whole image's only by an
integer CRPIX shift, which changes the pixel coordinates in their last bits (1e-14), and
the MAP search, started from the same point, then ends within its tolerance (1e-7 in g). An object placed in a gap comes back flagged OFF_IMAGE.
Layouts that do not match are errors naming the file and the HDU.
"""

import pickle

import numpy as np
import pytest
from astropy.io import fits
from astropy.table import Table, vstack

from lensmc.errors import InvalidArgumentError
from lensmc.pipeline import PipelineConfig, load_exposure, load_psf, measure_catalogue
from lensmc.pipeline.catalogue import PIPELINE_FLAGS
from lensmc.pipeline.detectors import open_exposure_file, open_psf_file
from lensmc.pipeline.fits_windows import FitsWindow
from lensmc.simulation import simulate_field

from pipeline_helpers import assert_tables_identical, fast, grid_config

GAP = 12


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    directory = tmp_path_factory.mktemp("detectors")
    result = simulate_field(grid_config(galaxies=16, stars=0, exposures=1), directory, seed=3)
    files = result.exposures[0]
    return directory, files, result.truth["OBJECT_ID", "RA", "DEC"]


def _cut(source, target, gap):
    """Write `source` (one image HDU) as a 2 x 2 detector MEF with `gap` pixels removed
    between the detectors; returns the detectors' (x0, y0, nx, ny) in source pixels."""
    with fits.open(source) as hdus:
        index = next(k for k, h in enumerate(hdus) if h.is_image and h.header.get("NAXIS") == 2)
        data, header = np.array(hdus[index].data), hdus[index].header
    ny, nx = data.shape
    mx, my = nx // 2, ny // 2
    boxes = [(0, 0, mx - gap // 2, my - gap // 2), (mx + gap // 2, 0, nx - mx - gap // 2, my - gap // 2),
             (0, my + gap // 2, mx - gap // 2, ny - my - gap // 2),
             (mx + gap // 2, my + gap // 2, nx - mx - gap // 2, ny - my - gap // 2)]
    out = [fits.PrimaryHDU(header=fits.Header([(k, header[k]) for k in ("GAIN", "EXPTIME",
                                                                        "ZP", "MAGZP")
                                               if k in header]))]
    for k, (x0, y0, w, h) in enumerate(boxes):
        det = header.copy()
        det["CRPIX1"] = header["CRPIX1"] - x0
        det["CRPIX2"] = header["CRPIX2"] - y0
        det["EXTNAME"] = f"DET{k + 1}"
        out.append(fits.ImageHDU(data[y0:y0 + h, x0:x0 + w], header=det))
    fits.HDUList(out).writeto(target, overwrite=True)
    return boxes


@pytest.fixture(scope="module")
def runs(sim):
    directory, files, truth = sim
    exposure = load_exposure(files.image, weight=files.weight)
    psf = load_psf(files.psf)
    # One object in the vertical gap, half-way up the first detector row.
    ny, nx = exposure.image.shape
    ra, dec = exposure.wcs.pixel_to_world_values(nx // 2 - 0.5, ny // 4)
    catalogue = vstack([truth, Table({"OBJECT_ID": [99999], "RA": [float(ra)],
                                      "DEC": [float(dec)]})])
    config = PipelineConfig(noise="weight")

    def run(exposures, psfs):
        return measure_catalogue(exposures, psfs, catalogue, measure_config=fast(),
                                 config=config, progress=False)

    boxes = _cut(files.image, directory / "mef.fits", GAP)
    _cut(files.weight, directory / "mef_weight.fits", GAP)
    mef = open_exposure_file(directory / "mef.fits", weight=directory / "mef_weight.fits")
    return {"memory": run([exposure], [psf]),
            "windowed": run(open_exposure_file(files.image, weight=files.weight), [psf]),
            "mef": run(mef, [psf] * len(mef)), "boxes": boxes, "exposure": exposure,
            "catalogue": catalogue}


def test_windowed_maps_pickle_small_and_read_only_their_window(sim):
    _, files, _ = sim
    [exposure] = open_exposure_file(files.image, weight=files.weight)
    assert isinstance(exposure.image, FitsWindow)
    assert len(pickle.dumps(exposure)) < 20_000  # the WCS and a path, not the pixels
    whole = load_exposure(files.image, weight=files.weight)
    np.testing.assert_array_equal(exposure.image[10:40, 5:70], whole.image[10:40, 5:70])
    np.testing.assert_array_equal(exposure.weight[3:9, 0:4], whole.weight[3:9, 0:4])
    copy = pickle.loads(pickle.dumps(exposure))
    np.testing.assert_array_equal(copy.image[0:5, 0:5], whole.image[0:5, 0:5])


def test_windowed_run_equals_the_in_memory_run(runs):
    assert_tables_identical(runs["memory"], runs["windowed"])


def test_detector_run_equals_the_single_image_run_away_from_edges(runs):
    one, mef, exposure = runs["memory"], runs["mef"], runs["exposure"]
    assert len(mef) == len(one) == len(runs["catalogue"])
    assert list(mef["OBJECT_ID"]) == list(one["OBJECT_ID"])
    xs, ys = exposure.wcs.world_to_pixel_values(np.asarray(one["RA"]), np.asarray(one["DEC"]))
    inside = []
    for k, (x, y) in enumerate(zip(xs, ys)):
        half = one["STAMP_SIZE"][k] // 2 + 2
        inside.append(any(x0 + half <= x < x0 + w - half and y0 + half <= y < y0 + h - half
                          for x0, y0, w, h in runs["boxes"]))
    inside = np.array(inside)
    assert inside.sum() >= 8, "too few objects away from the gaps to compare"
    for name in one.colnames:
        a, b = np.asarray(mef[name])[inside], np.asarray(one[name])[inside]
        if name in ("RA", "DEC"):  # degrees: 1e-9 deg = 4 microarcsec
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-9, err_msg=name)
        elif a.dtype.kind == "f":
            # The optimiser's convergence tolerance: measured differences are at most
            # 3e-7 in g, 2e-8 relative in flux; a misplaced pixel or WCS moves g by 1e-3.
            scale = np.nanmax(np.abs(b)) if np.any(np.isfinite(b)) else 0.0
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5 * scale, err_msg=name)
        elif "CALLS" not in name:  # the search's path, not its result, may differ
            np.testing.assert_array_equal(a, b, err_msg=name)
    assert np.all(mef["FIT_FLAGS"][inside] == one["FIT_FLAGS"][inside])
    # The object in the gap: its row is there, flagged OFF_IMAGE.
    gap_row = mef[mef["OBJECT_ID"] == 99999][0]
    assert gap_row["FIT_FLAGS"] & PIPELINE_FLAGS["OFF_IMAGE"]


def test_layouts_that_do_not_match_name_the_hdu(sim, tmp_path):
    directory, files, _ = sim
    mef = directory / "mef.fits"
    with fits.open(mef) as hdus:
        images = [h.copy() for h in hdus]
    # A weight detector with another shape.
    bad = [images[0]] + [fits.ImageHDU(h.data, header=h.header) for h in images[1:]]
    bad[3] = fits.ImageHDU(images[3].data[:-1], header=images[3].header)
    fits.HDUList(bad).writeto(tmp_path / "w_shape.fits")
    with pytest.raises(InvalidArgumentError, match=r"HDU 3 \(DET3\) has shape"):
        open_exposure_file(mef, weight=tmp_path / "w_shape.fits")
    # A weight file without one of the image's EXTNAMEs.
    renamed = [images[0]] + [fits.ImageHDU(h.data, header=h.header) for h in images[1:]]
    renamed[2].header["EXTNAME"] = "OTHER"
    fits.HDUList(renamed).writeto(tmp_path / "w_name.fits")
    with pytest.raises(InvalidArgumentError, match="EXTNAME 'DET2'"):
        open_exposure_file(mef, weight=tmp_path / "w_name.fits")
    # Unnamed HDUs are matched by order, and their number must agree.
    three = [fits.PrimaryHDU()] + [fits.ImageHDU(h.data) for h in images[1:4]]
    fits.HDUList(three).writeto(tmp_path / "w_three.fits")
    with pytest.raises(InvalidArgumentError, match="3 image HDU"):
        open_exposure_file(mef, weight=tmp_path / "w_three.fits")
    # PSFs: one for all, or one per detector.
    with fits.open(files.psf) as hdus:
        psf = [h.copy() for h in hdus if h.is_image and h.header.get("NAXIS") == 2][0]
    fits.HDUList([fits.PrimaryHDU(psf.data, header=psf.header),
                  fits.ImageHDU(psf.data, header=psf.header)]).writeto(tmp_path / "psf2.fits")
    with pytest.raises(InvalidArgumentError, match="2 image HDU"):
        open_psf_file(tmp_path / "psf2.fits", 4, image=str(mef))
    assert len(open_psf_file(files.psf, 4)) == 4


def test_cli_measures_a_detector_mef_and_names_a_bad_hdu(sim, runs, tmp_path, capsys):
    from lensmc.cli import main
    from lensmc.pipeline import read_catalogue_file

    directory, files, _ = sim
    catalogue = tmp_path / "catalogue.fits"
    runs["catalogue"].write(catalogue)
    output = tmp_path / "shear.fits"
    common = ["measure", "--image", str(directory / "mef.fits"), "--psf", str(files.psf),
              "--catalog", str(catalogue), "--fast", "--noise", "weight", "--no-progress"]
    status = main([*common, "--weight", str(directory / "mef_weight.fits"),
                   "--output", str(output)])
    assert status == 0
    table = read_catalogue_file(output)
    assert_tables_identical(table, runs["mef"])
    # A weight map with the layout of the single image, not the detectors'.
    status = main([*common, "--weight", str(files.weight), "--output", str(tmp_path / "x.fits")])
    assert status == 2
    assert "1 image HDU(s)" in capsys.readouterr().err


def test_run_directory_of_windowed_inputs_resumes_and_refuses_a_changed_file(sim, tmp_path):
    import shutil

    _, files, truth = sim
    image = tmp_path / "image.fits"
    shutil.copy(files.image, image)
    psf = load_psf(files.psf)
    run_dir = tmp_path / "run"
    catalogue = truth[:3]

    def run():
        return measure_catalogue(open_exposure_file(image), [psf], catalogue,
                                 measure_config=fast(), run_dir=run_dir, progress=False)

    first = run()
    written = {f.name: f.stat().st_mtime_ns for f in run_dir.iterdir()}
    assert_tables_identical(first, run())  # resumed: nothing measured again
    assert {f.name: f.stat().st_mtime_ns for f in run_dir.iterdir()} == written
    with fits.open(image, mode="update") as hdus:  # one pixel changes
        hdus[0].data[5, 5] += 1.0
    with pytest.raises(InvalidArgumentError, match="run_dir.*fingerprint"):
        run()


def test_detector_run_on_two_processes_with_small_tiles_gives_the_same_rows(sim, runs):
    directory, files, _ = sim
    mef = open_exposure_file(directory / "mef.fits", weight=directory / "mef_weight.fits")
    psf = load_psf(files.psf)
    table = measure_catalogue(mef, [psf] * len(mef), runs["catalogue"], measure_config=fast(),
                              config=PipelineConfig(noise="weight", tile_size=10.0),
                              workers=2, progress=False)
    assert_tables_identical(table, runs["mef"])


def test_direct_row_reads_scale_integers_and_blank_like_astropy(tmp_path):
    rng = np.random.default_rng(0)
    raw = rng.integers(-3000, 3000, size=(40, 50)).astype(np.int16)
    raw[3, 4] = -32768
    hdu = fits.PrimaryHDU(raw)
    hdu.header["BSCALE"], hdu.header["BZERO"], hdu.header["BLANK"] = 0.5, 100.0, -32768
    hdu.writeto(tmp_path / "int.fits")
    with fits.open(tmp_path / "int.fits") as hdus:
        expected = np.array(hdus[0].data, dtype=np.float64)
    assert np.isnan(expected[3, 4])
    window = FitsWindow(tmp_path / "int.fits", 0, (40, 50), "image")
    np.testing.assert_array_equal(window[0:40, 0:50], expected)
    np.testing.assert_array_equal(window[2:9, 3:11], expected[2:9, 3:11])
    assert window[7, 9] == expected[7, 9]
    np.testing.assert_array_equal(window[5, 2:6], expected[5, 2:6])  # via astropy
    window.release()
