"""Measurement of object groups: the Python face of the C++ measurement engine.

A group (1..N objects) is measured from its stamps in one or more exposures. Each
:class:`Exposure` holds one exposure's stamp (data, inverse-variance weights), its PSF
convolver, its local WCS Jacobian and the objects' pixel positions in the stamp.
:func:`measure_group` pre-optimises, samples the posterior by tempered MCMC (or stops at the
MAP) and returns one dict of estimates and diagnostics per object.
"""

import copy
from typing import Any, List, Optional, Sequence

import numpy as np

from . import _core
from ._arrays import as_image, as_jacobian, to_array
from ._scalars import as_integers
from .errors import InvalidArgumentError
from .rendering import PSFConvolver, TemplateBank

__all__ = ["Exposure", "MeasureConfig", "SamplerKind", "GradientAlgorithm", "MEASUREMENT_FLAGS", "FLAGS_VERSION",
           "PIPELINE_FLAGS_VERSION", "FLAG_TABLE", "MEASUREMENT_RECORD", "PARAMETER_NAMES",
           "empty_measurement", "measure_group", "model_images"]

#: The configuration of a measurement (prior, optimiser, sampler, weights, seed), with the
#: paper's defaults; nested fields as ``config.sampler.burn_in``.
MeasureConfig = _core.MeasureConfig
#: The MCMC samplers (``config.sampler.kind``).
SamplerKind = _core.SamplerKind
#: The gradient algorithms of the pre-optimisation (``config.optimiser.gradient_algorithm``).
GradientAlgorithm = _core.GradientAlgorithm
#: The library's field table of a measured object, one dict per field (key, column, dtype,
#: unit, description, owner, kind); :mod:`lensmc.record` presents it.
MEASUREMENT_RECORD = tuple(dict(field) for field in _core.MEASUREMENT_RECORD)
#: The library's flag table, engine and pipeline flags, one dict per flag (name, bit, owner,
#: description).
FLAG_TABLE = tuple(dict(flag) for flag in _core.FLAG_TABLE)
#: Bit values of the measurement (engine) flags, by name.
MEASUREMENT_FLAGS = {flag["name"]: flag["bit"] for flag in FLAG_TABLE if flag["owner"] == "engine"}
#: Version of the engine's flag definitions.
FLAGS_VERSION: int = _core.FLAGS_VERSION
#: Version of the pipeline's flag definitions.
PIPELINE_FLAGS_VERSION: int = _core.PIPELINE_FLAGS_VERSION
#: Names of one object's parameters in layout order (the columns of MAP records and chains:
#: single-object chains have the first five, joint ones all seven).
PARAMETER_NAMES = tuple(_core.PARAMETER_NAMES)


def empty_measurement() -> dict:
    """The result dict of an object nothing was measured for (NaN estimates, zero weights).

    Returns
    -------
    dict
        A fresh copy, with the keys of a :func:`measure_group` result.
    """
    return copy.deepcopy(_core.EMPTY_MEASUREMENT)


class Exposure:
    """One exposure's stamp around an object group.

    Parameters
    ----------
    data : array_like, shape (N, N)
        Background-subtracted pixels in the flux units of the fit (e-/s); NaN is allowed
        where `weight` is 0.
    weight : array_like, shape (N, N)
        Inverse variance per pixel; 0 masks a pixel.
    convolver : PSFConvolver
        The exposure's PSF for stamps of this size.
    jacobian : array_like, shape (2, 2)
        Local WCS Jacobian [[du/dx, du/dy], [dv/dx, dv/dy]] in arcsec per pixel.
    positions : array_like, shape (n_objects, 2)
        Nominal (x, y) pixel position of each object in the stamp (0-based).
    astrometric_offset : (float, float)
        Correction (du, dv) in arcsec added to every object's position in this exposure.
    """

    def __init__(self, data, weight, convolver, jacobian, positions,
                 astrometric_offset=(0.0, 0.0)):
        if not isinstance(convolver, PSFConvolver):
            raise InvalidArgumentError("convolver: expected a lensmc.PSFConvolver")
        positions = np.atleast_2d(to_array(positions, "positions", np.float64))
        if positions.ndim != 2 or positions.shape[1] != 2 or len(positions) == 0:
            raise InvalidArgumentError("positions: expected an (n_objects, 2) array of (x, y)")
        if not np.all(np.isfinite(positions)):
            raise InvalidArgumentError("positions: must be finite")
        j = as_jacobian(jacobian)
        offset = to_array(astrometric_offset, "astrometric_offset", np.float64)
        if offset.shape != (2,) or not np.all(np.isfinite(offset)):
            raise InvalidArgumentError("astrometric_offset: expected two finite numbers "
                                       "(du, dv) in arcsec")
        du, dv = float(offset[0]), float(offset[1])
        self.convolver = convolver
        self._core = _core.ExposureStamp(
            as_image(data, "data"), as_image(weight, "weight"), convolver._core,
            _core.Jacobian(j[0, 0], j[0, 1], j[1, 0], j[1, 1]),
            [tuple(p) for p in positions], du, dv,
        )


def measure_group(exposures, ids, bank, config=None):
    """Measure one object group.

    Parameters
    ----------
    exposures : sequence of Exposure
        The group's stamps, one per exposure; every one lists the same objects.
    ids : sequence of int
        One non-negative integer id per object; the group's random stream is seeded from
        (config.seed, ids[0]).
    bank : TemplateBank
    config : MeasureConfig, optional
        Defaults to ``MeasureConfig()``.

    Returns
    -------
    list of dict
        One dict per object, with a key for every engine field of the measurement record
        (:data:`lensmc.record.FIELDS`: estimates, covariance, weights, fit statistics, MCMC
        diagnostics, the MAP estimate, call counts, flags (see MEASUREMENT_FLAGS) and the
        chain if kept).
    """
    exposures = _checked(exposures, bank)
    # The engine's ids are unsigned 64-bit: anything else is refused here, not truncated.
    ids = as_integers(ids, "ids", minimum=0, maximum=2**64 - 1)
    config = MeasureConfig() if config is None else config
    if not isinstance(config, MeasureConfig):
        raise InvalidArgumentError(f"config: expected a lensmc.MeasureConfig, got "
                                   f"{type(config).__name__}")
    likelihood = _core.Likelihood(bank._core, [e._core for e in exposures], config.prior)
    return _core.measure_group(likelihood, ids, config)


def model_images(exposures: Sequence["Exposure"], params: Any, fluxes: Any, bank: TemplateBank,
                 prior: Optional[Any] = None) -> List[np.ndarray]:
    """The model of a group in each of its stamps, exactly as the likelihood fits it.

    Parameters
    ----------
    exposures : sequence of Exposure
        The group's stamps (their data and weights are not used, only the geometry).
    params : array_like, shape (n_objects, 5)
        Per object (e1, e2, re, du, dv): ellipticity, disc scale length (arcsec) and offset
        (arcsec) from the object's nominal position, as in a :func:`measure_group` result.
    fluxes : array_like, shape (n_objects, 2)
        Per object (flux_disc, flux_bulge), in the flux units of the data.
    bank : TemplateBank
    prior : lensmc Prior, optional
        Only its bounds are checked by the likelihood; defaults to ``MeasureConfig().prior``.

    Returns
    -------
    list of numpy.ndarray
        One (N, N) model stamp per exposure.
    """
    exposures = _checked(exposures, bank)
    prior = MeasureConfig().prior if prior is None else prior
    likelihood = _core.Likelihood(bank._core, [e._core for e in exposures], prior)
    params = np.atleast_2d(np.asarray(params, dtype=np.float64))
    fluxes = np.atleast_2d(np.asarray(fluxes, dtype=np.float64))
    if params.shape != (likelihood.objects, 5):
        raise InvalidArgumentError(f"params: expected shape ({likelihood.objects}, 5) "
                                   f"(e1, e2, re, du, dv per object), got {params.shape}")
    if fluxes.shape != (likelihood.objects, 2):
        raise InvalidArgumentError(f"fluxes: expected shape ({likelihood.objects}, 2) "
                                   f"(disc, bulge per object), got {fluxes.shape}")
    galaxies = [_core.GalaxyParams(*(float(v) for v in p)) for p in params]
    flat = [float(v) for v in fluxes.ravel()]
    return [likelihood.model(galaxies, flat, e) for e in range(likelihood.exposures)]


def _checked(exposures, bank):
    """`exposures` as a list, after checking it and `bank`."""
    if not isinstance(bank, TemplateBank):
        raise InvalidArgumentError("bank: expected a lensmc.TemplateBank")
    if isinstance(exposures, Exposure):
        exposures = [exposures]
    try:
        exposures = list(exposures)
    except TypeError:
        raise InvalidArgumentError("exposures: expected a non-empty sequence of "
                                   "lensmc.Exposure") from None
    if not exposures or not all(isinstance(e, Exposure) for e in exposures):
        raise InvalidArgumentError("exposures: expected a non-empty sequence of lensmc.Exposure")
    return exposures
