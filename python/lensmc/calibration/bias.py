"""Shear bias from simulations with known shear: m, c, their errors, and the split into
measurement and selection terms.

The bias model (paper Eq. shear_bias) is, per component i,

    ε̂_i = (1 + m_i) g_i + c_i + n_i,

fitted by weighted least squares with the estimator and errors of the paper's App. E
(:func:`fit_line`). Shape-noise-cancelled clones (4 copies of a patch with the intrinsic
ellipticities rotated by 45°, same shear) are handled by passing their clone-set label as
`groups`; see :func:`fit_line` for why that changes the errors but not the estimate.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Dict, Optional, Tuple, Union

import numpy as np
import numpy.typing as npt
from astropy.table import Table

from .._arrays import ComplexArray, FloatArray, to_array
from ..errors import InvalidArgumentError
from ..simulation.shear import shear_ellipticity
from .inputs import as_components, as_vector, as_weights, require_finite

__all__ = [
    "MAGNITUDE_BINS",
    "BiasSplit",
    "LinearFit",
    "PSFLeakage",
    "ShearBias",
    "bias_split",
    "binned_shear_bias",
    "fit_line",
    "psf_leakage",
    "shear_bias",
    "sheared_ellipticity",
]

#: The paper's 12 bins in true magnitude, 20 < I_E < 24.5 (Sect. 4.2).
MAGNITUDE_BINS = np.linspace(20.0, 24.5, 13)

# Relative tolerance for "the shear is the same for every member of a clone set".
_GROUP_SHEAR_TOLERANCE = 1e-9


@dataclass(frozen=True)
class LinearFit:
    """A weighted least-squares straight line y = slope x + intercept, with App. E errors.

    Attributes
    ----------
    slope, intercept : float
        Best-fit parameters.
    slope_err, intercept_err : float
        Their standard errors, sqrt of the diagonal of (χ²/ν) F⁻¹.
    covariance : float
        Cov(slope, intercept) = -(χ²/ν) Σw x / δ.
    chi2 : float
        Weighted residual sum of squares Σ w (y - slope x - intercept)².
    dof : int
        ν = N_data - 2, N_data counting the independent points (objects or clone sets).
    """

    slope: float
    intercept: float
    slope_err: float
    intercept_err: float
    covariance: float
    chi2: float
    dof: int


@dataclass(frozen=True)
class ShearBias:
    """Multiplicative and additive bias per component, with standard errors.

    Attributes
    ----------
    m1, m2, c1, c2 : float
        Biases of the two components.
    m1_err, m2_err, c1_err, c2_err : float
        Their standard errors.
    n_objects : int
        Objects with positive weight that entered the fit.
    n_points : int
        Independent data points of the regression: objects, or clone sets with `groups`.
    """

    m1: float
    m1_err: float
    m2: float
    m2_err: float
    c1: float
    c1_err: float
    c2: float
    c2_err: float
    n_objects: int
    n_points: int

    @property
    def m(self) -> float:
        """Component average (m1 + m2) / 2."""
        return 0.5 * (self.m1 + self.m2)

    @property
    def m_err(self) -> float:
        """Error of :attr:`m`, treating the two components' errors as independent."""
        return 0.5 * float(np.hypot(self.m1_err, self.m2_err))

    @property
    def c(self) -> float:
        """Component average (c1 + c2) / 2."""
        return 0.5 * (self.c1 + self.c2)

    @property
    def c_err(self) -> float:
        """Error of :attr:`c`, treating the two components' errors as independent."""
        return 0.5 * float(np.hypot(self.c1_err, self.c2_err))

    @classmethod
    def _from_fits(cls, fit1: LinearFit, fit2: LinearFit, n_objects: int) -> ShearBias:
        n_points = fit1.dof + 2
        return cls(fit1.slope, fit1.slope_err, fit2.slope, fit2.slope_err,
                   fit1.intercept, fit1.intercept_err, fit2.intercept, fit2.intercept_err,
                   n_objects, n_points)

    def _plus(self, other: ShearBias) -> ShearBias:
        # The paper's total = measurement + selection, errors added in quadrature (Sect. 4.2).
        def q(a: float, b: float) -> float:
            return float(np.hypot(a, b))

        return ShearBias(self.m1 + other.m1, q(self.m1_err, other.m1_err),
                         self.m2 + other.m2, q(self.m2_err, other.m2_err),
                         self.c1 + other.c1, q(self.c1_err, other.c1_err),
                         self.c2 + other.c2, q(self.c2_err, other.c2_err),
                         self.n_objects, self.n_points)


@dataclass(frozen=True)
class BiasSplit:
    """Shear bias split into measurement and selection parts (paper Sect. 4.2).

    Attributes
    ----------
    measurement : ShearBias
        From regressing ε̂ - ε_sel on g: the shear-measurement method alone.
    selection : ShearBias
        From regressing ε_sel on g: detection, matching, weights, star/galaxy separation.
    total : ShearBias
        measurement + selection, errors added in quadrature, as the paper defines it. The
        central values equal a direct regression of ε̂ on g (the fit is linear in the data).
    """

    measurement: ShearBias
    selection: ShearBias
    total: ShearBias


@dataclass(frozen=True)
class PSFLeakage:
    """PSF leakage α_i = dc_i / dε_PSF,i from c_i = α_i ε_PSF,i + c0_i.

    Attributes
    ----------
    alpha1, alpha2 : float
        Leakage of the two components, with errors `alpha1_err`, `alpha2_err`.
    c0_1, c0_2 : float
        Additive bias extrapolated to a round PSF, with errors `c0_1_err`, `c0_2_err`.
    n_patches : int
        Number of (c, ε_PSF) points in the fit.
    """

    alpha1: float
    alpha1_err: float
    alpha2: float
    alpha2_err: float
    c0_1: float
    c0_1_err: float
    c0_2: float
    c0_2_err: float
    n_patches: int


def fit_line(y: npt.ArrayLike, x: npt.ArrayLike, weight: npt.ArrayLike,
             groups: Optional[npt.ArrayLike] = None) -> LinearFit:
    """Weighted least-squares line y = slope x + intercept with the paper's App. E errors.

    With J = (x, 1) the N x 2 Jacobian and w the diagonal weight matrix, minimising
    χ²(μ) = (y - Jμ)ᵀ w (y - Jμ) over μ = (slope, intercept) gives the normal equations
    F μ̂ = Jᵀ w y with the Fisher matrix

        F = Jᵀ w J = [[Σw x², Σw x], [Σw x, Σw]],   δ = det F = Σw x² Σw - (Σw x)².

    Inverting the 2 x 2 matrix gives App. E's explicit solution (with y = ε̂ - g, x = g,
    slope = m, intercept = c)

        m̂ = (Σw y x Σw - Σw y Σw x) / δ,      ĉ = (Σw y Σw x² - Σw y x Σw x) / δ.

    The weights need not be inverse variances, so the covariance is F⁻¹ rescaled by the
    goodness of fit, C_μ = (χ²/ν) F⁻¹ with χ² = Σw (y - m̂ x - ĉ)² and ν = N - 2:

        σ²_m = (χ²/ν) Σw / δ,    σ²_c = (χ²/ν) Σw x² / δ,    cov(m, c) = -(χ²/ν) Σw x / δ.

    This makes the errors independent of the weights' normalisation; they are exact for
    independent points whose noise variance is proportional to 1/w. The sums are evaluated
    about the weighted mean of x (δ = Σw · Σw (x - x̄)², and so on), which is algebraically
    the same but avoids the cancellation of the raw sums.

    Clone sets (`groups`): shape-noise-cancelled clones share one true shear and their
    intrinsic ellipticities sum to zero, so their residuals are strongly correlated and the
    per-object χ²/ν above would report the full shape noise. Because x is the same within a
    set, Σ_α w_α y_α x_α = Σ_G x_G W_G ȳ_G with W_G = Σ_{α∈G} w_α and ȳ_G the weighted
    mean of y over the set: the fit to the N_G set means with weights W_G has exactly the
    same F and μ̂. Only χ² and ν change, to those of the set means, which carry the
    residual (non-cancelled) noise; this is App. E applied to the independent data points.

    Parameters
    ----------
    y, x : array_like, shape (N,)
        Dependent and independent variables.
    weight : array_like, shape (N,)
        Non-negative weights; rows with zero weight are ignored (and may hold NaN).
    groups : array_like, shape (N,), optional
        Clone-set label per row (any integers or strings). `x` must be the same within a set.

    Returns
    -------
    LinearFit

    Raises
    ------
    InvalidArgumentError
        On malformed input, fewer than 3 independent points with positive weight, or no
        spread in `x`.
    """
    y = as_vector(y, "y")
    x = as_vector(x, "x", len(y))
    weight = as_weights(weight, len(y))
    keep = weight > 0
    y, x, weight = y[keep], x[keep], weight[keep]
    require_finite(y, "y")
    require_finite(x, "x")
    if groups is not None:
        labels = _group_labels(groups, len(keep))[keep]
        y, x, weight = _reduce_groups(y[:, None], x[:, None], weight, labels, "x")
        y, x = y[:, 0], x[:, 0]
    fit = _solve(y, x, weight)
    if fit is None:
        raise InvalidArgumentError(
            "y, x: need at least 3 independent points with positive weight and a spread in x"
        )
    return fit


def shear_bias(e: npt.ArrayLike, g: npt.ArrayLike, weight: npt.ArrayLike,
               groups: Optional[npt.ArrayLike] = None) -> ShearBias:
    """Multiplicative and additive shear bias, ε̂_i = (1 + m_i) g_i + c_i, per component.

    Parameters
    ----------
    e : array_like, shape (N, 2) or complex (N,)
        Measured ellipticity ε̂ of each object.
    g : array_like, shape (N, 2) or complex (N,)
        True (input) shear of each object.
    weight : array_like, shape (N,)
        Shear weights; zero-weight rows are ignored and may hold NaN.
    groups : array_like, shape (N,), optional
        Clone-set label (e.g. patch id) for shape-noise-cancelled clones; see
        :func:`fit_line`. The shear must be the same within a set.

    Returns
    -------
    ShearBias
    """
    e = as_components(e, "e")
    g = as_components(g, "g", len(e))
    weight = as_weights(weight, len(e))
    labels = None if groups is None else _group_labels(groups, len(e))
    result = _bias(e - g, g, weight, labels)
    if result is None:
        raise InvalidArgumentError(
            "e, g: need at least 3 independent points with positive weight and a spread in g"
        )
    return result


def bias_split(e: npt.ArrayLike, e_sel: npt.ArrayLike, g: npt.ArrayLike, weight: npt.ArrayLike,
               groups: Optional[npt.ArrayLike] = None) -> BiasSplit:
    """Total shear bias split into measurement and selection terms (paper Sect. 4.2).

    The selection bias is the bias of ε_sel, the true sheared ellipticity of the same
    selected objects, regressed on g. The measurement bias comes from regressing
    ε̂ - ε_sel on g, ε̂ - ε_sel = m_meas g + c_meas + n - n_sel: the shape noise common to
    both cancels object by object, so its errors are much smaller than those of the total.
    The total is their sum, with errors added in quadrature.

    Parameters
    ----------
    e : array_like, shape (N, 2) or complex (N,)
        Measured ellipticity ε̂.
    e_sel : array_like, shape (N, 2) or complex (N,)
        True sheared ellipticity of the same objects (see :func:`sheared_ellipticity`).
    g : array_like, shape (N, 2) or complex (N,)
        True shear.
    weight : array_like, shape (N,)
        Shear weights of the measured objects (the same weights are used in all fits).
    groups : array_like, shape (N,), optional
        Clone-set labels, as in :func:`shear_bias`.

    Returns
    -------
    BiasSplit
    """
    e = as_components(e, "e")
    e_sel = as_components(e_sel, "e_sel", len(e))
    g = as_components(g, "g", len(e))
    weight = as_weights(weight, len(e))
    labels = None if groups is None else _group_labels(groups, len(e))
    split = _split(e, e_sel, g, weight, labels)
    if split is None:
        raise InvalidArgumentError(
            "e, g: need at least 3 independent points with positive weight and a spread in g"
        )
    return split


def binned_shear_bias(e: npt.ArrayLike, g: npt.ArrayLike, weight: npt.ArrayLike, x: npt.ArrayLike,
                      bins: npt.ArrayLike = MAGNITUDE_BINS, e_sel: Optional[npt.ArrayLike] = None,
                      groups: Optional[npt.ArrayLike] = None) -> Table:
    """Shear bias in bins of a per-object variable (default: true magnitude, paper Sect. 4.2).

    Bin in a true quantity (input magnitude) rather than a measured one (SNR, size): those
    correlate with the shear and bias the binned result (Fenech Conti et al. 2017).

    Parameters
    ----------
    e, g, weight, groups
        As in :func:`shear_bias`.
    x : array_like, shape (N,)
        The binning variable; rows outside the bins (or with NaN) are left out.
    bins : array_like, optional
        Increasing bin edges; like numpy.histogram, bins are [lo, hi) except the last,
        which includes its upper edge. Default: 12 bins in 20 < I_E < 24.5.
    e_sel : array_like, shape (N, 2) or complex (N,), optional
        True sheared ellipticity; when given, each bin is split as in :func:`bias_split`.

    Returns
    -------
    astropy.table.Table
        One row per bin: ``x_low``, ``x_high``, ``x_mean`` (weighted mean of x),
        ``n_objects``, ``n_points``, then ``m1``, ``m1_err``, ``m2``, ``m2_err``, ``c1``,
        ``c1_err``, ``c2``, ``c2_err``, ``m``, ``m_err``, ``c``, ``c_err``. With `e_sel` these
        are the total, and the same columns suffixed ``_meas`` and ``_sel`` (``m1_meas``,
        ``m1_meas_err``, ...) hold the two parts. Bins with fewer than 3 independent points
        or no spread in g have NaN biases.
    """
    e = as_components(e, "e")
    g = as_components(g, "g", len(e))
    weight = as_weights(weight, len(e))
    x = as_vector(x, "x", len(e))
    bins = as_vector(bins, "bins")
    if len(bins) < 2 or np.any(np.diff(bins) <= 0) or not np.all(np.isfinite(bins)):
        raise InvalidArgumentError("bins: expected at least 2 finite, increasing edges")
    if e_sel is not None:
        e_sel = as_components(e_sel, "e_sel", len(e))
    labels = None if groups is None else _group_labels(groups, len(e))

    parts = ("",) if e_sel is None else ("", "_meas", "_sel")
    names = ["m1", "m2", "c1", "c2", "m", "c"]
    columns: Dict[str, npt.NDArray[Any]] = {"x_low": bins[:-1], "x_high": bins[1:]}
    columns["x_mean"] = np.full(len(bins) - 1, np.nan)
    columns["n_objects"] = np.zeros(len(bins) - 1, dtype=np.int64)
    columns["n_points"] = np.zeros(len(bins) - 1, dtype=np.int64)
    for part in parts:
        for name in names:
            columns[name + part] = np.full(len(bins) - 1, np.nan)
            columns[name + part + "_err"] = np.full(len(bins) - 1, np.nan)

    index = np.searchsorted(bins, x, side="right") - 1
    index[x == bins[-1]] = len(bins) - 2  # the last bin is closed, as in numpy.histogram
    in_range = (index >= 0) & (index < len(bins) - 1) & (weight > 0)
    for k in range(len(bins) - 1):
        rows = in_range & (index == k)
        w = weight[rows]
        columns["n_objects"][k] = int(np.count_nonzero(rows))
        if columns["n_objects"][k] == 0:
            continue
        columns["x_mean"][k] = float(np.sum(w * x[rows]) / np.sum(w))
        bin_labels = None if labels is None else labels[rows]
        results: Dict[str, Optional[ShearBias]]
        if e_sel is None:
            results = {"": _bias(e[rows] - g[rows], g[rows], w, bin_labels)}
        else:
            split = _split(e[rows], e_sel[rows], g[rows], w, bin_labels)
            results = {} if split is None else {
                "": split.total, "_meas": split.measurement, "_sel": split.selection}
        if not results or results[""] is None:
            continue
        columns["n_points"][k] = results[""].n_points
        for part, result in results.items():
            for name in names:
                columns[name + part][k] = getattr(result, name)
                columns[name + part + "_err"][k] = getattr(result, name + "_err")
    return Table(columns)


def psf_leakage(c: npt.ArrayLike, c_err: npt.ArrayLike, e_psf: npt.ArrayLike) -> PSFLeakage:
    """PSF leakage α from a straight-line fit of additive bias against PSF ellipticity.

    Fits c_i = α_i ε_PSF,i + c0_i per component across patches (or PSF realisations),
    weighting each c by 1/σ_c² and taking errors from App. E (:func:`fit_line`). Obtain
    the per-patch c and σ_c from :func:`shear_bias` (or the measurement/selection parts of
    :func:`bias_split`) on each patch's objects. The χ²/ν rescaling uses ν = n_patches - 2,
    so with the paper's 9 PSF realisations the error bars are themselves uncertain by about
    a quarter.

    Parameters
    ----------
    c : array_like, shape (n_patches, 2)
        Additive bias (c1, c2) of each patch.
    c_err : array_like, shape (n_patches, 2)
        Its standard errors; must be positive.
    e_psf : array_like, shape (n_patches, 2) or complex (n_patches,)
        PSF ellipticity of each patch.

    Returns
    -------
    PSFLeakage
    """
    c = as_components(c, "c")
    c_err = as_components(c_err, "c_err", len(c))
    e_psf = as_components(e_psf, "e_psf", len(c))
    for array, name in ((c, "c"), (c_err, "c_err"), (e_psf, "e_psf")):
        if not np.all(np.isfinite(array)):
            raise InvalidArgumentError(f"{name}: must be finite")
    if np.any(c_err <= 0):
        raise InvalidArgumentError("c_err: must be positive")
    fits = []
    for i in range(2):
        fit = _solve(c[:, i], e_psf[:, i], 1.0 / c_err[:, i] ** 2)
        if fit is None:
            raise InvalidArgumentError(
                "e_psf: need at least 3 patches and a spread in PSF ellipticity"
            )
        fits.append(fit)
    f1, f2 = fits
    return PSFLeakage(f1.slope, f1.slope_err, f2.slope, f2.slope_err,
                      f1.intercept, f1.intercept_err, f2.intercept, f2.intercept_err, len(c))


def sheared_ellipticity(e: npt.ArrayLike, g: npt.ArrayLike,
                        ) -> Union[ComplexArray, FloatArray]:
    """Apply a reduced shear g to intrinsic ellipticities ε = (a - b)/(a + b) e^{2iφ}.

    ε_s = (ε + g) / (1 + g* ε) for |g| < 1 (Seitz & Schneider 1997). For this ellipticity
    definition the mean of ε_s over an isotropic intrinsic population is exactly g, which
    is why it is the true sheared ellipticity ε_sel of the bias split.

    Parameters
    ----------
    e : array_like, shape (N, 2) or complex (N,)
        Intrinsic ellipticities, |ε| < 1.
    g : array_like, shape (N, 2) or complex (N,), or a complex scalar
        Reduced shear, |g| < 1; a scalar applies to all objects.

    Returns
    -------
    numpy.ndarray
        Sheared ellipticities, complex (N,) if `e` was complex, otherwise (N, 2).
    """
    complex_input = np.iscomplexobj(e)
    e = as_components(e, "e")
    if np.ndim(g) == 0:
        g = np.full(len(e), complex(to_array(g, "g")))
    g = as_components(g, "g", len(e))
    ec = e[:, 0] + 1j * e[:, 1]
    gc = g[:, 0] + 1j * g[:, 1]
    if np.any(np.abs(gc) >= 1):
        raise InvalidArgumentError("g: |g| must be below 1")
    if np.any(np.abs(ec) >= 1):
        raise InvalidArgumentError("e: |e| must be below 1")
    sheared = shear_ellipticity(ec, gc)
    return sheared if complex_input else np.stack([sheared.real, sheared.imag], axis=1)


def _group_labels(groups: npt.ArrayLike, length: int) -> npt.NDArray[np.intp]:
    labels = to_array(groups, "groups")
    if labels.ndim != 1 or len(labels) != length:
        raise InvalidArgumentError(f"groups: expected a 1-D array of {length} labels")
    return np.unique(labels, return_inverse=True)[1].ravel()


def _reduce_groups(y: FloatArray, x: FloatArray, weight: FloatArray, labels: npt.NDArray[np.intp],
                   x_name: str) -> Tuple[FloatArray, FloatArray, FloatArray]:
    """Weighted means of y (n, k) over each clone set, with the set's x (n, k) and weight sum.

    x must be the same for every member of a set (clones share one shear).
    """
    n_groups = int(labels.max()) + 1 if len(labels) else 0
    w_sum = np.bincount(labels, weight, n_groups).astype(np.float64, copy=False)
    members = np.bincount(labels, minlength=n_groups)
    present = w_sum > 0
    x_group = np.empty((n_groups, x.shape[1]))
    y_group = np.empty((n_groups, y.shape[1]))
    for j in range(x.shape[1]):
        x_group[:, j] = np.bincount(labels, x[:, j], n_groups) / np.maximum(members, 1)
        scatter = np.abs(x[:, j] - x_group[labels, j])
        if np.any(scatter > _GROUP_SHEAR_TOLERANCE * np.maximum(np.abs(x[:, j]), 1e-3)):
            raise InvalidArgumentError(
                f"groups: {x_name} differs within a clone set; clones must share one shear"
            )
    for j in range(y.shape[1]):
        y_group[:, j] = np.bincount(labels, weight * y[:, j], n_groups) / np.where(
            present, w_sum, 1.0)
    return y_group[present], x_group[present], w_sum[present]


def _solve(y: FloatArray, x: FloatArray, weight: FloatArray) -> Optional[LinearFit]:
    """App. E fit on rows that all have positive weight; None when it is undetermined."""
    if len(y) < 3:
        return None
    s = np.sum(weight)
    x_bar = np.sum(weight * x) / s
    y_bar = np.sum(weight * y) / s
    dx = x - x_bar
    sxx = np.sum(weight * dx**2)
    if not sxx > 1e-14 * s * max(x_bar**2, np.max(np.abs(dx)) ** 2):
        return None
    slope = np.sum(weight * dx * (y - y_bar)) / sxx
    intercept = y_bar - slope * x_bar
    chi2 = float(np.sum(weight * (y - slope * x - intercept) ** 2))
    dof = len(y) - 2
    scale = chi2 / dof
    # (χ²/ν) Σw/δ, (χ²/ν) Σw x²/δ and -(χ²/ν) Σw x/δ with δ = Σw · sxx.
    return LinearFit(
        slope=float(slope),
        intercept=float(intercept),
        slope_err=float(np.sqrt(scale / sxx)),
        intercept_err=float(np.sqrt(scale * (1.0 / s + x_bar**2 / sxx))),
        covariance=float(-scale * x_bar / sxx),
        chi2=chi2,
        dof=dof,
    )


def _bias(y: FloatArray, g: FloatArray, weight: FloatArray, labels: Optional[npt.NDArray[np.intp]],
          ) -> Optional[ShearBias]:
    """ShearBias of y = e - g (or any residual) on g, None when undetermined."""
    keep = weight > 0
    y, g, weight = y[keep], g[keep], weight[keep]
    require_finite(y, "e")
    require_finite(g, "g")
    n_objects = len(y)
    if labels is not None:
        y, g, weight = _reduce_groups(y, g, weight, labels[keep], "g")
    fits = [_solve(y[:, i], g[:, i], weight) for i in range(2)]
    if fits[0] is None or fits[1] is None:
        return None
    return ShearBias._from_fits(fits[0], fits[1], n_objects)


def _split(e: FloatArray, e_sel: FloatArray, g: FloatArray, weight: FloatArray,
           labels: Optional[npt.NDArray[np.intp]]) -> Optional[BiasSplit]:
    keep = weight > 0
    require_finite(e_sel[keep], "e_sel")
    measurement = _bias(e - e_sel, g, weight, labels)
    selection = _bias(e_sel - g, g, weight, labels)
    if measurement is None or selection is None:
        return None
    return BiasSplit(measurement, selection, measurement._plus(selection))
