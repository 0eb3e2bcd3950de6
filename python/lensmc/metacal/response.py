"""Metacalibration of one object group: five versions of every stamp, five fits, R.

For each exposure the stamp is deconvolved by its PSF, sheared by 0 and ±δ along each
component and reconvolved by one round Γ (:mod:`.images`); all exposures of a group share
the widest Γ their PSFs need (:mod:`.reconvolution`), so each version is one joint fit
with Γ as every exposure's model PSF. The same :class:`~lensmc.MeasureConfig` and seed fit
every version, so their common Monte Carlo noise cancels in the differences::

    R_ij = (e_i(+δ_j) − e_i(−δ_j)) / (2 δ),

and the shear estimate of an ensemble is ⟨e⟩ / ⟨R⟩ with e from the unsheared ("noshear")
version, measured with the same Γ (:func:`lensmc.calibration.metacal_shear`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from .._arrays import FloatArray, as_image, as_jacobian, to_array
from ..config import config_from_dict, config_to_dict
from ..errors import InvalidArgumentError
from ..measure import Exposure, MeasureConfig, measure_group
from ..rendering import PSFConvolver, TemplateBank
from .images import SHEAR_TYPES, StampGeometry, metacal_images, pixel_frame_psf, psf_profile
from .reconvolution import MetacalConfig, choose_reconvolution

__all__ = ["MetacalStamp", "MetacalResult", "MetacalVersions", "metacal_fit", "metacal_group",
           "metacal_versions", "response_matrix", "version_selections"]


@dataclass
class MetacalStamp:
    """One exposure's stamp of a group, with the PSF image metacal deconvolves.

    Attributes
    ----------
    data : numpy.ndarray, shape (N, N)
        Background-subtracted pixels (NaN allowed where `weight` is 0).
    weight : numpy.ndarray, shape (N, N)
        Inverse variance; 0 masks a pixel.
    psf : numpy.ndarray
        Oversampled pixel-frame PSF image without the pixel response (what
        :class:`lensmc.PSFConvolver` takes).
    jacobian : numpy.ndarray, shape (2, 2)
        Local WCS Jacobian, arcsec per pixel.
    positions : numpy.ndarray, shape (n_objects, 2)
        Nominal (x, y) of each object in the stamp, 0-based pixels.
    oversampling : int
    psf_centre : (float, float), optional
        The PSF's centre (0-based oversampled pixels); required for even sizes.
    """

    data: FloatArray
    weight: FloatArray
    psf: FloatArray
    jacobian: FloatArray
    positions: FloatArray
    oversampling: int = 3
    psf_centre: Optional[Tuple[float, float]] = None

    def __post_init__(self) -> None:
        self.data = as_image(self.data, "data")
        self.weight = as_image(self.weight, "weight")
        if self.data.shape != self.weight.shape or self.data.shape[0] != self.data.shape[1]:
            raise InvalidArgumentError("weight: expected the square shape of data")
        self.psf = as_image(self.psf, "psf")
        self.jacobian = as_jacobian(self.jacobian)
        self.positions = np.atleast_2d(to_array(self.positions, "positions", np.float64))
        if self.positions.ndim != 2 or self.positions.shape[1] != 2:
            raise InvalidArgumentError("positions: expected an (n_objects, 2) array of (x, y)")
        if int(self.oversampling) != self.oversampling or self.oversampling < 1:
            raise InvalidArgumentError("oversampling: must be a positive integer")
        if self.psf_centre is None and self.psf.shape[0] % 2 == 0:
            raise InvalidArgumentError("psf_centre: required for an even-sized PSF image")

    @property
    def scale(self) -> float:
        """Native pixel scale ``sqrt |det J|``, arcsec."""
        return math.sqrt(abs(float(np.linalg.det(self.jacobian))))


@dataclass
class MetacalResult:
    """Metacalibration of one object.

    Attributes
    ----------
    e, e_map : numpy.ndarray, shape (2,)
        Ellipticity of the unsheared version: posterior mean (as G1/G2) and MAP.
    R, R_map : numpy.ndarray, shape (2, 2)
        Shear response of `e` and of `e_map`; R[i, j] = d e_i / d g_j.
    fwhm : float
        FWHM of the reconvolution PSF Γ, arcsec.
    reason : str
        Empty on success; otherwise why the object has no response (NaN R and e).
    measurements : dict
        The engine's result dict of this object for each version (keys of SHEAR_TYPES).
    """

    e: FloatArray
    e_map: FloatArray
    R: FloatArray
    R_map: FloatArray
    fwhm: float
    reason: str = ""
    measurements: Dict[str, Dict[str, Any]] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """Whether the response was measured."""
        return not self.reason


def _failed(n: int, fwhm: float, reason: str) -> List[MetacalResult]:
    nan2, nan22 = np.full(2, np.nan), np.full((2, 2), np.nan)
    return [MetacalResult(nan2.copy(), nan2.copy(), nan22.copy(), nan22.copy(), fwhm, reason)
            for _ in range(n)]


def response_matrix(e_versions: Dict[str, FloatArray], delta: float) -> FloatArray:
    """R[i, j] = (e_i(+δ_j) − e_i(−δ_j)) / 2δ from the four sheared versions' (e1, e2).

    Parameters
    ----------
    e_versions : dict
        (e1, e2) by version name ("1p", "1m", "2p", "2m").
    delta : float

    Returns
    -------
    numpy.ndarray, shape (2, 2)
    """
    columns = [(np.asarray(e_versions[f"{j}p"]) - np.asarray(e_versions[f"{j}m"])) / (2 * delta)
               for j in (1, 2)]
    return np.column_stack(columns)


def _noise(stamp: MetacalStamp, rng: np.random.Generator) -> FloatArray:
    sigma = np.where(stamp.weight > 0, 1.0 / np.sqrt(np.maximum(stamp.weight, 1e-300)), 0.0)
    return rng.standard_normal(stamp.data.shape) * sigma


@dataclass
class MetacalVersions:
    """The five metacal versions of a group's stamps, ready to fit.

    Attributes
    ----------
    exposures : dict of list of Exposure
        By version name (keys of SHEAR_TYPES), one engine exposure per stamp, each with Γ
        as its PSF.
    fwhm : float
        FWHM of Γ, arcsec.
    delta : float
        The shear step.
    reason : str
        Empty when usable; otherwise why not (then `exposures` is empty).
    optimiser_tolerance : float
        MetacalConfig.optimiser_tolerance, for the fits.
    """

    exposures: Dict[str, List[Exposure]]
    fwhm: float
    delta: float
    reason: str = ""
    optimiser_tolerance: float = 1e-6


def metacal_versions(stamps: Sequence[MetacalStamp], ids: Sequence[int],
                     metacal: Optional[MetacalConfig] = None,
                     seed: int = 0) -> MetacalVersions:
    """Build the metacal versions of a group's stamps (no fitting).

    Parameters
    ----------
    stamps : sequence of MetacalStamp
        The group's stamps, one per exposure; each lists the same objects.
    ids : sequence of int
        Object ids; the fix-noise stamps are seeded from (seed, ids[0], exposure).
    metacal : MetacalConfig, optional
    seed : int

    Returns
    -------
    MetacalVersions
        With a reason and no exposures when a PSF cannot be deconvolved stably.
    """
    metacal = MetacalConfig() if metacal is None else metacal
    metacal.validate()
    stamps = list(stamps)
    if not stamps or not all(isinstance(s, MetacalStamp) for s in stamps):
        raise InvalidArgumentError("stamps: expected a non-empty sequence of MetacalStamp")
    ids = [int(i) for i in ids]
    if not ids or any(len(s.positions) != len(ids) for s in stamps):
        raise InvalidArgumentError("ids: expected one id per object of every stamp")
    choices = [choose_reconvolution(s.psf, s.oversampling, s.scale, metacal) for s in stamps]
    failed = [c for c in choices if not c.ok]
    if failed:
        return MetacalVersions({}, failed[0].fwhm, metacal.delta, failed[0].reason,
                               metacal.optimiser_tolerance)
    fwhm = max(c.fwhm for c in choices)
    import galsim  # after the checks: an optional dependency

    gamma = galsim.Gaussian(fwhm=fwhm)
    versions: Dict[str, List[Exposure]] = {name: [] for name in SHEAR_TYPES}
    for e, stamp in enumerate(stamps):
        usable = stamp.weight > 0
        data = np.where(usable & np.isfinite(stamp.data), stamp.data, 0.0)
        noise = None
        if metacal.fix_noise:
            noise = _noise(stamp, np.random.default_rng([int(seed) % 2**63, ids[0] % 2**63, e]))
        centre = (float(stamp.positions[:, 0].mean()), float(stamp.positions[:, 1].mean()))
        images = metacal_images(data, psf_profile(stamp.psf, stamp.oversampling, stamp.jacobian,
                                                  stamp.psf_centre),
                                gamma, StampGeometry(stamp.jacobian, centre), metacal.delta,
                                noise)
        weight = stamp.weight * (0.5 if metacal.fix_noise else 1.0)
        n = stamp.data.shape[0]
        gamma_image = pixel_frame_psf(gamma, stamp.oversampling, stamp.jacobian,
                                      _gamma_size(fwhm, stamp))
        convolver = PSFConvolver(gamma_image, stamp_size=n, oversampling=stamp.oversampling)
        for name, image in images.items():
            versions[name].append(Exposure(np.where(usable, image, 0.0), weight, convolver,
                                           stamp.jacobian, stamp.positions))
    return MetacalVersions(versions, fwhm, metacal.delta, "", metacal.optimiser_tolerance)


def _gamma_size(fwhm: float, stamp: MetacalStamp) -> int:
    """Γ's image side, oversampled pixels: ±4 FWHM (Γ̂ is then exact to ~1e-12)."""
    return 2 * int(math.ceil(4.0 * fwhm / stamp.scale * stamp.oversampling)) + 1


def _precise(config: MeasureConfig, tolerance: float) -> MeasureConfig:
    """A copy of `config` whose optimisers stop at `tolerance` at most."""
    copy: MeasureConfig = config_from_dict(config_to_dict(config))
    copy.optimiser.tolerance = min(copy.optimiser.tolerance, tolerance)
    copy.optimiser.gradient_tolerance = min(copy.optimiser.gradient_tolerance, tolerance)
    return copy


def metacal_fit(versions: MetacalVersions, ids: Sequence[int], bank: TemplateBank,
                config: Optional[MeasureConfig] = None) -> List[MetacalResult]:
    """Fit the five versions with one configuration and form each object's response.

    Parameters
    ----------
    versions : MetacalVersions
    ids : sequence of int
        As given to :func:`metacal_versions` (they seed the fits).
    bank : TemplateBank
    config : MeasureConfig, optional

    Returns
    -------
    list of MetacalResult
    """
    config = MeasureConfig() if config is None else config
    config = _precise(config, versions.optimiser_tolerance)
    ids = [int(i) for i in ids]
    if versions.reason:
        return _failed(len(ids), versions.fwhm, versions.reason)
    fits = {name: measure_group(exposures, ids, bank, config)
            for name, exposures in versions.exposures.items()}
    results = []
    for k in range(len(ids)):
        mean = {name: np.array([fits[name][k]["e1"], fits[name][k]["e2"]]) for name in fits}
        mode = {name: np.array([fits[name][k]["map"][0], fits[name][k]["map"][1]])
                for name in fits}
        results.append(MetacalResult(
            mean["noshear"], mode["noshear"], response_matrix(mean, versions.delta),
            response_matrix(mode, versions.delta), versions.fwhm,
            measurements={name: fits[name][k] for name in fits}))
    return results


def metacal_group(stamps: Sequence[MetacalStamp], ids: Sequence[int], bank: TemplateBank,
                  config: Optional[MeasureConfig] = None,
                  metacal: Optional[MetacalConfig] = None) -> List[MetacalResult]:
    """The metacalibration response of every object of a group.

    :func:`metacal_versions` then :func:`metacal_fit`; the fix-noise stamps are seeded from
    (config.seed, ids[0], exposure).

    Parameters
    ----------
    stamps : sequence of MetacalStamp
        The group's stamps, one per exposure; each lists the same objects.
    ids : sequence of int
        Object ids (as for :func:`lensmc.measure_group`).
    bank : TemplateBank
    config : MeasureConfig, optional
        The fit of every version (default ``MeasureConfig()``).
    metacal : MetacalConfig, optional

    Returns
    -------
    list of MetacalResult
        One per object; a PSF that cannot be deconvolved stably gives NaN responses and the
        reason (never an exception).
    """
    config = MeasureConfig() if config is None else config
    versions = metacal_versions(stamps, ids, metacal, int(config.seed))
    return metacal_fit(versions, ids, bank, config)


def version_selections(results: Sequence[MetacalResult],
                       cut: Callable[[Mapping[str, Any]], bool]
                       ) -> Dict[str, "np.ndarray[Any, np.dtype[np.bool_]]"]:
    """A cut evaluated on every version of every object, for the selection response.

    Parameters
    ----------
    results : sequence of MetacalResult
    cut : callable
        ``cut(measurement) -> bool`` on one engine result dict (e.g.
        ``lambda m: m["snr"] > 10 and m["re_circular"] > 0.15 and m["flags"] == 0``).

    Returns
    -------
    dict of numpy.ndarray
        By version name, a boolean array (one entry per result; False where the object
        has no response), for :func:`lensmc.calibration.selection_response` (the sheared
        versions) and to select the sample itself ("noshear").
    """
    out: Dict[str, "np.ndarray[Any, np.dtype[np.bool_]]"] = {}
    for name in SHEAR_TYPES:
        out[name] = np.array([bool(r.ok and cut(r.measurements[name])) for r in results],
                             dtype=bool)
    return out
