"""Light footprints of the catalogue's objects: how far each one's light reaches.

A footprint is the disc within which an object's light is above a fraction of the noise
(:func:`~.grouping.footprint_radii`: an exponential profile of the catalogue's FLUX and
FLUX_RADIUS, as SEP's detection gives them). Footprints decide which neighbours are fitted
jointly (``PipelineConfig.grouping = "footprint"``) and which pixels of other objects are
masked beyond their segments (``PipelineConfig.mask_footprints``).

The noise is the one a joint fit of all exposures sees: the per-pixel noise of the first
exposure (robust: 1.4826 x the median absolute deviation of a regular subsample of its
usable pixels, in e-/s at the run's zero point) over the square root of the number of
exposures. An object without a usable FLUX_RADIUS (SEP gives none for some blended or
faint objects, and sometimes for none at all) takes its half-light radius from SEP's A,
the rms extent along the major axis: an exponential disc of scale length h has
A = sqrt(3) h, so r_50 = 1.678 A / sqrt(3); failing both, the catalogue's median.
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from .grouping import footprint_radii
from .inputs import ExposureInput

__all__ = ["FOOTPRINT_MAX_RADIUS", "exposure_noise", "catalogue_footprints"]

#: Footprint radii are capped here, arcsec: a bright galaxy must not merge a whole field.
FOOTPRINT_MAX_RADIUS = 6.0
#: Half-light radius of an exponential disc over its rms extent along one axis, 1.678/√3.
_HALF_LIGHT_PER_RMS = 1.678 / np.sqrt(3.0)
#: Pixels sampled for the noise estimate (a regular stride over the image).
_NOISE_SAMPLE = 1 << 16


def exposure_noise(exposure: ExposureInput, zero_point: float) -> float:
    """Robust per-pixel noise of `exposure`, e-/s at `zero_point` (NaN when unknown)."""
    image = np.asarray(exposure.image, dtype=np.float64)
    stride = max(1, int(np.sqrt(image.size / _NOISE_SAMPLE)))
    sample = image[::stride, ::stride]
    good = np.isfinite(sample)
    if exposure.mask is not None:
        good &= ~np.asarray(exposure.mask)[::stride, ::stride]
    if exposure.weight is not None:
        good &= np.asarray(exposure.weight)[::stride, ::stride] > 0
    values = sample[good]
    if values.size < 16:
        return float("nan")
    mad = float(np.median(np.abs(values - np.median(values))))
    return 1.4826 * mad * float(exposure.electron_rate_factor(zero_point))


def catalogue_footprints(catalogue: Mapping[str, np.ndarray],
                         exposures: Sequence[ExposureInput], zero_point: float,
                         threshold: float) -> np.ndarray:
    """Footprint radius of every catalogue object, arcsec (0 where FLUX or FLUX_RADIUS is
    missing, or the noise cannot be estimated).

    Parameters
    ----------
    catalogue : mapping
        ``flux`` (e-/s at `zero_point`) and ``size`` (FLUX_RADIUS, pixels of the first
        exposure), as :func:`~.inputs.read_catalogue` returns them.
    exposures : sequence of ExposureInput
    zero_point : float
    threshold : float
        The footprint's edge in units of the noise.
    """
    n = len(catalogue["id"])
    flux = np.asarray(catalogue.get("flux", np.full(n, np.nan)), dtype=np.float64)
    noise = exposure_noise(exposures[0], zero_point) / np.sqrt(len(exposures))
    scale = float(exposures[0].pixel_scale)
    if not (np.isfinite(noise) and noise > 0 and np.isfinite(scale) and scale > 0):
        return np.zeros(n)
    size = np.asarray(catalogue["size"], dtype=np.float64)
    a = np.asarray(catalogue.get("a", np.full(n, np.nan)), dtype=np.float64)
    from_a = _HALF_LIGHT_PER_RMS * a
    size = np.where(np.isfinite(size) & (size > 0), size, from_a)
    known = np.isfinite(size) & (size > 0)
    if np.any(known):
        size = np.where(known, size, np.median(size[known]))
    radius = footprint_radii(flux, size, noise, threshold,
                             FOOTPRINT_MAX_RADIUS / scale)
    return np.asarray(radius * scale, dtype=np.float64)
