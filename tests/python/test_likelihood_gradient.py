"""The bound likelihood gradients: values equal to the value paths, gradients against
central differences (marginal and joint, uniform and masked weights), NaN where not finite."""

import numpy as np
import pytest

from lensmc import PSFConvolver, TemplateBank, _core

N = 40


def gaussian_psf(size=45, sigma=2.3):
    y, x = np.mgrid[:size, :size] - (size - 1) / 2
    return np.exp(-0.5 * (x**2 + y**2) / sigma**2)


@pytest.fixture(scope="module")
def parts():
    bank = TemplateBank()
    convolver = PSFConvolver(gaussian_psf() / gaussian_psf().sum(), N)
    return bank, convolver


def make_likelihood(parts, masked, objects=1, seed=1):
    bank, convolver = parts
    rng = np.random.default_rng(seed)
    positions = [(20.2, 19.7), (27.1, 13.4)][:objects]
    truth = [_core.GalaxyParams(0.3, -0.2, 0.4, 0.0, 0.0), _core.GalaxyParams(-0.1, 0.4, 0.6, 0, 0)]
    data = np.zeros((N, N))
    jacobian = _core.Jacobian(0.1, 0.0, 0.0, 0.1)
    for k in range(objects):
        du, dv = 0.1 * (positions[k][0] - N // 2), 0.1 * (positions[k][1] - N // 2)
        renderer = _core.GalaxyRenderer(bank._core, convolver._core, jacobian, du, dv)
        disc, bulge = renderer.render(truth[k])
        data += 300 * disc + 100 * bulge
    data += rng.normal(size=data.shape)
    weight = np.ones_like(data)
    if masked:
        weight[25:31, 10:18] = 0.0
    stamp = _core.ExposureStamp(data, weight, convolver._core, jacobian, positions)
    return _core.Likelihood(bank._core, [stamp])


def central(f, x, h):
    g = np.empty(len(x))
    for i in range(len(x)):
        up, down = np.array(x, float), np.array(x, float)
        up[i] += h[i]
        down[i] -= h[i]
        g[i] = (f(up) - f(down)) / (2 * h[i])
    return g


@pytest.mark.parametrize("masked", [False, True])
def test_marginal_gradient_matches_central_differences(parts, masked):
    likelihood = make_likelihood(parts, masked)
    x = np.array([0.25, -0.15, 0.45, 0.03, -0.02])
    value, gradient, solution = likelihood.marginal_gradient(_core.GalaxyParams(*x))
    assert value == likelihood.marginal(_core.GalaxyParams(*x))[0]
    assert solution.active == 3
    numerical = central(lambda y: likelihood.marginal(_core.GalaxyParams(*y))[0], x,
                        [1e-5, 1e-5, 1e-5 * x[2], 1e-5, 1e-5])
    np.testing.assert_allclose(gradient, numerical, rtol=1e-5, atol=1e-6 * np.abs(numerical).max())


@pytest.mark.parametrize("masked", [False, True])
def test_joint_gradient_matches_central_differences(parts, masked):
    likelihood = make_likelihood(parts, masked, objects=2)
    x = np.array([[0.25, -0.15, 0.45, 0.03, -0.02, 280.0, 110.0],
                  [-0.05, 0.35, 0.55, -0.01, 0.02, 90.0, 40.0]])

    def joint(y):
        y = y.reshape(2, 7)
        return likelihood.joint([_core.GalaxyParams(*o[:5]) for o in y], list(y[:, 5:].ravel()))

    params = [_core.GalaxyParams(*o[:5]) for o in x]
    value, gradient = likelihood.joint_gradient(params, list(x[:, 5:].ravel()))
    assert gradient.shape == (2, 7)
    assert value == joint(x.ravel())
    h = np.where(np.abs(x.ravel()) > 10, 1e-3, 1e-5)
    numerical = central(joint, x.ravel(), h).reshape(2, 7)
    np.testing.assert_allclose(gradient, numerical, rtol=1e-5, atol=1e-6 * np.abs(numerical).max())


def test_gradient_is_nan_when_the_value_is_not_finite(parts):
    bank, convolver = parts
    data = np.full((N, N), 1e160)
    stamp = _core.ExposureStamp(data, np.full((N, N), 1e10), convolver._core,
                                _core.Jacobian(0.1, 0.0, 0.0, 0.1), [(20.0, 20.0)])
    likelihood = _core.Likelihood(bank._core, [stamp])
    value, gradient, _ = likelihood.marginal_gradient(_core.GalaxyParams(0.1, 0.1, 0.4, 0, 0))
    assert not np.isfinite(value)
    assert np.isnan(gradient).all()
