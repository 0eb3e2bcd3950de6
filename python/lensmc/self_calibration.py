"""Self-calibration of the noise bias from noise realisations of each object's own model.

The paper (end of the MCMC subsection of Sect. 2, after Fenech Conti et al. 2017) removes
the ellipticity bias that noise causes by measuring it on the fitted model itself. Here,
per object group:

1. the group's fitted model (every member's MAP parameters and fluxes) is rendered in
   each exposure's stamp with that stamp's PSF, Jacobian and member positions
   (:func:`lensmc.measure.model_images`, exactly as the likelihood sees it);
2. K independent noise fields drawn from the stamp's weights (variance 1 / weight; masked
   pixels stay masked) are added to it, each realisation seeded from (seed, group's first
   id, k) alone, so the result never depends on where or next to what the group runs;
3. each realisation is fitted with the run's :class:`~lensmc.MeasureConfig` stopped at
   the MAP, and per member the bias is the mean over realisations of the fitted MAP
   ellipticity minus the model's, ``b = mean_k(e_k) - e_model``, with the standard error
   of that mean;
4. the corrected ellipticity is ``e_MAP - b``.

Why MAP fits of the realisations: K MCMC fits cost K times the run's chain (tens of
times a MAP fit each), and the quantity corrected is then the MAP (G1_MAP, G2_MAP), whose
noise bias the realisations measure like for like. The posterior mean of an MCMC run has
a different (smaller) noise bias; correcting it needs the realisations sampled too, which
this module does not do.

Why noise realisations rather than the paper's importance sampling: reweighting one
chain by likelihood ratios needs the chain to cover the realisations' posteriors, and its
weights degenerate (small effective sample size) exactly at the low SNR where the
correction matters; the paper reports no clear gain from it. Refitting costs more, but
each realisation is an honest measurement and the spread of the K results gives the
error of the bias directly.

The correction evaluates the bias at the fitted model rather than at the truth; the
difference is of higher order in 1/SNR (the benchmark ``benchmarks/self_calibration.py``
measures what is left).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Dict, List, Mapping, Optional, Sequence

import numpy as np

from ._arrays import FloatArray
from .config import map_only_config
from .errors import InvalidArgumentError
from .measure import MEASUREMENT_FLAGS, Exposure, MeasureConfig, measure_group, model_images
from .rendering import PSFConvolver, TemplateBank

__all__ = ["SelfcalStamp", "SelfcalResult", "self_calibrate", "selfcal_columns", "noise_rng",
           "DEFAULT_REALISATIONS", "MIN_SUCCESS_FRACTION", "MAX_ERROR_RATIO",
           "UNUSABLE_FLAGS"]

#: Default number of noise realisations per group (``PipelineConfig.selfcal_realisations``):
#: the bias estimate adds E_VAR / K to each corrected ellipticity's variance and costs K
#: MAP fits (``benchmarks/README.md``, self-calibration).
DEFAULT_REALISATIONS = 8

#: Fewer successful realisations than this fraction of K: SELFCAL_FAILED.
MIN_SUCCESS_FRACTION = 0.75

#: SELFCAL_FAILED when the spread of the realisations' ellipticities exceeds this many times
#: the object's own sqrt(E_VAR), i.e. SELFCAL_DG_ERR > MAX_ERROR_RATIO sqrt(E_VAR / K_used):
#: the fit of its model is unstable (it jumps between solutions), so its mean is no
#: reliable bias.
MAX_ERROR_RATIO = 2.0

#: Engine flags that make the fitted model unusable for a self-calibration (the object's
#: fit, or a realisation's fit, with any of them is not used).
UNUSABLE_FLAGS = (MEASUREMENT_FLAGS["NO_DATA"] | MEASUREMENT_FLAGS["OPTIMISER_FAILED"]
                  | MEASUREMENT_FLAGS["SAMPLER_FAILED"] | MEASUREMENT_FLAGS["BAD_FIT"]
                  | MEASUREMENT_FLAGS["NON_FINITE"])

# Flags of a realisation's fit that discard it (BAD_FIT is a statistical outcome there).
_FAILED_REALISATION = (MEASUREMENT_FLAGS["NO_DATA"] | MEASUREMENT_FLAGS["OPTIMISER_FAILED"]
                       | MEASUREMENT_FLAGS["NON_FINITE"])

# Domain separator of the realisations' noise streams (other streams use other words).
_STREAM = 0x5E1FCA1


@dataclass
class SelfcalStamp:
    """The geometry of one exposure's stamp of a group, as it was fitted.

    Attributes
    ----------
    weight : numpy.ndarray, shape (N, N)
        Inverse variance per pixel; 0 masks a pixel.
    convolver : PSFConvolver
    jacobian : numpy.ndarray, shape (2, 2)
    positions : numpy.ndarray, shape (n_objects, 2)
        Nominal (x, y) of each member in the stamp, 0-based pixels.
    """

    weight: FloatArray
    convolver: PSFConvolver
    jacobian: FloatArray
    positions: FloatArray


@dataclass
class SelfcalResult:
    """The self-calibration of one object.

    Attributes
    ----------
    e : numpy.ndarray, shape (2,)
        Corrected ellipticity ``e_map - bias`` (NaN when not `ok`).
    bias : numpy.ndarray, shape (2,)
        Mean realisation MAP minus the model's ellipticity.
    error : float
        Standard error of each component of `bias` (the two components' mean variance).
    realisations : int
        Realisations whose fit succeeded (and were used).
    reason : str
        Empty on success; otherwise why there is no correction.
    samples : numpy.ndarray, shape (n, 2)
        The realisations' MAP ellipticities (for diagnostics).
    """

    e: FloatArray
    bias: FloatArray
    error: float
    realisations: int
    reason: str = ""
    samples: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))

    @property
    def ok(self) -> bool:
        """Whether the correction is usable."""
        return not self.reason


def _failed(reason: str, used: int = 0, bias: Optional[FloatArray] = None,
            error: float = math.nan, samples: Optional[FloatArray] = None) -> SelfcalResult:
    nan = np.full(2, np.nan)
    return SelfcalResult(nan, nan if bias is None else bias, error, used, reason,
                         np.zeros((0, 2)) if samples is None else samples)


def noise_rng(seed: int, first_id: int, k: int) -> np.random.Generator:
    """The stream of realisation `k` of the group whose first engine id is `first_id`."""
    return np.random.default_rng([_STREAM, int(seed) % 2**63, int(first_id) % 2**64, int(k)])


def self_calibrate(stamps: Sequence[SelfcalStamp], ids: Sequence[int],
                   results: Sequence[Mapping[str, Any]], bank: TemplateBank,
                   config: Optional[MeasureConfig] = None,
                   realisations: int = DEFAULT_REALISATIONS,
                   noise_seed: Optional[int] = None,
                   e_var: Optional[Sequence[float]] = None) -> List[SelfcalResult]:
    """Self-calibrate the MAP ellipticities of a measured group.

    Parameters
    ----------
    stamps : sequence of SelfcalStamp
        The group's stamps as fitted, one per exposure.
    ids : sequence of int
        Engine ids of the members (they seed the realisations' fits like the run's).
    results : sequence of dict
        The :func:`~lensmc.measure_group` results of the members; their ``map`` (e1, e2,
        re, du, dv, flux_disc, flux_bulge), ``flags`` and ``e_var`` are used.
    bank : TemplateBank
    config : MeasureConfig, optional
        The run's configuration; the realisations are fitted with it stopped at the MAP.
    realisations : int
        K, the number of noise realisations (at least 2).
    noise_seed : int, optional
        Seeds the noise fields with ``ids[0]`` (default ``config.seed``). Objects given the
        same seed and first id get the same noise fields (e.g. the ±g twins of a benchmark).
    e_var : sequence of float, optional
        Per member, the ellipticity variance the error check compares with (default each
        result's ``e_var``).

    Returns
    -------
    list of SelfcalResult
        One per member, in order; failures carry a reason (never an exception for a
        per-object problem).

    Raises
    ------
    InvalidArgumentError
        For bad arguments (names the argument).
    """
    config = MeasureConfig() if config is None else config
    if not isinstance(realisations, (int, np.integer)) or isinstance(realisations, bool) \
            or realisations < 2:
        raise InvalidArgumentError(f"realisations: must be an integer >= 2, got "
                                   f"{realisations!r}")
    stamps = list(stamps)
    if not stamps or not all(isinstance(s, SelfcalStamp) for s in stamps):
        raise InvalidArgumentError("stamps: expected a non-empty sequence of SelfcalStamp")
    ids = [int(i) for i in ids]
    if len(ids) != len(results) or not ids:
        raise InvalidArgumentError("results: expected one result per id")
    variances = [float(r["e_var"]) for r in results] if e_var is None else \
        [float(v) for v in e_var]
    if len(variances) != len(ids):
        raise InvalidArgumentError("e_var: expected one value per id")
    seed = int(config.seed) if noise_seed is None else int(noise_seed)
    maps = np.array([np.asarray(r["map"], dtype=np.float64) for r in results])
    flags = [int(r["flags"]) for r in results]
    unusable = [f & UNUSABLE_FLAGS or maps.shape != (len(ids), 7)
                or not np.all(np.isfinite(maps[k])) or maps[k, 5] + maps[k, 6] <= 0
                for k, f in enumerate(flags)]
    if all(unusable):
        return [_failed("the fitted model is unusable (flagged fit or no MAP)")
                for _ in ids]
    # The usable members' model: an unusable member is left out of the realisations'
    # images but still fitted (its own light is then missing), like an unmodelled
    # neighbour; its result is a failure anyway.
    params = np.where(np.isfinite(maps), maps, 0.0)
    params[np.array(unusable, dtype=bool), 5:] = 0.0
    geometry = [Exposure(np.zeros_like(s.weight), s.weight, s.convolver, s.jacobian,
                         s.positions) for s in stamps]
    models = model_images(geometry, params[:, :5], params[:, 5:], bank, config.prior)
    fit_config: MeasureConfig = map_only_config(config)
    usable = [s.weight > 0 for s in stamps]
    sigmas = [np.where(u, 1.0 / np.sqrt(np.where(u, s.weight, 1.0)), 0.0)
              for s, u in zip(stamps, usable)]
    samples = np.full((realisations, len(ids), 2), np.nan)
    for k in range(realisations):
        rng = noise_rng(seed, ids[0], k)
        exposures = []
        for s, model, u, sigma in zip(stamps, models, usable, sigmas):
            data = np.where(u, model + sigma * rng.standard_normal(model.shape), 0.0)
            exposures.append(Exposure(data, s.weight, s.convolver, s.jacobian, s.positions))
        for j, r in enumerate(measure_group(exposures, ids, bank, fit_config)):
            e = np.array([r["map"][0], r["map"][1]], dtype=np.float64)
            if not int(r["flags"]) & _FAILED_REALISATION and np.all(np.isfinite(e)):
                samples[k, j] = e
    return [_summary(samples[:, j], maps[j], bool(unusable[j]), variances[j], realisations)
            for j in range(len(ids))]


def _summary(samples: np.ndarray, map_params: np.ndarray, unusable: bool, e_var: float,
             realisations: int) -> SelfcalResult:
    """One member's bias, error and checks from its realisations' MAP ellipticities."""
    if unusable:
        return _failed("the fitted model is unusable (flagged fit or no MAP)")
    good = samples[np.all(np.isfinite(samples), axis=1)]
    n = len(good)
    if n < max(2, math.ceil(MIN_SUCCESS_FRACTION * realisations)):
        return _failed(f"only {n} of {realisations} realisations were measured", n,
                       samples=good)
    e_model = map_params[:2]
    bias = good.mean(axis=0) - e_model
    error = math.sqrt(0.5 * float(np.sum(good.var(axis=0, ddof=1))) / n)
    if not (np.isfinite(e_var) and e_var > 0):
        return _failed("no E_VAR to check the bias error against", n, bias, error, good)
    if error > MAX_ERROR_RATIO * math.sqrt(e_var / n):
        return _failed(f"bias error {error:.3g} exceeds {MAX_ERROR_RATIO:g} sqrt(E_VAR / "
                       f"{n}) = {MAX_ERROR_RATIO * math.sqrt(e_var / n):.3g}", n, bias,
                       error, good)
    return SelfcalResult(e_model - bias, bias, error, n, "", good)


def selfcal_columns(result: SelfcalResult) -> Dict[str, Any]:
    """The SELFCAL_* column values of one object's successful result."""
    return {"SELFCAL_G1": float(result.e[0]), "SELFCAL_G2": float(result.e[1]),
            "SELFCAL_DG1": float(result.bias[0]), "SELFCAL_DG2": float(result.bias[1]),
            "SELFCAL_DG_ERR": float(result.error), "SELFCAL_NREAL": int(result.realisations)}
