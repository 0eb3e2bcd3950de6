"""The reported ellipticity errors (E1_VAR, E2_VAR) of the default MCMC are calibrated.

The chain's estimate is the mean of N = 200 correlated samples, of effective size E = N/tau.
E_VAR is the posterior variance, corrected for the autocorrelated chain's low sample
variance (factor 1 / (1 - 1/E)), plus the Monte Carlo variance of the chain mean (factor
1 + 1/E). benchmarks/pull_calibration.py measures the pulls per SNR bin on GalSim sets;
these tests check the formula exactly and the pulls coarsely on the library's own model.
"""

import numpy as np
import pytest

import lensmc
from lensmc.simulation import PSFConfig, diffraction_psf

PIXEL = 0.1
JACOBIAN = np.array([[PIXEL, 0.0], [0.0, PIXEL]])
N = 48


@pytest.fixture(scope="module")
def setup(bank):
    psf = diffraction_psf(PSFConfig(), 0.0, 0.0, PIXEL)
    convolver = lensmc.PSFConvolver(psf.image, stamp_size=N, oversampling=3)
    renderer = lensmc.GalaxyRenderer(bank, convolver, JACOBIAN, (N / 2, N / 2))
    return convolver, renderer


def galaxy(renderer, rng, snr):
    """A noisy disc + bulge at the stamp centre; returns (data, true e1, e2)."""
    e = rng.normal(0.0, 0.25, 2)
    while np.hypot(*e) > 0.7:
        e = rng.normal(0.0, 0.25, 2)
    disc, bulge = renderer.render(e1=e[0], e2=e[1], re=rng.uniform(0.2, 0.4), du=0.0, dv=0.0)
    unit = disc + 0.2 * bulge
    return unit * (snr / np.sqrt(np.sum(unit ** 2))) + rng.normal(size=unit.shape), e


def test_e_covariance_is_corrected_chain_covariance(bank, setup):
    """E_VAR = C_chain (1 + 1/E) / (1 - 1/E), E = sqrt(E_i E_j), from the kept chain itself."""
    convolver, renderer = setup
    data, _ = galaxy(renderer, np.random.default_rng(3), 40.0)
    config = lensmc.MeasureConfig()
    config.seed = 5
    config.keep_chain = True
    r = lensmc.measure_group([lensmc.Exposure(data, np.ones_like(data), convolver, JACOBIAN,
                                              [(N / 2, N / 2)])], [1], bank, config)[0]
    chain = np.asarray(r["chain"])[:, :2]
    assert chain.shape[0] == config.sampler.samples
    c = np.cov(chain, rowvar=False)
    ess = np.asarray(r["effective_samples"])[:2]
    assert np.all(ess > 2)
    inverse = 1.0 / np.sqrt(np.outer(ess, ess))
    expected = c * (1.0 + inverse) / (1.0 - inverse)
    np.testing.assert_allclose(np.asarray(r["e_covariance"]), expected, rtol=1e-9)
    assert r["e_var"] == pytest.approx(0.5 * (expected[0, 0] + expected[1, 1]), rel=1e-12)


def test_pull_rms_near_one(bank, setup):
    """Pulls (e_hat - e_true) / sqrt(E_i_VAR) of 80 matched-model galaxies at SNR 15-150.

    160 pulls: the rms of N(0, 1) values has a standard error 1/sqrt(2 x 160) = 0.056, and
    the per-object chain variance, resting on ~E ~ 10-20 independent values, makes each pull
    Student-t-like (variance ~ 1 + 2/E, kurtosis up to ~4), so allow 3.5 standard errors of
    0.07 around 1.05: (0.80, 1.30). E_VAR without either correction would sit ~8 % lower
    (pull ~ 1.13); an E_VAR off by a factor 2 (pull 0.71 or 1.41) fails for certain.
    """
    convolver, renderer = setup
    rng = np.random.default_rng(2024)
    config = lensmc.MeasureConfig()
    config.seed = 9
    pulls = []
    for k in range(80):
        snr = float(np.exp(rng.uniform(np.log(15.0), np.log(150.0))))
        data, e = galaxy(renderer, rng, snr)
        exposure = lensmc.Exposure(data, np.ones_like(data), convolver, JACOBIAN,
                                   [(N / 2, N / 2)])
        r = lensmc.measure_group([exposure], [k + 1], bank, config)[0]
        cov = np.asarray(r["e_covariance"])
        pulls += [(r["e1"] - e[0]) / np.sqrt(cov[0, 0]), (r["e2"] - e[1]) / np.sqrt(cov[1, 1])]
    pulls = np.asarray(pulls)
    rms = float(np.sqrt(np.mean(pulls ** 2)))
    print(f"\n[stats] matched-model MCMC pull rms {rms:.3f} over {len(pulls)} pulls")
    assert np.all(np.isfinite(pulls))
    assert 0.80 < rms < 1.30
    assert abs(np.mean(pulls)) < 3.5 * rms / np.sqrt(len(pulls))
