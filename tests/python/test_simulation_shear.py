"""Shear and clone rotations (:mod:`lensmc.simulation.shear`): the composition law against
sheared isophotes, and opposite clones.
"""

import math

import numpy as np
import pytest

from lensmc.simulation import rotate_ellipticity, shear_ellipticity, sheared_size


def test_two_clones_are_opposite_ellipticities():
    e = np.array([0.3 - 0.1j, -0.05 + 0.6j])
    assert np.array_equal(rotate_ellipticity(e, 1, 2), -e)
    assert np.array_equal(rotate_ellipticity(e, 1, 4), 1j * e)


def test_shear_composition_law():
    """e = 0 becomes g; -g undoes g; and ε_s is the ellipticity of the sheared isophotes,
    computed independently from the distortion matrices."""
    g = 0.02 * np.exp(1.3j)
    assert shear_ellipticity(0.0, g) == pytest.approx(g, abs=1e-17)
    rng = np.random.default_rng(0)
    e = 0.7 * np.sqrt(rng.random(50)) * np.exp(2j * np.pi * rng.random(50))
    assert np.allclose(shear_ellipticity(shear_ellipticity(e, g), -g), e, rtol=0, atol=1e-15)
    for gg in (g, 0.3 - 0.4j):
        sheared = shear_ellipticity(e, gg)
        re = sheared_size(0.4, e, sheared)
        for k in range(len(e)):
            expected, semi_major = sheared_isophote(e[k], gg, 0.4)
            assert sheared[k] == pytest.approx(expected, abs=1e-12)
            assert re[k] == pytest.approx(semi_major, rel=1e-12)


def sheared_isophote(e, g, re):
    """Ellipticity and semi-major axis of the isophote |S_e A_g θ| = re, where the source
    isophote |S_e θ| = re has semi-major axis re and A_g is the unit-determinant lensing
    matrix; from the singular values of S_e A_g."""
    def distortion(z):
        return np.array([[1 - z.real, -z.imag], [-z.imag, 1 + z.real]])

    source = distortion(e) / (1 - abs(e))
    lens = distortion(g) / math.sqrt(1 - abs(g) ** 2)
    _, singular, rows = np.linalg.svd(source @ lens)
    a, b = re / singular[1], re / singular[0]
    major = rows[1]  # the image direction least compressed: the major axis
    angle = math.atan2(major[1], major[0])
    return (a - b) / (a + b) * np.exp(2j * angle), a
