"""Synthetic measured catalogues with a known shear bias, shared by the calibration and plot
tests.

A realistic intrinsic ellipticity distribution sheared by the exact ε transformation,
per-object measurement noise of varying size and the paper's shear weights, so the
estimators are checked against the truth they were given.
"""

import numpy as np

from lensmc.calibration import sheared_ellipticity


G_AMPLITUDE = 0.02  # the paper's |g| per patch
SIGMA_E = 0.3  # shape noise assumed in the shear weight


def intrinsic_ellipticities(rng, n, sigma=0.25, e_max=0.9):
    """Complex ε with Gaussian components of width `sigma`, redrawn above `e_max`."""
    e = rng.normal(0, sigma, n) + 1j * rng.normal(0, sigma, n)
    bad = np.abs(e) >= e_max
    while np.any(bad):
        e[bad] = rng.normal(0, sigma, bad.sum()) + 1j * rng.normal(0, sigma, bad.sum())
        bad = np.abs(e) >= e_max
    return e


def make_catalogue(rng, n_patches, n_per_patch, m=(0.0, 0.0), c=(0.0, 0.0), clones=False,
                   noise=(0.02, 0.3)):
    """A synthetic measured catalogue with known bias.

    Each patch has one shear of amplitude 0.02 and random angle. With `clones`, every
    galaxy appears 4 times with its position angle rotated by 0, 45, 90, 135 degrees
    (ε multiplied by i^k), sharing the shear: the paper's shape-noise cancellation.
    ε̂ = (1 + m) ε_s + c + n, with n Gaussian of a per-object σ log-uniform in `noise`,
    and the weight is the paper's 1 / (σ² + σ_ε²).
    """
    g_patch = G_AMPLITUDE * np.exp(1j * rng.uniform(0, 2 * np.pi, n_patches))
    e_int = intrinsic_ellipticities(rng, n_patches * n_per_patch)
    patch = np.repeat(np.arange(n_patches), n_per_patch)
    clone_set = np.arange(len(e_int))
    if clones:
        e_int = (e_int[:, None] * 1j ** np.arange(4)).ravel()
        patch, clone_set = np.repeat(patch, 4), np.repeat(clone_set, 4)
    g = g_patch[patch]
    e_sel = sheared_ellipticity(e_int, g)
    sigma = np.exp(rng.uniform(np.log(noise[0]), np.log(noise[1]), len(g)))
    e = ((1 + m[0]) * e_sel.real + c[0] + sigma * rng.normal(size=len(g))
         + 1j * ((1 + m[1]) * e_sel.imag + c[1] + sigma * rng.normal(size=len(g))))
    return dict(e=e, g=g, e_sel=e_sel, weight=1 / (sigma**2 + SIGMA_E**2), clone_set=clone_set,
                patch=patch)
