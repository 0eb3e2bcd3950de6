"""MAP-only measurement with the gradient optimiser: the Laplace covariance comes from central
differences of the gradient (2n value-and-gradient calls, no value calls after the
optimiser), and agrees with the covariance from values that the derivative-free path uses."""

from __future__ import annotations

import numpy as np
import pytest

import lensmc
from lensmc import PSFConvolver, TemplateBank, _core

STAMP = 48


def _likelihood(seed: int, snr: float) -> _core.Likelihood:
    y, x = np.mgrid[:45, :45] - 22.0
    psf = np.exp(-0.5 * (x**2 + y**2) / 2.3**2)
    bank = TemplateBank()
    convolver = PSFConvolver(psf / psf.sum(), STAMP)
    jacobian = _core.Jacobian(0.1, 0.0, 0.0, 0.1)
    renderer = _core.GalaxyRenderer(bank._core, convolver._core, jacobian, 0.0, 0.0)
    disc, bulge = renderer.render(_core.GalaxyParams(0.2, -0.1, 0.35, 0.01, -0.02))
    model = 0.8 * disc + 0.2 * bulge
    rng = np.random.default_rng(seed)
    data = snr / np.sqrt(np.sum(model**2)) * model + rng.normal(size=model.shape)
    stamp = _core.ExposureStamp(data, np.ones_like(data), convolver._core, jacobian,
                                [(STAMP / 2, STAMP / 2)])
    return _core.Likelihood(bank._core, [stamp])


def _config(algorithm: str) -> lensmc.MeasureConfig:
    config = lensmc.MeasureConfig()
    config.map_only = True
    config.optimiser.gradient_algorithm = getattr(_core.GradientAlgorithm, algorithm)
    return config


@pytest.mark.parametrize("seed,snr", [(1, 20.0), (2, 60.0)])
def test_map_only_laplace_from_the_gradient(seed: int, snr: float) -> None:
    likelihood = _likelihood(seed, snr)
    gradient = _core.measure_group(likelihood, [1], _config("slsqp"))[0]
    values = _core.measure_group(likelihood, [1], _config("none"))[0]
    # No value-only calls at all: the optimiser and the Hessian use value-and-gradient calls,
    # 2 x 5 of them for the Hessian on top of the optimiser's.
    assert gradient["likelihood_calls"] == 0
    assert gradient["gradient_calls"] >= 10
    assert values["likelihood_calls"] > 100 and values["gradient_calls"] == 0
    # The two MAPs agree to a small fraction of sigma, and so do the two covariances (the
    # finite-difference Hessians of values and of gradients, at nearly the same point).
    cov_g = np.asarray(gradient["e_covariance"])
    cov_v = np.asarray(values["e_covariance"])
    sigma = np.sqrt(np.diag(cov_v))
    assert np.all(np.abs(np.array([gradient["e1"] - values["e1"],
                                   gradient["e2"] - values["e2"]])) < 0.15 * sigma)
    np.testing.assert_allclose(np.diag(cov_g), np.diag(cov_v), rtol=0.1)
    assert abs(cov_g[0, 1] - cov_v[0, 1]) < 0.1 * np.sqrt(cov_v[0, 0] * cov_v[1, 1])
