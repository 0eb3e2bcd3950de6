"""``PipelineConfig.calibrate = "metacal"`` (``lensmc measure --calibrate metacal``): the
METACAL_* columns are filled where the response is measured, NaN and flagged METACAL_FAILED
where the PSF cannot be deconvolved, and the ordinary columns do not change."""

import numpy as np
import pytest

from lensmc.pipeline import PIPELINE_FLAGS, PipelineConfig, measure_catalogue
from lensmc.record import METACAL_COLUMNS
from pipeline_helpers import fast, measure, psf_variant

pytest.importorskip("galsim")

FAILED = PIPELINE_FLAGS["METACAL_FAILED"]


def _measure(field, bank, psfs=None, **kwargs):
    """The field measured MAP-only with metacal."""
    _, exposures, default_psfs, catalogue = field
    config = PipelineConfig()
    config.calibrate = "metacal"
    return measure_catalogue(exposures, psfs or default_psfs, catalogue, config=config,
                             measure_config=fast(), bank=bank, progress=False, **kwargs)


def test_metacal_fills_the_response_and_leaves_the_fit_alone(field, bank):
    plain = measure(field, bank)
    calibrated = _measure(field, bank)
    for name in plain.colnames:
        if name in METACAL_COLUMNS or name == "FIT_FLAGS":
            continue
        np.testing.assert_array_equal(np.asarray(plain[name]), np.asarray(calibrated[name]),
                                      err_msg=name)
    assert np.all(np.isnan(np.asarray(plain["METACAL_R11"], dtype=float)))
    galaxies = np.asarray(calibrated["RE"]) > 0.1
    ok = (np.asarray(calibrated["FIT_FLAGS"]) & FAILED) == 0
    assert np.all(ok)
    R11 = np.asarray(calibrated["METACAL_R11"])[galaxies]
    R22 = np.asarray(calibrated["METACAL_R22"])[galaxies]
    # Resolved galaxies at SNR ~ 20-100: per-object responses scatter by tens of per cent
    # (noise), but none flips sign or leaves the plausible range, and their median is ~1.
    assert np.all((R11 > 0.3) & (R11 < 2.0)) and np.all((R22 > 0.3) & (R22 < 2.0))
    assert 0.8 < np.median(np.concatenate([R11, R22])) < 1.2
    assert np.all(np.abs(np.asarray(calibrated["METACAL_R12"])[galaxies]) < 0.3)
    # The unsheared metacal ellipticity follows the ordinary one (a wider PSF, same galaxy).
    de = np.asarray(calibrated["METACAL_G1"])[galaxies] - np.asarray(plain["G1"])[galaxies]
    assert np.all(np.abs(de) < 0.1)
    assert np.all(np.asarray(calibrated["METACAL_PSF_FWHM"])[galaxies] > 0.15)
    assert np.array_equal(np.asarray(calibrated["FIT_FLAGS"]), np.asarray(plain["FIT_FLAGS"]))


def test_a_psf_too_sharp_for_the_pixels_is_flagged_not_calibrated(field, bank):
    _, _, psfs, _ = field
    # A near-delta PSF (one oversampled pixel): aliased at every frequency.
    sharp = np.zeros((31, 31))
    sharp[15, 15] = 1.0
    table = _measure(field, bank, psfs=[psf_variant(psfs, sharp) for _ in psfs])
    flags = np.asarray(table["FIT_FLAGS"])
    assert np.all(flags & FAILED)
    assert np.all(np.isnan(np.asarray(table["METACAL_R11"])))
    assert np.all(np.isfinite(np.asarray(table["G1"])[(flags & ~FAILED) == 0]))


def test_cli_calibrate_metacal_writes_the_response_columns(field, tmp_path, capsys):
    from lensmc.cli import main
    from lensmc.pipeline import read_catalogue_file

    result = field[0]
    images = [a for f in result.exposures for a in ("--image", str(f.image))]
    output = tmp_path / "shear.fits"
    status = main(["measure", *images, "--psf", str(result.psfs[0]), "--catalog",
                   str(result.truth_path), "--output", str(output), "--fast", "--no-progress",
                   "--calibrate", "metacal"])
    assert status == 0
    table = read_catalogue_file(output)
    resolved = np.asarray(table["RE"]) > 0.1
    assert np.all(np.isfinite(np.asarray(table["METACAL_R11"])[resolved]))
    assert not np.any(np.asarray(table["FIT_FLAGS"]) & FAILED)


def test_metacal_columns_do_not_depend_on_the_workers(field, bank):
    # The fix-noise stamps are seeded from (seed, object id, exposure): two processes give
    # the same responses bit for bit as one.
    one = _measure(field, bank)
    two = _measure(field, bank, workers=2)
    for name in METACAL_COLUMNS + ("FIT_FLAGS",):
        np.testing.assert_array_equal(np.asarray(one[name]), np.asarray(two[name]), err_msg=name)
