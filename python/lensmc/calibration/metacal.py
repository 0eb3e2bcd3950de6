"""The ensemble shear of a metacalibrated sample: ⟨e⟩ / ⟨R⟩.

Each object carries the ellipticity of its unsheared metacal version and its 2 × 2
response R (:mod:`lensmc.metacal`). For a sample with a common shear g, ⟨e⟩ = ⟨R⟩ g to first
order, so ĝ = ⟨R⟩⁻¹ ⟨e⟩ (the matrix inverse; the diagonal suffices when R is nearly
isotropic). Objects without a response (NaN, e.g. METACAL_FAILED) are left out.

A selection (cuts on SNR, size, flags, ...) that depends on the shear biases ⟨e⟩ too.
Metacal measures that at the cut level (Sheldon et al. 2020): the cut is repeated on the
quantities of each sheared version, and the mean unsheared e of the objects each version
selects gives the selection response R_S,ij = (⟨e_i⟩_{S(+δ_j)} − ⟨e_i⟩_{S(−δ_j)}) / 2δ
(:func:`selection_response`); the estimator of the selected sample is then
(⟨R⟩_S + R_S)⁻¹ ⟨e⟩_S (``metacal_shear(e[s], R[s], selection=R_S)``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Optional

import numpy as np
import numpy.typing as npt

from .._arrays import FloatArray
from ..errors import InvalidArgumentError

__all__ = ["MetacalShear", "metacal_shear", "selection_response"]

#: The sheared versions a selection is repeated on, by (component, sign).
_VERSIONS = (("1p", "1m"), ("2p", "2m"))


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
                  weight: Optional[npt.ArrayLike] = None,
                  selection: Optional[npt.ArrayLike] = None) -> MetacalShear:
    """The ensemble shear ⟨R⟩⁻¹ ⟨e⟩ of a sample.

    Parameters
    ----------
    e : array_like, shape (n, 2)
        Ellipticities of the unsheared versions (METACAL_G1, METACAL_G2).
    R : array_like, shape (n, 2, 2)
        Responses (METACAL_R11, R12 / R21, R22 as [[R11, R12], [R21, R22]]).
    weight : array_like, shape (n,), optional
        Per-object weights (default 1); they must not depend on the shear.
    selection : array_like, shape (2, 2), optional
        The selection response R_S of the sample (:func:`selection_response`), added to
        ⟨R⟩.

    Returns
    -------
    MetacalShear
        ``R_mean`` includes `selection`.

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
    if selection is not None:
        extra = np.asarray(selection, dtype=np.float64)
        if extra.shape != (2, 2) or not np.all(np.isfinite(extra)):
            raise InvalidArgumentError("selection: expected a finite 2 x 2 matrix")
        R_mean = R_mean + extra
    return MetacalShear(np.linalg.solve(R_mean, e_mean), e_mean, R_mean, int(good.sum()))


def selection_response(e: npt.ArrayLike, selected: Mapping[str, npt.ArrayLike], delta: float,
                       weight: Optional[npt.ArrayLike] = None) -> FloatArray:
    """The selection response R_S of a cut, from the cut repeated on each sheared version.

    Parameters
    ----------
    e : array_like, shape (n, 2)
        Unsheared metacal ellipticities of all the candidates (before the cut).
    selected : mapping
        For each of "1p", "1m", "2p", "2m", a boolean array of shape (n,): which candidates
        the cut keeps when it is evaluated on that version's quantities.
    delta : float
        The metacal shear step.
    weight : array_like, shape (n,), optional
        Per-object weights (default 1).

    Returns
    -------
    numpy.ndarray, shape (2, 2)
        R_S[i, j] = (⟨e_i⟩ over S(+δ_j) − ⟨e_i⟩ over S(−δ_j)) / 2δ.

    Raises
    ------
    InvalidArgumentError
        For mismatched shapes, a missing version, a non-positive delta or an empty
        selection.
    """
    e = np.asarray(e, dtype=np.float64)
    if e.ndim != 2 or e.shape[1] != 2:
        raise InvalidArgumentError(f"e: expected shape (n, 2), got {e.shape}")
    if not (np.isfinite(delta) and delta > 0):
        raise InvalidArgumentError("delta: must be positive")
    w = np.ones(len(e)) if weight is None else np.asarray(weight, dtype=np.float64)
    if w.shape != (len(e),):
        raise InvalidArgumentError(f"weight: expected shape ({len(e)},)")
    finite = np.all(np.isfinite(e), axis=1)
    response = np.empty((2, 2))
    for j, (plus, minus) in enumerate(_VERSIONS):
        means = []
        for name in (plus, minus):
            if name not in selected:
                raise InvalidArgumentError(f"selected: missing the {name!r} version")
            mask = np.asarray(selected[name], dtype=bool)
            if mask.shape != (len(e),):
                raise InvalidArgumentError(f"selected[{name!r}]: expected shape ({len(e)},)")
            keep = mask & finite & (w > 0)
            if not np.any(keep):
                raise InvalidArgumentError(f"selected[{name!r}]: selects no object")
            means.append(np.einsum("n,ni->i", w[keep], e[keep]) / w[keep].sum())
        response[:, j] = (means[0] - means[1]) / (2 * delta)
    return response
