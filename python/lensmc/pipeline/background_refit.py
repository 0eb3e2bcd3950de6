"""Taking the objects' own light out of the local background, with the fitted model.

The local background of a stamp (:mod:`.stamps`) is the clipped median of the pixels outside
the detection segments. The objects' light does not stop at a segment's edge: the galaxy's
outer profile and the PSF's diffraction wings put a positive signal, well below the noise
and proportional to the flux, on those pixels. At the simulator's nominal noise the median
shifts by the mean of that signal (a few per cent of σ for a galaxy of SNR a few hundred),
and subtracting it takes an almost flat pedestal off every object, which the fit answers
with larger ellipticities: m ≈ +1.5e-3 on a bright matched-model set (``benchmarks/
noise_bias.py``). With 50× less noise the segment reaches further and clipping removes the
brightest wing pixels, so the same galaxies lose less (m ≈ +0.4e-3): a bias that depends on
the noise.

The fix here: after the first fit, render the group's fitted model (its MAP) in each
exposure and compute how far it moves the clipped median of the background pixels: the
level c at which the pixels' expected signs balance,
sum_i E[sign(x_i - c); abs(x_i - c) < 3σ] = 0 for x_i = s_i + σ z (:func:`median_shift`). Where the model s_i is far below the noise
that is its mean; pixels far above it (a group without segmentation, where the galaxy
itself is among the background pixels) move the median by one rank each, not by their
value. That level is added back to the data and the group is fitted again.
"""

from __future__ import annotations

from typing import Any, List, Optional, Sequence

import numpy as np

from ..measure import Exposure, model_images
from ..rendering import TemplateBank

__all__ = ["median_shift", "model_background", "restore_background"]

#: The pipeline's sigma clipping of the background pixels (:mod:`.stamps`), in σ.
CLIP = 3.0


def _balance(t: np.ndarray) -> np.ndarray:
    """E[sign(z + t); |z + t| < CLIP] for a standard normal z, and its derivative in t."""
    from scipy.special import ndtr

    value = ndtr(CLIP + t) + ndtr(-CLIP + t) - 2.0 * ndtr(t)
    pdf = np.exp(-0.5 * t * t) / np.sqrt(2.0 * np.pi)
    slope = (np.exp(-0.5 * (CLIP + t) ** 2) + np.exp(-0.5 * (CLIP - t) ** 2)) \
        / np.sqrt(2.0 * np.pi) - 2.0 * pdf
    return value, slope


def median_shift(signal: np.ndarray, sigma: float) -> float:
    """Expected shift of the 3σ-clipped median of `signal` + Gaussian noise of rms `sigma`.

    Parameters
    ----------
    signal : numpy.ndarray
        The objects' light on each background pixel (any units).
    sigma : float
        The pixels' noise, same units; not positive or not finite: the plain mean.

    Returns
    -------
    float
        The level c with sum_i E[sign(s_i + σz - c); abs(s_i + σz - c) < 3σ] = 0, by Newton
        steps from 0 (the mean of `signal` when it is far below σ).
    """
    signal = np.asarray(signal, dtype=np.float64).ravel()
    if signal.size == 0:
        return 0.0
    if not (np.isfinite(sigma) and sigma > 0):
        return float(np.mean(signal))
    c = 0.0
    for _ in range(20):
        value, slope = _balance((signal - c) / sigma)
        # d/dc of sum value((s - c)/σ) is -sum slope / σ; slope < 0 near t = 0
        step = float(np.sum(value) / np.sum(-slope)) * sigma
        c -= step
        if abs(step) < 1e-6 * sigma:
            break
    return c


def model_background(exposures: Sequence[Exposure], background_pixels: Sequence[np.ndarray],
                     noise: Sequence[float], results: Sequence[Any], bank: TemplateBank,
                     prior: Optional[Any] = None) -> Optional[List[float]]:
    """Per exposure, the shift of the background's clipped median by the fitted model.

    Parameters
    ----------
    exposures : sequence of Exposure
        The group's stamps, as fitted.
    background_pixels : sequence of numpy.ndarray of bool
        Per exposure, the pixels its local background was estimated from.
    noise : sequence of float
        Per exposure, the background noise rms (:attr:`.stamps.StampData.noise`).
    results : sequence of dict
        The :func:`~lensmc.measure.measure_group` results, one per object; their ``map``
        (e1, e2, re, du, dv, flux_disc, flux_bulge) is the model used.
    bank : TemplateBank
    prior : lensmc Prior, optional
        The fit's prior (only its bounds are checked).

    Returns
    -------
    list of float or None
        In the data's units per pixel; None when a MAP is not finite (nothing to correct
        with).
    """
    maps = np.array([np.asarray(r["map"], dtype=np.float64) for r in results])
    if maps.ndim != 2 or maps.shape[1] != 7 or not np.all(np.isfinite(maps)):
        return None
    models = model_images(exposures, maps[:, :5], maps[:, 5:], bank, prior)
    return [median_shift(model[mask], sigma) if np.any(mask) else 0.0
            for model, mask, sigma in zip(models, background_pixels, noise)]


def restore_background(data: np.ndarray, weight: np.ndarray, level: float) -> np.ndarray:
    """`data` with `level` added back on its usable pixels (weight > 0); NaN stays NaN."""
    return np.where(weight > 0, data + level, data)
