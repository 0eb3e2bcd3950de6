"""model_images: the likelihood's own model of a group, against the renderer's components."""

import numpy as np
import pytest

import lensmc

N = 48
JACOBIAN = np.array([[0.1, 0.02], [-0.01, 0.1]])


@pytest.fixture(scope="module")
def setup():
    y, x = np.indices((45, 45)) - 22
    psf = np.exp(-0.5 * (x**2 + y**2) / 5.0)
    convolver = lensmc.PSFConvolver(psf / psf.sum(), stamp_size=N)
    return convolver, lensmc.TemplateBank()


def exposure(convolver, positions):
    return lensmc.Exposure(np.zeros((N, N)), np.ones((N, N)), convolver, JACOBIAN, positions)


def test_model_of_a_pair_is_the_sum_of_its_rendered_components(setup):
    convolver, bank = setup
    positions = [(N // 2 + 3.5, N // 2 - 2.0), (N // 2 - 4.0, N // 2 + 1.25)]
    params = [(0.2, -0.1, 0.35, 0.01, -0.02), (-0.3, 0.05, 0.5, 0.0, 0.03)]
    fluxes = [(30.0, 5.0), (12.0, 20.0)]
    (model,) = lensmc.measure.model_images([exposure(convolver, positions)], params, fluxes,
                                           bank)
    assert model.shape == (N, N)
    expected = np.zeros((N, N))
    for (px, py), p, (fd, fb) in zip(positions, params, fluxes):
        # The nominal position's offset from the stamp centre, in the tangent plane.
        offset = JACOBIAN @ np.array([px - N // 2, py - N // 2])
        disc, bulge = lensmc.GalaxyRenderer(bank, convolver, JACOBIAN, offset=offset).render(*p)
        expected += fd * disc + fb * bulge
    assert np.max(np.abs(model - expected)) <= 1e-12 * np.max(np.abs(expected))
    assert model.sum() == pytest.approx(sum(fd + fb for fd, fb in fluxes), rel=0.02)


def test_one_model_per_exposure(setup):
    convolver, bank = setup
    stamps = [exposure(convolver, [(N // 2, N // 2)]), exposure(convolver, [(N // 2 + 1, N // 2)])]
    first, second = lensmc.measure.model_images(stamps, [(0.1, 0.1, 0.4, 0, 0)], [(10, 0)], bank)
    # The second stamp has the galaxy one pixel further along x.
    assert np.allclose(np.roll(first, 1, axis=1)[:, 2:-2], second[:, 2:-2], atol=1e-6)


@pytest.mark.parametrize("params, fluxes, name", [
    ([(0.1, 0.1, 0.4, 0.0)], [(1.0, 0.0)], "params"),
    ([(0.1, 0.1, 0.4, 0.0, 0.0)], [(1.0, 0.0, 2.0)], "fluxes"),
    ([(0.1, 0.1, 0.4, 0.0, 0.0)] * 2, [(1.0, 0.0)] * 2, "params"),
])
def test_bad_shapes_name_the_argument(setup, params, fluxes, name):
    convolver, bank = setup
    with pytest.raises(lensmc.InvalidArgumentError, match=name):
        lensmc.measure.model_images([exposure(convolver, [(N // 2, N // 2)])], params, fluxes,
                                    bank)
