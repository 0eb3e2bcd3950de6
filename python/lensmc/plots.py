"""Diagnostic and calibration plots.

Every function takes arrays or calibration results, writes the figure to `path` (any
format matplotlib infers from the suffix) and returns the :class:`matplotlib.figure.Figure`.
Figures are drawn on their own Agg canvas, never through pyplot, so plotting neither needs
a display nor changes the caller's matplotlib backend or global figure list.

Requirement boxes follow the paper (Sect. 2.3 and the caption of its m-c figure): the
Euclid requirement on the knowledge of the bias is σ_m < 2e-3, σ_c < 3e-4, and the
target for the shear measurement alone is σ_m < 5e-4, σ_c < 5e-5 (Cropper et al. 2013).
"""

from __future__ import annotations

import math
import os
from typing import Any, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
import numpy.typing as npt
from astropy.table import Table
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from ._arrays import FloatArray, to_array
from .calibration.inputs import as_components, as_weights
from .calibration.bias import ShearBias
from .errors import InvalidArgumentError
from .output_files import atomic_output

__all__ = [
    "EUCLID_REQUIREMENT",
    "MEASUREMENT_TARGET",
    "plot_bias_binned",
    "plot_chi2_histogram",
    "plot_ellipticity_scatter",
    "plot_mc_plane",
    "plot_model_bias",
    "plot_psf_leakage_field",
    "plot_residuals",
]

#: Euclid requirement (σ_m, σ_c) on the knowledge of the shear bias (paper Sect. 2.3).
EUCLID_REQUIREMENT = (2e-3, 3e-4)
#: Target (σ_m, σ_c) for the shear-measurement bias alone (paper Sect. 2.3).
MEASUREMENT_TARGET = (5e-4, 5e-5)

# The paper marks component 1 with triangles and component 2 with circles.
_COMPONENT_MARKERS = ("^", "o")

#: An output file: a path or a file name.
PathLike = Union[str, "os.PathLike[str]"]


def _new_figure(**kwargs: Any) -> Figure:
    figure = Figure(layout="constrained", **kwargs)
    FigureCanvasAgg(figure)
    return figure


def _save(figure: Figure, path: PathLike, dpi: int = 120) -> Figure:
    # The format from the target's name: the temporary file's suffix is ".part".
    suffix = os.path.splitext(os.fspath(path))[1].lstrip(".") or None
    with atomic_output(path) as temporary:
        figure.savefig(temporary, dpi=dpi, format=suffix)
    return figure


def plot_mc_plane(biases: Mapping[str, ShearBias], path: PathLike,
                  requirement: Tuple[float, float] = EUCLID_REQUIREMENT,
                  target: Optional[Tuple[float, float]] = MEASUREMENT_TARGET) -> Figure:
    """Multiplicative against additive bias, per component, over the requirement boxes.

    Parameters
    ----------
    biases : mapping of str to ShearBias
        Results to show, by label (e.g. ``{"measurement": split.measurement,
        "selection": split.selection}``). Any object with the attributes m1, m2, c1, c2
        and their ``_err`` companions will do.
    path : str or path-like
        Output file.
    requirement : (float, float), optional
        (σ_m, σ_c) of the light box; default the Euclid requirement (2e-3, 3e-4).
    target : (float, float) or None, optional
        (σ_m, σ_c) of the dark box; default the measurement-only target (5e-4, 5e-5).

    Returns
    -------
    matplotlib.figure.Figure
    """
    if not biases:
        raise InvalidArgumentError("biases: give at least one result to plot")
    figure = _new_figure(figsize=(8, 4.5))
    ax = figure.add_subplot()
    boxes = [(requirement, "0.85", "Euclid requirement")]
    if target is not None:
        boxes.append((target, "0.6", "measurement target"))
    for (sm, sc), colour, label in boxes:
        ax.add_patch(Rectangle((-sm, -sc), 2 * sm, 2 * sc, color=colour, zorder=0,
                               label=f"{label} (|m|<{sm:g}, |c|<{sc:g})"))
    extent_m, extent_c = requirement
    colours = [f"C{k}" for k in range(10)]
    for k, (label, bias) in enumerate(biases.items()):
        for i, marker in enumerate(_COMPONENT_MARKERS, start=1):
            m, m_err = getattr(bias, f"m{i}"), getattr(bias, f"m{i}_err")
            c, c_err = getattr(bias, f"c{i}"), getattr(bias, f"c{i}_err")
            ax.errorbar(m, c, xerr=m_err, yerr=c_err, marker=marker, ls="none",
                        color=colours[k % 10], label=f"{label}, component {i}")
            extent_m = max(extent_m, abs(m) + m_err)
            extent_c = max(extent_c, abs(c) + c_err)
    ax.set_xlim(-1.15 * extent_m, 1.15 * extent_m)
    ax.set_ylim(-1.15 * extent_c, 1.15 * extent_c)
    ax.axhline(0, color="k", lw=0.5)
    ax.axvline(0, color="k", lw=0.5)
    ax.set_xlabel("multiplicative bias $m$")
    ax.set_ylabel("additive bias $c$")
    ax.ticklabel_format(style="sci", scilimits=(-2, 2))
    ax.legend(fontsize="x-small", loc="upper left", bbox_to_anchor=(1.02, 1.0))
    return _save(figure, path)


def plot_bias_binned(table: Table, path: PathLike, part: str = "",
                     requirement: Tuple[float, float] = EUCLID_REQUIREMENT,
                     xlabel: str = r"true $I_\mathrm{E}$") -> Figure:
    """Bias m and c against the binning variable, per component, with error bars.

    The shaded band is the requirement relaxed bin by bin as in the paper (Sect. 4.2): the
    per-bin variance is the total one increased by the drop in number count,
    σ_bin = σ_req sqrt(N_total / N_bin).

    Parameters
    ----------
    table : astropy.table.Table
        Output of :func:`lensmc.calibration.binned_shear_bias`.
    path : str or path-like
        Output file.
    part : {"", "_meas", "_sel"}, optional
        Which columns to plot: the total (default), measurement or selection part.
    requirement : (float, float), optional
        (σ_m, σ_c) for the whole sample; default the Euclid requirement (2e-3, 3e-4).
    xlabel : str, optional
        Label of the binning variable.

    Returns
    -------
    matplotlib.figure.Figure
    """
    if part not in ("", "_meas", "_sel"):
        raise InvalidArgumentError('part: expected "", "_meas" or "_sel"')
    if f"m1{part}" not in table.colnames:
        raise InvalidArgumentError(f"table: no column m1{part}; was e_sel given to the fit?")
    x = np.asarray(table["x_mean"], dtype=float)
    n = np.asarray(table["n_objects"], dtype=float)
    edges = np.append(np.asarray(table["x_low"], dtype=float), float(table["x_high"][-1]))
    relax = np.where(n > 0, np.sqrt(n.sum() / np.maximum(n, 1)), np.nan)
    figure = _new_figure(figsize=(6, 6))
    axes = figure.subplots(2, 1, sharex=True)
    offsets = 0.08 * np.diff(edges).min() * np.array([-1, 1])
    for ax, name, sigma in zip(axes, ("m", "c"), requirement):
        band = np.append(sigma * relax, sigma * relax[-1])
        ax.fill_between(edges, -band, band, step="post", color="0.85",
                        label=f"requirement ({sigma:g} overall)")
        for i, marker in enumerate(_COMPONENT_MARKERS, start=1):
            y = np.asarray(table[f"{name}{i}{part}"], dtype=float)
            err = np.asarray(table[f"{name}{i}{part}_err"], dtype=float)
            # Offset the two components sideways so their error bars do not overlap.
            ax.errorbar(x + offsets[i - 1], y, yerr=err, marker=marker, ls="none",
                        color=f"C{i - 1}", label=f"${name}_{i}$")
        ax.axhline(0, color="k", lw=0.5)
        ax.set_ylabel(f"${name}" + (f"_\\mathrm{{{part[1:]}}}$" if part else "$"))
        ax.ticklabel_format(axis="y", style="sci", scilimits=(-2, 2))
        # Above the panel, where it cannot hide a data point.
        ax.legend(fontsize="x-small", ncols=3, loc="lower center", bbox_to_anchor=(0.5, 1.0),
                  frameon=False)
    axes[-1].set_xlabel(xlabel)
    axes[-1].set_xlim(edges[0], edges[-1])
    return _save(figure, path)


def plot_residuals(data: npt.ArrayLike, model: npt.ArrayLike, weight: npt.ArrayLike,
                   path: PathLike, titles: Optional[Sequence[str]] = None) -> Figure:
    """Data, model and normalised residual images for chosen objects, one row each.

    Parameters
    ----------
    data, model, weight : sequence of 2-D arrays, or 3-D arrays (n_objects, ny, nx)
        Stamps of each object: pixel data, best-fit model, inverse-variance weight (0 for
        masked pixels, which are left blank).
    path : str or path-like
        Output file.
    titles : sequence of str, optional
        A label per object, shown at the left of its row.

    Returns
    -------
    matplotlib.figure.Figure
        Columns: data, model (same linear scale), and (data - model) sqrt(w), the residual
        in units of the pixel noise, on a fixed ±5σ scale.
    """
    stamps = []
    for name, value in (("data", data), ("model", model), ("weight", weight)):
        array = to_array(value, name, dtype=float)
        if array.ndim == 2:
            array = array[None]
        if array.ndim != 3 or array.shape[0] == 0:
            raise InvalidArgumentError(f"{name}: expected a stamp or a stack of stamps")
        stamps.append(array)
    data, model, weight = stamps
    if not data.shape == model.shape == weight.shape:
        raise InvalidArgumentError(
            f"data, model, weight: shapes differ ({data.shape}, {model.shape}, {weight.shape})")
    if titles is not None and len(titles) != len(data):
        raise InvalidArgumentError(f"titles: expected {len(data)} labels")
    n = len(data)
    figure = _new_figure(figsize=(7.5, 2.5 * n))
    axes = figure.subplots(n, 3, squeeze=False)
    for k in range(n):
        masked = weight[k] <= 0
        shown = np.where(masked, np.nan, data[k])
        fitted = np.where(masked, np.nan, model[k])
        sigma_inv = np.sqrt(np.where(masked, 0.0, weight[k]))
        residual = np.where(masked, np.nan, (data[k] - model[k]) * sigma_inv)
        finite = shown[np.isfinite(shown)]
        low, high = np.percentile(finite, [1, 99.5]) if finite.size else (0.0, 1.0)
        # Reach the model's peak so a bright core is not clipped to a flat patch.
        if np.any(np.isfinite(fitted)):
            high = max(high, float(np.nanmax(fitted)))
        panels = ((shown, "Data", dict(vmin=low, vmax=high, cmap="viridis")),
                  (fitted, "Model", dict(vmin=low, vmax=high, cmap="viridis")),
                  (residual, r"Residual / $\sigma$", dict(vmin=-5, vmax=5, cmap="RdBu_r")))
        for ax, (image, title, style) in zip(axes[k], panels):
            shown_image = ax.imshow(image, origin="lower", interpolation="nearest", **style)
            ax.set_xticks([])
            ax.set_yticks([])
            if k == 0:
                ax.set_title(title)
        figure.colorbar(shown_image, ax=axes[k, 2], shrink=0.8)
        if titles is not None:
            axes[k, 0].set_ylabel(str(titles[k]))
    return _save(figure, path)


def plot_chi2_histogram(chi2_nu: npt.ArrayLike, path: PathLike, dof: Optional[float] = None,
                        bins: int = 60) -> Figure:
    """Histogram of the reduced χ² of the fits, optionally against its expected density.

    Parameters
    ----------
    chi2_nu : array_like, shape (N,)
        χ²/ν of each fit; non-finite values are counted and left out.
    path : str or path-like
        Output file.
    dof : int, optional
        Typical ν; when given, the density of χ²_ν/ν for Gaussian noise is drawn over it.
    bins : int, optional
        Number of histogram bins over the 0.5-99.5 percentile range (outliers are counted
        in the legend rather than stretching the axis).

    Returns
    -------
    matplotlib.figure.Figure
    """
    values = to_array(chi2_nu, "chi2_nu", dtype=float).ravel()
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        raise InvalidArgumentError("chi2_nu: no finite values to plot")
    low, high = np.percentile(finite, [0.5, 99.5])
    if dof is not None:
        dof = int(dof)
        if dof < 1:
            raise InvalidArgumentError("dof: must be a positive integer")
        spread = 5 * math.sqrt(2.0 / dof)
        low, high = min(low, 1 - spread), max(high, 1 + spread)
    low = max(low, 0.0)
    if high <= low:  # all fits alike: give the histogram a unit-wide window
        high = low + 1.0
    outside = int(np.count_nonzero((finite < low) | (finite > high))) + values.size - finite.size
    figure = _new_figure(figsize=(5.5, 4))
    ax = figure.add_subplot()
    ax.hist(finite, bins=bins, range=(low, high), density=True, histtype="stepfilled",
            color="C0", alpha=0.6,
            label=f"{values.size} fits, median {np.median(finite):.3f}"
            + (f", {outside} outside" if outside else ""))
    if dof is not None:
        x = np.linspace(max(low, 1e-6), high, 400)
        half = 0.5 * dof
        # Density of χ²/ν: ν f_χ²(νx; ν), in logs so large ν does not overflow.
        log_pdf = (math.log(dof) - half * math.log(2) - math.lgamma(half)
                   + (half - 1) * np.log(dof * x) - 0.5 * dof * x)
        ax.plot(x, np.exp(log_pdf), color="k", label=rf"$\chi^2_\nu/\nu$, $\nu={dof}$")
    ax.axvline(1.0, color="k", lw=0.5, ls="--")
    ax.set_xlabel(r"$\chi^2/\nu$")
    ax.set_ylabel("density")
    ax.legend(fontsize="small", loc="upper right")
    return _save(figure, path)


def plot_ellipticity_scatter(e_true: npt.ArrayLike, e_meas: npt.ArrayLike, path: PathLike,
                             weight: Optional[npt.ArrayLike] = None) -> Figure:
    """Measured against input ellipticity, one panel per component.

    Parameters
    ----------
    e_true, e_meas : array_like, shape (N, 2) or complex (N,)
        Input (true, sheared) and measured ellipticities of the matched objects.
    path : str or path-like
        Output file.
    weight : array_like, shape (N,), optional
        Shear weights: zero-weight objects are left out and the quoted rms is weighted.

    Returns
    -------
    matplotlib.figure.Figure
    """
    true: FloatArray = as_components(e_true, "e_true")
    meas: FloatArray = as_components(e_meas, "e_meas", len(true))
    w: FloatArray = np.ones(len(true)) if weight is None else as_weights(weight, len(true))
    keep = (w > 0) & np.all(np.isfinite(true), axis=1) & np.all(np.isfinite(meas), axis=1)
    if not np.any(keep):
        raise InvalidArgumentError("e_meas: no finite, positively weighted objects to plot")
    true, meas, w = true[keep], meas[keep], w[keep]
    figure = _new_figure(figsize=(9, 4.5))
    axes = figure.subplots(1, 2)
    # Many points overlap: fade them with the sample size so the density stays visible.
    alpha = float(np.clip(300.0 / len(true), 0.05, 0.8))
    for i, ax in enumerate(axes):
        rms = math.sqrt(np.sum(w * (meas[:, i] - true[:, i]) ** 2) / np.sum(w))
        ax.scatter(true[:, i], meas[:, i], s=3, alpha=alpha, color="C0", lw=0,
                   rasterized=True)
        ax.plot([-1, 1], [-1, 1], color="k", lw=0.8)
        ax.text(0.04, 0.95, f"rms($\\hat\\epsilon-\\epsilon$) = {rms:.4f}\nN = {len(true)}",
                transform=ax.transAxes, va="top", fontsize="small")
        ax.set_xlim(-1, 1)
        ax.set_ylim(-1, 1)
        ax.set_xticks(np.linspace(-1, 1, 5))
        ax.set_yticks(np.linspace(-1, 1, 5))
        ax.set_aspect("equal")
        ax.set_xlabel(f"input $\\epsilon_{i + 1}$")
        ax.set_ylabel(f"measured $\\hat\\epsilon_{i + 1}$")
    return _save(figure, path)


def plot_model_bias(rows: Sequence[Mapping[str, Any]], path: PathLike, snr: float = math.inf,
                    requirement: float = EUCLID_REQUIREMENT[0]) -> Figure:
    """Multiplicative bias per galaxy family, uncalibrated against metacal-calibrated.

    Parameters
    ----------
    rows : sequence of mappings
        One per (family, SNR, estimator, calibrated) with keys ``family``, ``snr``,
        ``estimator`` ("map" or "mcmc"), ``calibrated`` (bool), ``bias`` (m1, m2, c1, c2)
        and ``error`` (their errors), as ``benchmarks/model_bias.py`` writes them.
    path : str or path-like
        Output file.
    snr : float
        The noise level to show (inf: noiseless).
    requirement : float
        Half-width of the shaded ``|m|`` band (default the Euclid requirement 2e-3).

    Returns
    -------
    matplotlib.figure.Figure
    """
    chosen = [r for r in rows if (float(r["snr"]) == snr or
                                  (math.isinf(snr) and math.isinf(float(r["snr"]))))]
    if not chosen:
        raise InvalidArgumentError(f"rows: none at snr = {snr}")
    families = list(dict.fromkeys(str(r["family"]) for r in chosen))
    figure = _new_figure(figsize=(9, 4.5))
    ax = figure.add_subplot()
    ax.axhspan(-requirement, requirement, color="0.88", zorder=0,
               label=f"|m| < {requirement:g}")
    styles = [("map", False, "C0", "MAP"), ("map", True, "C1", "MAP, metacal"),
              ("mcmc", False, "C2", "posterior mean"),
              ("mcmc", True, "C3", "posterior mean, metacal")]
    width = 0.8 / len(styles)
    for k, (estimator, calibrated, colour, label) in enumerate(styles):
        for i, marker in enumerate(_COMPONENT_MARKERS):
            xs, ms, es = [], [], []
            for f, family in enumerate(families):
                for r in chosen:
                    if (r["family"], r["estimator"], bool(r["calibrated"])) == \
                            (family, estimator, calibrated):
                        xs.append(f - 0.4 + (k + 0.25 + 0.5 * i) * width)
                        ms.append(float(r["bias"][i]))
                        es.append(float(r["error"][i]))
            if xs:
                ax.errorbar(xs, ms, yerr=np.nan_to_num(es), marker=marker, ls="none",
                            color=colour, label=f"{label}, m{i + 1}")
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xticks(range(len(families)), families)
    # Linear within the requirement, logarithmic beyond: percent-level and 1e-4-level biases
    # on one axis.
    ax.set_yscale("symlog", linthresh=requirement)
    ax.set_ylabel("multiplicative bias $m$")
    ax.set_title("model bias per family" + ("" if math.isinf(snr) else f", SNR {snr:g}")
                 + (" (noiseless)" if math.isinf(snr) else ""))
    ax.legend(fontsize="x-small", loc="upper left", bbox_to_anchor=(1.02, 1.0))
    return _save(figure, path)


def plot_psf_leakage_field(cells: Mapping[str, Table],
                           residuals: Mapping[str, Mapping[str, npt.ArrayLike]],
                           shape: Sequence[int], path: PathLike) -> Figure:
    """PSF leakage α across a detector and the PSF models' residuals across it.

    Top row, one panel per component: the additive bias c_i of each cell against the
    cell's PSF ellipticity ε_PSF,i, one colour per PSF model, with the fitted line c = α ε
    + c0 (the cells of :func:`~lensmc.calibration.field_psf_leakage`). Bottom row: maps
    of the PSF model minus the truth at the objects' positions, in ε1, ε2 and size (one
    row of three maps per fitted model).

    Parameters
    ----------
    cells : mapping of str to astropy.table.Table
        Per model (e.g. "truth", "psfex", "piff"): the cell table of
        :func:`~lensmc.calibration.field_psf_leakage`.
    residuals : mapping of str to mapping
        Per fitted model: arrays ``x``, ``y`` (pixels), ``de1``, ``de2``, ``dsize`` (model
        minus truth; size relative) as :func:`~lensmc.calibration.psf_fits.psf_residuals`
        gives them. May be empty.
    shape : (int, int)
        The detector's (rows, columns).
    path : str or path-like
        Output file.

    Returns
    -------
    matplotlib.figure.Figure
    """
    if not cells:
        raise InvalidArgumentError("cells: at least one model's cell table is needed")
    n_rows = 1 + len(residuals)
    figure = _new_figure(figsize=(12, 4.0 * n_rows))
    grid = figure.add_gridspec(n_rows, 6)
    for i in range(2):
        ax = figure.add_subplot(grid[0, 3 * i:3 * i + 3])
        for k, (name, table) in enumerate(cells.items()):
            x = np.asarray(table[f"e_psf{i + 1}"], dtype=np.float64)
            c = np.asarray(table[f"c{i + 1}"], dtype=np.float64)
            err = np.asarray(table[f"c{i + 1}_err"], dtype=np.float64)
            weight = 1.0 / np.maximum(err, 1e-12) ** 2
            slope, intercept = np.polyfit(x, c, 1, w=np.sqrt(weight))
            ax.errorbar(x, c, err, fmt=_COMPONENT_MARKERS[i], color=f"C{k}", ms=4, lw=0.8,
                        label=f"{name}: α{i + 1} = {slope:+.4f}")
            span = np.linspace(x.min(), x.max(), 2)
            ax.plot(span, slope * span + intercept, color=f"C{k}", lw=0.8)
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_xlabel(f"cell PSF $\\epsilon_{i + 1}$")
        ax.set_ylabel(f"cell $c_{i + 1}$ = mean($\\hat\\epsilon_{i + 1} - \\epsilon_{i + 1}$)")
        ax.legend(fontsize="small")
    rows, columns = shape
    for r, (name, values) in enumerate(residuals.items(), start=1):
        x = to_array(values["x"], "x")
        y = to_array(values["y"], "y")
        for k, (key, label) in enumerate((("de1", "Δε1"), ("de2", "Δε2"),
                                          ("dsize", "Δsize/size"))):
            ax = figure.add_subplot(grid[r, 2 * k:2 * k + 2])
            v = to_array(values[key], key)
            limit = float(np.nanmax(np.abs(v))) if np.any(np.isfinite(v)) else 1.0
            points = ax.scatter(x, y, c=v, s=14, cmap="RdBu_r", vmin=-limit, vmax=limit)
            figure.colorbar(points, ax=ax, shrink=0.8)
            ax.set_xlim(0, columns)
            ax.set_ylim(0, rows)
            ax.set_aspect("equal")
            ax.set_title(f"{name}: {label} (mean {np.nanmean(v):+.1e}, rms "
                         f"{np.nanstd(v):.1e})", fontsize="small")
            ax.set_xlabel("x (pixels)")
            ax.set_ylabel("y (pixels)")
    return _save(figure, path)
