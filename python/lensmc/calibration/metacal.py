"""The ensemble shear of a metacalibrated sample: ⟨e⟩ / ⟨R⟩.

Each object carries the ellipticity of its unsheared metacal version and its 2 × 2
response R (:mod:`lensmc.metacal`). For a sample with a common shear g, ⟨e⟩ = ⟨R⟩ g to first
order, so ĝ = ⟨R⟩⁻¹ ⟨e⟩ (the matrix inverse; the diagonal suffices when R is nearly
isotropic). Objects without a response (NaN, e.g. METACAL_FAILED) are left out.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np
import numpy.typing as npt

from .._arrays import FloatArray
from ..errors import InvalidArgumentError

__all__ = ["MetacalShear", "metacal_shear"]


@dataclass(frozen=True)
class MetacalShear:
    """A metacal shear estimate.

    Attributes
    ----------
    g : numpy.ndarray, shape (2,)
        ⟨R⟩⁻¹ ⟨e⟩.
    e_mean : numpy.ndarray, shape (2,)
        ⟨e⟩ (weighted).
    R_mean : numpy.ndarray, shape (2, 2)
        ⟨R⟩ (weighted).
    used : int
        Objects with a finite e and R.
    """

    g: FloatArray
    e_mean: FloatArray
    R_mean: FloatArray
    used: int


def metacal_shear(e: npt.ArrayLike, R: npt.ArrayLike,
                  weight: Optional[npt.ArrayLike] = None) -> MetacalShear:
    """The ensemble shear ⟨R⟩⁻¹ ⟨e⟩ of a sample.

    Parameters
    ----------
    e : array_like, shape (n, 2)
        Ellipticities of the unsheared versions (METACAL_G1, METACAL_G2).
    R : array_like, shape (n, 2, 2)
        Responses (METACAL_R11, R12 / R21, R22 as [[R11, R12], [R21, R22]]).
    weight : array_like, shape (n,), optional
        Per-object weights (default 1); they must not depend on the shear.

    Returns
    -------
    MetacalShear

    Raises
    ------
    InvalidArgumentError
        For mismatched shapes, negative weights or no usable object.
    """
    e = np.asarray(e, dtype=np.float64)
    R = np.asarray(R, dtype=np.float64)
    if e.ndim != 2 or e.shape[1] != 2:
        raise InvalidArgumentError(f"e: expected shape (n, 2), got {e.shape}")
    if R.shape != (len(e), 2, 2):
        raise InvalidArgumentError(f"R: expected shape ({len(e)}, 2, 2), got {R.shape}")
    w = np.ones(len(e)) if weight is None else np.asarray(weight, dtype=np.float64)
    if w.shape != (len(e),) or np.any(~np.isfinite(w)) or np.any(w < 0):
        raise InvalidArgumentError("weight: expected n finite, non-negative values")
    good = np.all(np.isfinite(e), axis=1) & np.all(np.isfinite(R), axis=(1, 2)) & (w > 0)
    if not np.any(good):
        raise InvalidArgumentError("e: no object with a finite ellipticity and response")
    w = w[good] / w[good].sum()
    e_mean = np.einsum("n,ni->i", w, e[good])
    R_mean = np.einsum("n,nij->ij", w, R[good])
    return MetacalShear(np.linalg.solve(R_mean, e_mean), e_mean, R_mean, int(good.sum()))
