"""Constant shear, its action on galaxy shapes and sizes, and the rotated clones.

Ellipticities and shears are complex numbers ε = ε1 + i ε2 with |ε| = (a - b)/(a + b) and
phase 2φ, φ the major axis's angle from u towards v on the tangent plane.

The shear is the area-preserving lensing distortion that maps a circle to an ellipse of
ellipticity g (GalSim's ``profile.shear(g1, g2)``): a source of ellipticity ε becomes, in
the image,

    ε_s = (ε + g) / (1 + g* ε)          (Seitz & Schneider 1997),

and because the area π a b is kept, the semi-major axis (our r_e) scales by
sqrt(q(ε) / q(ε_s)) with the axis ratio q(ε) = (1 - |ε|) / (1 + |ε|). Applying -g to ε_s
gives back ε.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from .._arrays import ComplexArray, FloatArray

__all__ = ["random_shear", "shear_ellipticity", "sheared_size", "rotate_ellipticity"]

#: Factors e^{2iθ} of the clones' ellipticity phases, by number of clones: exact complex
#: numbers, so that the clones' ellipticities are exact copies with swapped signs and
#: components, and a clone set's ellipticities add up to exactly zero.
_CLONE_PHASES = {1: (1.0,), 2: (1.0, -1.0), 4: (1.0, 1j, -1.0, -1j)}


def random_shear(magnitude: float, rng: np.random.Generator) -> complex:
    """A complex shear of modulus `magnitude` with a uniformly random orientation."""
    return complex(magnitude * np.exp(2j * np.pi * rng.random()))


def shear_ellipticity(e: npt.ArrayLike, g: npt.ArrayLike) -> ComplexArray:
    """Apply the shear `g` to ellipticities `e` (complex): (e + g) / (1 + g* e)."""
    e = np.asarray(e, dtype=np.complex128)
    g = np.asarray(g, dtype=np.complex128)
    result: ComplexArray = (e + g) / (1.0 + np.conj(g) * e)
    return result


def sheared_size(re: npt.ArrayLike, e: npt.ArrayLike, e_sheared: npt.ArrayLike) -> FloatArray:
    """Semi-major axis after an area-preserving shear turned `e` into `e_sheared`."""
    return np.asarray(re, dtype=np.float64) * np.sqrt(_axis_ratio(e) / _axis_ratio(e_sheared))


def rotate_ellipticity(e: npt.ArrayLike, clone: int, n_clones: int) -> ComplexArray:
    """Intrinsic ellipticities `e` (complex) of clone number `clone` out of `n_clones`.

    Four clones rotate the galaxies by 0, 45, 90, 135 degrees (the ellipticity phase by 0,
    90, 180, 270), two by 0 and 90 degrees (ε and -ε); one leaves them alone.
    """
    return np.asarray(e, dtype=np.complex128) * _CLONE_PHASES[n_clones][clone]


def _axis_ratio(e: npt.ArrayLike) -> FloatArray:
    modulus = np.abs(np.asarray(e, dtype=np.complex128))
    return (1.0 - modulus) / (1.0 + modulus)
