"""PSF leakage α on a field whose PSF varies with position.

With one PSF per patch, α comes from the additive bias of each patch against its PSF
ellipticity (:func:`~.bias.psf_leakage`). When the PSF varies across each exposure, the
patches are replaced by cells of the detector: the objects of each cell of a
``cells`` x ``cells`` grid give one additive bias and one mean PSF ellipticity, and
:func:`~.bias.psf_leakage` fits the line through the cells.

The additive bias of a cell is the weighted mean of the *measurement* residual ε̂ - ε_true
(ε_true the object's true sheared ellipticity, as in :func:`~.bias.bias_split`): the shape
noise cancels object by object, so the error of α is set by the pixel noise alone, and its
error is the weighted standard error of that mean. A multiplicative bias adds m g to every
residual; with the same mix of patches (shears) in every cell it is common to the cells and
goes into the intercept c0, not into α.
"""

from __future__ import annotations

from typing import Sequence, Tuple

import numpy as np
import numpy.typing as npt
from astropy.table import Table

from ..errors import InvalidArgumentError
from .bias import PSFLeakage, psf_leakage
from .inputs import as_components, as_vector, as_weights

__all__ = ["field_psf_leakage"]


def field_psf_leakage(e: npt.ArrayLike, e_true: npt.ArrayLike, e_psf: npt.ArrayLike,
                      weight: npt.ArrayLike, x: npt.ArrayLike, y: npt.ArrayLike,
                      shape: Sequence[int], cells: int = 4) -> Tuple[PSFLeakage, Table]:
    """PSF leakage from cells of the detector (see the module notes).

    Parameters
    ----------
    e, e_true : array_like, shape (N, 2) or complex (N,)
        Measured and true sheared ellipticity of each object.
    e_psf : array_like, shape (N, 2) or complex (N,)
        PSF ellipticity at each object (e.g. the truth's PSF_E1, PSF_E2).
    weight : array_like, shape (N,)
        Non-negative weights; rows of zero weight are left out (and may hold NaN).
    x, y : array_like, shape (N,)
        Detector positions (0-based pixels) that assign the objects to cells.
    shape : (int, int)
        The detector's (rows, columns).
    cells : int
        Cells per axis (at least 2; 3 cells in all are the minimum of the line fit).

    Returns
    -------
    leakage : PSFLeakage
        α and c0 per component, with errors; ``n_patches`` counts the cells used.
    table : astropy.table.Table
        One row per cell with objects: ``x``, ``y`` (cell centre), ``n_objects``, ``c1``,
        ``c1_err``, ``c2``, ``c2_err``, ``e_psf1``, ``e_psf2`` (weighted means).

    Raises
    ------
    InvalidArgumentError
        On malformed input, or fewer than 3 cells with at least 2 weighted objects.
    """
    e = as_components(e, "e")
    n = len(e)
    e_true = as_components(e_true, "e_true", n)
    e_psf = as_components(e_psf, "e_psf", n)
    weight = as_weights(weight, n)
    x = as_vector(x, "x", n)
    y = as_vector(y, "y", n)
    if len(shape) != 2 or min(shape) <= 0:
        raise InvalidArgumentError(f"shape: expected (rows, columns), got {shape!r}")
    if not (isinstance(cells, (int, np.integer)) and cells >= 2):
        raise InvalidArgumentError(f"cells: expected an integer of at least 2, got {cells!r}")
    keep = weight > 0
    residual = e - e_true
    if not (np.all(np.isfinite(residual[keep])) and np.all(np.isfinite(e_psf[keep]))
            and np.all(np.isfinite(x[keep])) and np.all(np.isfinite(y[keep]))):
        raise InvalidArgumentError("e, e_true, e_psf, x, y: must be finite where weight > 0")
    rows, columns = shape
    ix = np.clip(np.floor(x / columns * cells), 0, cells - 1).astype(int)
    iy = np.clip(np.floor(y / rows * cells), 0, cells - 1).astype(int)
    out = []
    for j in range(cells):
        for i in range(cells):
            members = keep & (ix == i) & (iy == j)
            if np.count_nonzero(members) < 2:
                continue
            w = weight[members]
            s = w.sum()
            mean = (w[:, None] * residual[members]).sum(axis=0) / s
            # Standard error of a weighted mean: sqrt(Σ w² (r - r̄)²) / Σ w.
            err = np.sqrt((w[:, None] ** 2 * (residual[members] - mean) ** 2).sum(axis=0)) / s
            psf = (w[:, None] * e_psf[members]).sum(axis=0) / s
            out.append(((i + 0.5) * columns / cells, (j + 0.5) * rows / cells,
                        int(members.sum()), mean[0], err[0], mean[1], err[1], psf[0], psf[1]))
    if len(out) < 3:
        raise InvalidArgumentError("x, y: fewer than 3 cells hold 2 or more weighted objects")
    table = Table(rows=out, names=("x", "y", "n_objects", "c1", "c1_err", "c2", "c2_err",
                                   "e_psf1", "e_psf2"))
    # A cell of identical residuals would have zero error: floor it at the smallest
    # positive error so that the weighted fit stays defined.
    errors = np.stack([table["c1_err"], table["c2_err"]], axis=1)
    positive = errors[errors > 0]
    floor = positive.min() if len(positive) else 1.0
    errors = np.maximum(errors, floor)
    leakage = psf_leakage(np.stack([table["c1"], table["c2"]], axis=1), errors,
                          np.stack([table["e_psf1"], table["e_psf2"]], axis=1))
    return leakage, table
