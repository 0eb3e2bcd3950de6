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

The cell means throw away most of the lever arm (the spread of ε_PSF between objects of one
cell) and, with a few cells, leave α's error itself uncertain (ν = cells - 2).
:func:`object_psf_leakage` is the estimator to use with rotated clones: it regresses each
galaxy's clone-averaged residual on the PSF ellipticity at that galaxy's own position, with
the shear response fitted jointly:

    r_G,i = c_i + α_i ε_PSF,G,i + m_i g_G,i + n_G,i,

r_G the weighted mean of ε̂ - ε_true over the clones of galaxy G. Averaging the 4 clones
rotated by 45° cancels what is odd in the intrinsic ellipticity (the intrinsic shape itself,
the first-order response to it and its cross terms with ε_PSF), so that the scatter left is
the pixel noise and the part of each galaxy's model bias that does not rotate away. With
shears that differ between patches, m g is fitted instead of being left in the residual.
Errors: the regression covariance scaled by the measured scatter (χ²/ν of the set means),
and, independently, a bootstrap over the galaxies (clone sets).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import List, Optional, Sequence, Tuple

import numpy as np
import numpy.typing as npt
from astropy.table import Table

from ..errors import InvalidArgumentError
from .bias import PSFLeakage, psf_leakage
from .inputs import as_components, as_vector, as_weights

__all__ = ["ObjectPSFLeakage", "field_psf_leakage", "object_psf_leakage"]

_NAN = float("nan")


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


@dataclass(frozen=True)
class ObjectPSFLeakage:
    """PSF leakage from a per-galaxy regression (:func:`object_psf_leakage`).

    Attributes
    ----------
    alpha1, alpha2 : float
        The slope of the clone-averaged residual on the PSF ellipticity, per component.
    alpha1_err, alpha2_err : float
        Their errors from the regression covariance scaled by the fit's χ²/ν.
    alpha1_err_bootstrap, alpha2_err_bootstrap : float
        Their errors from the bootstrap over clone sets (NaN when ``bootstrap`` is 0).
    c1, c1_err, c2, c2_err : float
        The intercept (additive bias at ε_PSF = 0, g = 0).
    m1, m1_err, m2, m2_err : float
        The slope on the shear g, fitted jointly (NaN when no shear was given).
    scatter1, scatter2 : float
        Weighted rms of the set means about the fit, sqrt(χ²/ν / mean weight) (what sets
        the errors: about scatter / (lever sqrt(n_sets)) for α).
    lever1, lever2 : float
        Weighted rms of ε_PSF about its mean across the sets (the lever arm).
    n_sets : int
        Clone sets (galaxies) in the fit.
    n_objects : int
        Rows in those sets.
    n_clipped : int
        Complete sets left out by the outlier clipping.
    """

    alpha1: float
    alpha1_err: float
    alpha2: float
    alpha2_err: float
    alpha1_err_bootstrap: float
    alpha2_err_bootstrap: float
    c1: float
    c1_err: float
    c2: float
    c2_err: float
    m1: float
    m1_err: float
    m2: float
    m2_err: float
    scatter1: float
    scatter2: float
    lever1: float
    lever2: float
    n_sets: int
    n_objects: int
    n_clipped: int


def _set_means(values: np.ndarray, labels: np.ndarray, weight: np.ndarray,
               total: np.ndarray) -> np.ndarray:
    """Weighted means of the columns of `values` (n, k) over each set."""
    return np.stack([np.bincount(labels, weight * values[:, j], len(total)) / total
                     for j in range(values.shape[1])], axis=1)


def _weighted_fit(y: np.ndarray, design: np.ndarray,
                  w: np.ndarray) -> Tuple[np.ndarray, np.ndarray, float]:
    """Weighted least squares: coefficients, their covariance scaled by χ²/ν, and χ²/ν."""
    root = np.sqrt(w)
    a, b = design * root[:, None], y * root
    coefficients, *_ = np.linalg.lstsq(a, b, rcond=None)
    dof = len(y) - design.shape[1]
    scale = float(np.sum((b - a @ coefficients) ** 2)) / dof
    covariance = scale * np.linalg.inv(a.T @ a)
    return coefficients, covariance, scale


def object_psf_leakage(e: npt.ArrayLike, e_true: npt.ArrayLike, e_psf: npt.ArrayLike,
                       weight: npt.ArrayLike, groups: Optional[npt.ArrayLike] = None,
                       g: Optional[npt.ArrayLike] = None, bootstrap: int = 500,
                       seed: int = 0, clip: Optional[float] = None) -> ObjectPSFLeakage:
    """PSF leakage from each galaxy's clone-averaged residual against its own PSF ε.

    See the module notes for the model and why clone sets matter.

    Parameters
    ----------
    e, e_true : array_like, shape (N, 2) or complex (N,)
        Measured and true sheared ellipticity of each object.
    e_psf : array_like, shape (N, 2) or complex (N,)
        PSF ellipticity at each object (the clones of a set share their position, so it
        is averaged over the set).
    weight : array_like, shape (N,)
        Non-negative weights; rows of zero weight are left out (and may hold NaN).
    groups : array_like, shape (N,), optional
        Clone-set label of each row (e.g. patch and source number). Sets with fewer
        weighted members than the fullest set are left out: a missing clone leaves the
        intrinsic shape in the set's mean. Default: every row is its own set.
    g : array_like, shape (N, 2) or complex (N,), optional
        The true shear of each row (the same within a set); its response m is then fitted
        jointly with α. Without it, m g stays in the residual.
    bootstrap : int
        Bootstrap resamplings of the sets for the second error (0: none).
    seed : int
        Seed of the bootstrap (the result is the same for the same input and seed).
    clip : float, optional
        Leave out, iteratively, the sets whose residual from the fit lies more than `clip`
        robust standard deviations (1.4826 x the median absolute deviation) from the median
        in either component: a few catastrophic model failures otherwise set the error.
        ``n_clipped`` says how many; default: none left out.

    Returns
    -------
    ObjectPSFLeakage

    Raises
    ------
    InvalidArgumentError
        On malformed input, non-finite values where the weight is positive, too few
        sets for the fit, or no spread in ε_PSF (or in g).
    """
    e = as_components(e, "e")
    n = len(e)
    e_true = as_components(e_true, "e_true", n)
    e_psf = as_components(e_psf, "e_psf", n)
    weight = as_weights(weight, n)
    shear = None if g is None else as_components(g, "g", n)
    if clip is not None and not (isinstance(clip, (int, float)) and clip > 0):
        raise InvalidArgumentError(f"clip: expected a positive number, got {clip!r}")
    if not (isinstance(bootstrap, (int, np.integer)) and bootstrap >= 0):
        raise InvalidArgumentError(f"bootstrap: expected a non-negative integer, got "
                                   f"{bootstrap!r}")
    if groups is None:
        labels = np.arange(n)
    else:
        raw = np.asarray(groups)
        if raw.ndim != 1 or len(raw) != n:
            raise InvalidArgumentError(f"groups: expected a 1-D array of {n} labels")
        labels = np.unique(raw, return_inverse=True)[1].ravel()
    keep = weight > 0
    residual = e - e_true
    columns = [residual, e_psf] + ([] if shear is None else [shear])
    if not all(np.all(np.isfinite(c[keep])) for c in columns):
        raise InvalidArgumentError("e, e_true, e_psf, g: must be finite where weight > 0")
    labels, weight = labels[keep], weight[keep]
    n_labels = int(labels.max()) + 1 if len(labels) else 0
    members = np.bincount(labels, minlength=n_labels)
    full = members == members.max() if len(labels) else members > 0
    inside = full[labels]
    labels = np.unique(labels[inside], return_inverse=True)[1].ravel()
    weight = weight[inside]
    stacked = np.concatenate([c[keep][inside] for c in columns], axis=1)
    total = np.bincount(labels, weight)
    means = _set_means(stacked, labels, weight, total)
    n_sets = len(total)
    parameters = 3 if shear is not None else 2
    if n_sets < parameters + 2:
        raise InvalidArgumentError(f"groups: {n_sets} complete clone sets with positive weight; "
                                   f"at least {parameters + 2} needed")

    def fit(rows: np.ndarray, i: int) -> Tuple[np.ndarray, np.ndarray, float]:
        design = [np.ones(len(rows)), means[rows, 2 + i]]
        if shear is not None:
            design.append(means[rows, 4 + i])
        return _weighted_fit(means[rows, i], np.stack(design, axis=1), total[rows])

    for i in range(2):
        for column, name in ((2 + i, "e_psf"), (4 + i, "g")):
            if column < means.shape[1] and not np.ptp(means[:, column]) > 0:
                raise InvalidArgumentError(f"{name}: no spread in component {i + 1} across "
                                           f"the sets")

    def fit_both(rows: np.ndarray) -> List[Tuple[np.ndarray, np.ndarray, float]]:
        try:
            return [fit(rows, i) for i in range(2)]
        except np.linalg.LinAlgError:
            raise InvalidArgumentError("e_psf, g: the design is singular (collinear "
                                       "columns)") from None

    selected = np.ones(n_sets, dtype=bool)
    results = fit_both(np.flatnonzero(selected))
    if clip is not None:
        # Iterate: residuals of every set from the fit to the kept sets, their robust
        # spread (MAD) over the kept sets, keep what lies within clip spreads in both.
        for _ in range(20):
            kept = np.flatnonzero(selected)
            inside_both = np.ones(n_sets, dtype=bool)
            for i, (coefficients, _, _) in enumerate(results):
                design = [np.ones(n_sets), means[:, 2 + i]]
                if shear is not None:
                    design.append(means[:, 4 + i])
                r = means[:, i] - np.stack(design, axis=1) @ coefficients
                spread = 1.4826 * np.median(np.abs(r[kept] - np.median(r[kept])))
                inside_both &= np.abs(r - np.median(r[kept])) <= clip * spread
            if np.array_equal(inside_both, selected) or inside_both.sum() < parameters + 2:
                break
            selected = inside_both
            results = fit_both(np.flatnonzero(selected))
    kept = np.flatnonzero(selected)
    w = total[kept] / total[kept].sum()
    summary = []
    for i, (coefficients, covariance, scale) in enumerate(results):
        x = means[kept, 2 + i]
        lever = float(np.sqrt(np.sum(w * (x - np.sum(w * x)) ** 2)))
        summary.append((coefficients, np.sqrt(np.diag(covariance)),
                        float(np.sqrt(scale / np.mean(total[kept]))), lever))
    boot = [_NAN, _NAN]
    if bootstrap:
        rng = np.random.default_rng(seed)
        draws: List[List[float]] = [[], []]
        for _ in range(bootstrap):
            rows = kept[rng.integers(0, len(kept), len(kept))]
            for i in range(2):
                try:
                    draws[i].append(float(fit(rows, i)[0][1]))
                except np.linalg.LinAlgError:  # a draw with no spread: skip it
                    continue
        boot = [float(np.std(d, ddof=1)) if len(d) > 1 else _NAN for d in draws]
    (c1, e1, s1, l1), (c2, e2, s2, l2) = summary
    per_set = np.bincount(labels, minlength=n_sets)
    return ObjectPSFLeakage(
        alpha1=float(c1[1]), alpha1_err=float(e1[1]), alpha2=float(c2[1]),
        alpha2_err=float(e2[1]), alpha1_err_bootstrap=boot[0], alpha2_err_bootstrap=boot[1],
        c1=float(c1[0]), c1_err=float(e1[0]), c2=float(c2[0]), c2_err=float(e2[0]),
        m1=float(c1[2]) if shear is not None else _NAN,
        m1_err=float(e1[2]) if shear is not None else _NAN,
        m2=float(c2[2]) if shear is not None else _NAN,
        m2_err=float(e2[2]) if shear is not None else _NAN,
        scatter1=s1, scatter2=s2, lever1=l1, lever2=l2,
        n_sets=int(len(kept)), n_objects=int(per_set[kept].sum()),
        n_clipped=int(n_sets - len(kept)))
