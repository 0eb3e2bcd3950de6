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
exposure, take its mean over the pixels the background was estimated from, add that back
to the data and fit again. To first order in the model's light on those pixels (the
regime of real data, where it is far below the noise) that is what the median took.
"""

from __future__ import annotations

from typing import Any, List, Optional, Sequence

import numpy as np

from ..measure import Exposure, model_images
from ..rendering import TemplateBank

__all__ = ["model_background", "restore_background"]


def model_background(exposures: Sequence[Exposure], background_pixels: Sequence[np.ndarray],
                     results: Sequence[Any], bank: TemplateBank,
                     prior: Optional[Any] = None) -> Optional[List[float]]:
    """Per exposure, the mean of the group's fitted model over its background pixels.

    Parameters
    ----------
    exposures : sequence of Exposure
        The group's stamps, as fitted.
    background_pixels : sequence of numpy.ndarray of bool
        Per exposure, the pixels its local background was estimated from.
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
    return [float(np.mean(model[mask])) if np.any(mask) else 0.0
            for model, mask in zip(models, background_pixels)]


def restore_background(data: np.ndarray, weight: np.ndarray, level: float) -> np.ndarray:
    """`data` with `level` added back on its usable pixels (weight > 0); NaN stays NaN."""
    return np.where(weight > 0, data + level, data)
