"""Per-detector PSFs of multi-extension exposures (:func:`lensmc.pipeline.detectors.detector_psfs`).

The simulated 4 x 4 grid field of ``test_pipeline_detectors.py``, cut into 2 x 2 detectors,
is measured (MAP only) with a PSF file whose HDUs follow the detectors by EXTNAME, written
out of order, in which detector DET2 has a much wider PSF: the objects on DET2 come out
different, every other row is identical to the run with one PSF for all detectors, so each
detector was measured with its own PSF. One PSF file per detector on the command line gives
the same rows. Layouts that do not match are errors naming the file and the HDU.
"""

import numpy as np
import pytest
from astropy.io import fits
from scipy import ndimage

from lensmc.cli import main
from lensmc.errors import InvalidArgumentError
from lensmc.pipeline import PipelineConfig, load_exposure, load_psf, measure_catalogue
from lensmc.pipeline import read_catalogue_file
from lensmc.pipeline.detectors import detector_psfs, open_exposure_file
from lensmc.simulation import simulate_field
from pipeline_helpers import assert_tables_identical, fast, grid_config
from test_pipeline_detectors import GAP, _cut


@pytest.fixture(scope="module")
def field(tmp_path_factory):
    directory = tmp_path_factory.mktemp("detector_psfs")
    result = simulate_field(grid_config(galaxies=16, stars=0, exposures=1), directory, seed=3)
    files = result.exposures[0]
    boxes = _cut(files.image, directory / "mef.fits", GAP)
    _cut(files.weight, directory / "mef_weight.fits", GAP)
    psf = load_psf(files.psf)
    wide = ndimage.gaussian_filter(psf.image, 2.0 * psf.oversampling)
    wide /= wide.sum()
    header = fits.Header([("OVERSAMP", psf.oversampling)])
    # The detectors' PSFs by EXTNAME, in another order than the image's HDUs.
    hdus = [fits.PrimaryHDU()]
    for name in ("DET3", "DET2", "DET4", "DET1"):
        hdus.append(fits.ImageHDU(wide if name == "DET2" else psf.image, header=header,
                                  name=name))
    fits.HDUList(hdus).writeto(directory / "psf_mef.fits")
    fits.PrimaryHDU(wide, header=header).writeto(directory / "psf_wide.fits")
    return directory, files, result.truth["OBJECT_ID", "RA", "DEC"], boxes, psf, wide


def _run(directory, catalogue, psfs):
    exposures = open_exposure_file(directory / "mef.fits",
                                   weight=directory / "mef_weight.fits")
    return measure_catalogue(exposures, psfs, catalogue, measure_config=fast(),
                             config=PipelineConfig(noise="weight"), progress=False)


def test_each_detector_is_measured_with_its_own_psf(field, tmp_path):
    directory, files, catalogue, boxes, psf, wide = field
    psfs = detector_psfs([str(directory / "psf_mef.fits")], str(directory / "mef.fits"), [None])
    assert [p.name for p in psfs] == [f"{directory / 'psf_mef.fits'}[DET{k}]"
                                      for k in range(1, 5)]
    np.testing.assert_array_equal(psfs[1].image, wide)
    for k in (0, 2, 3):
        np.testing.assert_array_equal(psfs[k].image, psf.image)
    same, varied = _run(directory, catalogue, [psf] * 4), _run(directory, catalogue, psfs)
    wcs = load_exposure(files.image).wcs
    xs, ys = wcs.world_to_pixel_values(np.asarray(catalogue["RA"]), np.asarray(catalogue["DEC"]))
    x0, y0, w, h = boxes[1]
    on_det2 = (xs >= x0) & (xs < x0 + w) & (ys >= y0) & (ys < y0 + h)
    assert 2 <= on_det2.sum() < len(catalogue) - 2
    assert_tables_identical(same[~on_det2], varied[~on_det2])
    # Every DET2 galaxy is fitted with the wide PSF: another size and shape.
    for name in ("RE", "G1", "G2"):
        assert np.all(varied[name][on_det2] != same[name][on_det2]), name
    # One --psf file per detector (any model file) gives the same rows.
    catalogue_file = tmp_path / "catalogue.fits"
    catalogue.write(catalogue_file)
    output = tmp_path / "shear.fits"
    per_detector = [str(files.psf), str(directory / "psf_wide.fits"), str(files.psf),
                    str(files.psf)]
    status = main(["measure", "--image", str(directory / "mef.fits"), "--weight",
                   str(directory / "mef_weight.fits"), "--catalog", str(catalogue_file),
                   "--fast", "--noise", "weight", "--no-progress", "--output", str(output),
                   *[a for p in per_detector for a in ("--psf", p)]])
    assert status == 0
    assert_tables_identical(varied, read_catalogue_file(output))


def test_psf_layouts_that_do_not_match_name_the_hdu(field, tmp_path):
    directory, files, _, _, psf, _ = field
    image = str(directory / "mef.fits")
    header = fits.Header([("OVERSAMP", psf.oversampling)])
    # An EXTNAME of the image missing from the PSF file.
    fits.HDUList([fits.PrimaryHDU()] + [fits.ImageHDU(psf.image, header=header, name=n)
                                        for n in ("DET1", "DET2", "DET4", "DET5")]
                 ).writeto(tmp_path / "named.fits")
    with pytest.raises(InvalidArgumentError, match=r"no image HDU with EXTNAME 'DET3' "
                                                   r"\(detector HDU 3 \(DET3\)"):
        detector_psfs([str(tmp_path / "named.fits")], image, [None])
    # Another number of detectors.
    fits.HDUList([fits.PrimaryHDU(psf.image, header=header),
                  fits.ImageHDU(psf.image, header=header)]).writeto(tmp_path / "two.fits")
    with pytest.raises(InvalidArgumentError, match="2 image HDU"):
        detector_psfs([str(tmp_path / "two.fits")], image, [None])
    # A model of one detector's pixels (a PSF grid) cannot serve four detectors.
    cube = fits.ImageHDU(np.array([psf.image] * 3), header=header)
    table = fits.BinTableHDU.from_columns([fits.Column("X", "D", array=[0.0, 100.0, 0.0]),
                                           fits.Column("Y", "D", array=[0.0, 0.0, 100.0])])
    fits.HDUList([fits.PrimaryHDU(), cube, table]).writeto(tmp_path / "grid.fits")
    with pytest.raises(InvalidArgumentError, match="describes one detector"):
        detector_psfs([str(tmp_path / "grid.fits")], image, [None])
    # On the command line: three --psf files for four detectors.
    assert main(["measure", "--image", image, "--catalog", str(tmp_path / "none.fits"),
                 "--fast", "--output", str(tmp_path / "x.fits"),
                 *["--psf", str(files.psf)] * 3]) == 2
