"""Measurement of object groups: the Python face of the C++ measurement engine.

A group (1..N objects) is measured from its stamps in one or more exposures. Each
:class:`Exposure` holds one exposure's stamp (data, inverse-variance weights), its PSF
convolver, its local WCS Jacobian and the objects' pixel positions in the stamp.
:func:`measure_group` pre-optimises, samples the posterior by tempered MCMC (or stops at the
MAP) and returns one dict of estimates and diagnostics per object.
"""

import numpy as np

from . import _core
from ._arrays import as_image, as_jacobian
from .errors import InvalidArgumentError
from .rendering import PSFConvolver, TemplateBank

__all__ = ["Exposure", "MeasureConfig", "MEASUREMENT_FLAGS", "FLAGS_VERSION", "PARAMETER_NAMES",
           "measure_group"]

#: The configuration of a measurement (prior, optimiser, sampler, weights, seed), with the
#: paper's defaults; nested fields as ``config.sampler.burn_in``.
MeasureConfig = _core.MeasureConfig
#: Bit values of the measurement flags, by name.
MEASUREMENT_FLAGS = dict(_core.MEASUREMENT_FLAGS)
#: Version of the flag definitions.
FLAGS_VERSION = _core.FLAGS_VERSION
#: Names of one object's parameters in layout order (the columns of MAP records and chains:
#: single-object chains have the first five, joint ones all seven).
PARAMETER_NAMES = tuple(_core.PARAMETER_NAMES)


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
        positions = np.atleast_2d(np.asarray(positions, dtype=np.float64))
        if positions.ndim != 2 or positions.shape[1] != 2 or len(positions) == 0:
            raise InvalidArgumentError("positions: expected an (n_objects, 2) array of (x, y)")
        if not np.all(np.isfinite(positions)):
            raise InvalidArgumentError("positions: must be finite")
        j = as_jacobian(jacobian)
        du, dv = (float(v) for v in astrometric_offset)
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
        Per object: e1, e2 (posterior means), e_covariance, e_var, weight, weight_kids, re,
        du, dv, fluxes, bulge_fraction, snr, chi2, dof, background chi2 and F-test p-value,
        acceptance, autocorrelation times, effective sample sizes, the MAP estimate,
        likelihood-call counts, flags (see MEASUREMENT_FLAGS) and the chain if kept.
    """
    if not isinstance(bank, TemplateBank):
        raise InvalidArgumentError("bank: expected a lensmc.TemplateBank")
    exposures = list(exposures)
    if not exposures or not all(isinstance(e, Exposure) for e in exposures):
        raise InvalidArgumentError("exposures: expected a non-empty sequence of lensmc.Exposure")
    ids = [int(i) for i in ids]
    if any(i < 0 for i in ids):
        raise InvalidArgumentError("ids: must be non-negative integers")
    config = MeasureConfig() if config is None else config
    likelihood = _core.Likelihood(bank._core, [e._core for e in exposures], config.prior)
    return _core.measure_group(likelihood, ids, config)
