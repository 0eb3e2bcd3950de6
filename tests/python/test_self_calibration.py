"""Self-calibration (``lensmc.self_calibration``, ``PipelineConfig.calibrate = "self"``):
the bias estimate agrees with a brute-force one, the SELFCAL_* columns and SELFCAL_FAILED
appear in the catalogue without touching the ordinary columns, the result does not depend
on the executor, and a failed correction keeps the row."""

import math

import numpy as np
import pytest

import lensmc
from lensmc import self_calibration as sc
from lensmc.pipeline import PIPELINE_FLAGS, PipelineConfig
from lensmc.record import SELFCAL_COLUMNS
from pipeline_helpers import fast, measure

FAILED = PIPELINE_FLAGS["SELFCAL_FAILED"]
N = 32
SCALE = 0.1
JACOBIAN = np.array([[SCALE, 0.0], [0.0, SCALE]])


@pytest.fixture(scope="module")
def convolver():
    y, x = np.mgrid[-15:16, -15:16]
    psf = np.exp(-0.5 * (x ** 2 + y ** 2) / 3.0 ** 2)  # FWHM ~ 0.24" at 3x oversampling
    return lensmc.PSFConvolver(psf / psf.sum(), stamp_size=N, oversampling=3)


SIGMA = 0.5  # pixel noise rms: weight 4, so a confusion of weight and sigma shows


def _truth(bank, convolver, e1, re, snr):
    """A small disc of the given SNR: its image and its 'result' dict."""
    disc, _ = lensmc.GalaxyRenderer(bank, convolver, jacobian=JACOBIAN).render(
        e1=e1, e2=0.0, re=re, components="disc")
    flux = snr * SIGMA / math.sqrt(float(np.sum(disc ** 2)))
    return flux * disc, {"map": [e1, 0.0, re, 0.0, 0.0, flux, 0.0], "flags": 0,
                         "e_var": 0.0}


def _stamp(convolver):
    return sc.SelfcalStamp(np.full((N, N), SIGMA ** -2), convolver, JACOBIAN,
                           np.array([[N / 2, N / 2]]))


def _fit_map(bank, convolver, data):
    exposure = lensmc.Exposure(data, np.full((N, N), SIGMA ** -2), convolver, JACOBIAN,
                               [[N / 2, N / 2]])
    (r,) = lensmc.measure_group([exposure], [1], bank, fast())
    return np.asarray(r["map"][:2])


def test_bias_estimate_matches_a_brute_force_one(bank, convolver):
    # SNR 10, an elongated small disc: a noise bias of a few 1e-2 in e1.
    image, truth = _truth(bank, convolver, e1=0.5, re=0.2, snr=10.0)
    K = 48
    # Independent noise: the mean MAP of noisy copies of the truth, minus the truth.
    brute = np.array([_fit_map(bank, convolver, image + SIGMA * np.random.default_rng(
        [99, k]).standard_normal((N, N))) for k in range(K)])
    b_brute = brute.mean(axis=0) - [0.5, 0.0]
    err_brute = brute.std(axis=0, ddof=1) / math.sqrt(K)
    truth["e_var"] = float(np.mean(brute.var(axis=0)))
    (result,) = sc.self_calibrate([_stamp(convolver)], [1], [truth], bank, fast(),
                                  realisations=K, noise_seed=5)
    assert result.ok, result.reason
    assert result.realisations == K
    # The same estimate by hand from the documented noise streams: exactly equal.
    by_hand = np.array([_fit_map(bank, convolver, image + SIGMA * sc.noise_rng(5, 1, k)
                                 .standard_normal((N, N))) for k in range(K)])
    np.testing.assert_allclose(result.samples, by_hand, rtol=0, atol=1e-12)
    np.testing.assert_allclose(result.bias, by_hand.mean(axis=0) - [0.5, 0.0], atol=1e-12)
    # Independent noise agrees within the errors, and the bias is of the expected size.
    for i in range(2):
        assert abs(result.bias[i] - b_brute[i]) < 3 * math.hypot(result.error, err_brute[i])
    assert 0.0 < result.bias[0] + b_brute[0] < 0.3  # both of order +0.05
    # Its error is the standard error of K realisations of spread ~ sqrt(E_VAR).
    assert result.error == pytest.approx(math.sqrt(truth["e_var"] / K), rel=0.4)
    np.testing.assert_allclose(result.e, np.array([0.5, 0.0]) - result.bias)


def test_same_seed_same_result_and_a_different_seed_differs(bank, convolver):
    _, truth = _truth(bank, convolver, e1=0.3, re=0.25, snr=15.0)
    truth["e_var"] = 0.01
    a, b, c = (sc.self_calibrate([_stamp(convolver)], [3], [truth], bank, fast(), 4,
                                 noise_seed=s)[0] for s in (1, 1, 2))
    np.testing.assert_array_equal(a.samples, b.samples)
    assert not np.array_equal(a.samples, c.samples)


def test_an_unusable_model_or_an_unstable_fit_is_a_failure(bank, convolver):
    _, truth = _truth(bank, convolver, e1=0.3, re=0.25, snr=15.0)
    flagged = dict(truth, flags=lensmc.MEASUREMENT_FLAGS["BAD_FIT"], e_var=0.01)
    (r,) = sc.self_calibrate([_stamp(convolver)], [3], [flagged], bank, fast(), 4)
    assert not r.ok and "unusable" in r.reason and np.all(np.isnan(r.e))
    # An E_VAR far below the realisations' spread: the bias error is too large for it.
    tiny = dict(truth, e_var=1e-8)
    (r,) = sc.self_calibrate([_stamp(convolver)], [3], [tiny], bank, fast(), 4)
    assert not r.ok and "exceeds" in r.reason and r.realisations == 4
    with pytest.raises(lensmc.InvalidArgumentError, match="realisations"):
        sc.self_calibrate([_stamp(convolver)], [3], [truth], bank, fast(), 1)


def _selfcal(field, bank, workers=1, threads=1, realisations=4):
    pipeline = PipelineConfig()
    pipeline.calibrate = "self"
    pipeline.selfcal_realisations = realisations
    pipeline.tile_size = 4.0  # several tiles, so that two workers share the groups
    return measure(field, bank, pipeline=pipeline, workers=workers, threads=threads)


def test_the_columns_are_filled_and_the_fit_left_alone(field, bank):
    plain = measure(field, bank)
    table = _selfcal(field, bank)
    for name in plain.colnames:
        if name in SELFCAL_COLUMNS or name == "FIT_FLAGS":
            continue
        np.testing.assert_array_equal(np.asarray(plain[name]), np.asarray(table[name]),
                                      err_msg=name)
    assert np.all(np.isnan(np.asarray(plain["SELFCAL_G1"])))
    assert np.all(np.asarray(plain["SELFCAL_NREAL"]) == 0)
    flags = np.asarray(table["FIT_FLAGS"])
    assert np.array_equal(flags & ~FAILED, np.asarray(plain["FIT_FLAGS"]))
    ok = (flags & FAILED) == 0
    galaxies = np.asarray(table["RE"]) > 0.1
    assert np.sum(ok & galaxies) >= 4
    for c in ("SELFCAL_G1", "SELFCAL_G2", "SELFCAL_DG1", "SELFCAL_DG2", "SELFCAL_DG_ERR"):
        assert np.all(np.isfinite(np.asarray(table[c])[ok])), c
        assert np.all(np.isnan(np.asarray(table[c])[~ok])), c
    assert np.all(np.asarray(table["SELFCAL_NREAL"])[ok] >= 3)
    np.testing.assert_allclose(np.asarray(table["SELFCAL_G1"])[ok],
                               np.asarray(table["G1_MAP"])[ok]
                               - np.asarray(table["SELFCAL_DG1"])[ok])
    # Bright galaxies (SNR ~ 20-100): the bias is a small fraction of their ellipticity
    # error, and its error is the spread of 4 realisations.
    sigma = np.sqrt(np.asarray(table["E_VAR"])[ok])
    assert np.all(np.abs(np.asarray(table["SELFCAL_DG1"])[ok]) < 3 * sigma)
    assert np.all(np.asarray(table["SELFCAL_DG_ERR"])[ok] < sc.MAX_ERROR_RATIO * sigma / 1.7)


def test_same_rows_in_process_with_threads_and_with_two_workers(field, bank):
    one = _selfcal(field, bank, realisations=2)
    for kwargs in ({"threads": 2}, {"workers": 2}):
        other = _selfcal(field, bank, realisations=2, **kwargs)
        for name in one.colnames:
            np.testing.assert_array_equal(np.asarray(one[name]), np.asarray(other[name]),
                                          err_msg=f"{name} {kwargs}")


def test_a_forced_failure_sets_the_flag_and_keeps_the_row(field, bank, monkeypatch):
    monkeypatch.setattr(sc, "MAX_ERROR_RATIO", 0.0)  # every bias error is "too large"
    table = _selfcal(field, bank, realisations=2)
    plain = measure(field, bank)
    assert len(table) == len(plain)
    assert np.all(np.asarray(table["FIT_FLAGS"]) & FAILED)
    for c in SELFCAL_COLUMNS[:-1]:
        assert np.all(np.isnan(np.asarray(table[c]))), c
    np.testing.assert_array_equal(np.asarray(table["G1"]), np.asarray(plain["G1"]))


def test_config_and_cli_reject_bad_settings():
    config = PipelineConfig()
    config.calibrate = "self"
    config.selfcal_realisations = 1
    with pytest.raises(lensmc.InvalidArgumentError, match="selfcal_realisations"):
        config.validate()
    config.calibrate = "other"
    with pytest.raises(lensmc.InvalidArgumentError, match="calibrate"):
        config.validate()


def test_cli_calibrate_self_reaches_the_run_and_writes_the_columns(field, tmp_path,
                                                                    measure_catalogue_calls,
                                                                    capsys):
    from lensmc.cli import main
    from lensmc.pipeline import read_catalogue_file

    result = field[0]
    common = ["measure", "--image", str(result.exposures[0].image), "--psf",
              str(result.psfs[0]), "--catalog", str(result.truth_path), "--fast",
              "--no-progress", "--calibrate", "self"]
    output = tmp_path / "self.fits"
    assert main([*common, "--output", str(output), "--selfcal-realisations", "2"]) == 0
    config = measure_catalogue_calls[0]["config"]
    assert (config.calibrate, config.selfcal_realisations) == ("self", 2)
    table = read_catalogue_file(output)
    ok = (np.asarray(table["FIT_FLAGS"]) & FAILED) == 0
    assert np.any(ok) and np.all(np.isfinite(np.asarray(table["SELFCAL_G1"])[ok]))
    assert np.all(np.asarray(table["SELFCAL_NREAL"])[ok] == 2)
    assert main([*common, "--output", str(tmp_path / "x.fits"),
                 "--selfcal-realisations", "1"]) == 2
    assert "selfcal_realisations" in capsys.readouterr().err
