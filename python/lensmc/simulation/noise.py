"""The detector noise model of the paper's Sect. 3, and digitisation.

In electrons, a pixel with expected object signal λ_obj (e-) reads

    N_e = Poisson((R_sky + R_dark) τ + λ_obj) + N(0, σ_read²) + B,

the sum of independent Poisson draws for the background, dark current and objects being a
single Poisson draw of the summed rate. Digitisation divides by the gain G (e-/ADU) and
rounds to the nearest integer ADU, adding uniform noise of variance 1/12 ADU². (The paper
says floor; rounding gives the same variance without a -0.5 ADU offset that the BIAS key
would not describe.) So in ADU the background has

    mean     = (B + (R_sky + R_dark) τ) / G,
    variance = ((R_sky + R_dark) τ + σ_read²) / G² + 1/12.

The weight maps are the inverse of that background variance: they leave out the objects'
own Poisson noise, as weights estimated from real data do, so that the weights do not
depend on the signal being fitted.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from .config import InstrumentConfig

__all__ = ["background_electrons", "bias_adu", "background_adu", "background_variance_adu",
           "expose"]

#: Variance of rounding to integers, ADU².
DIGITISATION_VARIANCE = 1.0 / 12.0


def background_electrons(instrument: InstrumentConfig) -> float:
    """Expected sky plus dark-current electrons per pixel in one exposure."""
    return (instrument.sky_rate + instrument.dark_rate) * instrument.exposure_time


def bias_adu(instrument: InstrumentConfig) -> float:
    """The bias level in ADU (what the BIAS key records)."""
    return instrument.bias / instrument.gain


def background_adu(instrument: InstrumentConfig) -> float:
    """Expected sky plus dark level above the bias, ADU (what the SKY key records)."""
    return background_electrons(instrument) / instrument.gain


def background_variance_adu(instrument: InstrumentConfig) -> float:
    """Variance of a pixel without objects, ADU², digitisation included."""
    electrons = background_electrons(instrument) + instrument.read_noise**2
    return electrons / instrument.gain**2 + DIGITISATION_VARIANCE


def expose(object_electrons: npt.NDArray[np.float64], instrument: InstrumentConfig,
           rng: np.random.Generator) -> npt.NDArray[np.int32]:
    """Turn an expected object image into a digitised exposure.

    Parameters
    ----------
    object_electrons : numpy.ndarray
        Expected electrons from objects per pixel (tiny negative values, e.g. from
        band-limited rendering, count as zero).
    instrument : InstrumentConfig
    rng : numpy.random.Generator

    Returns
    -------
    numpy.ndarray of int32
        The image in ADU.
    """
    rate = object_electrons + background_electrons(instrument)
    np.maximum(rate, 0.0, out=rate)
    # In-place steps: these full-image passes dominate the cost of a simulation.
    electrons = rng.normal(instrument.bias, instrument.read_noise, size=rate.shape)
    electrons += rng.poisson(rate)
    electrons /= instrument.gain
    return np.rint(electrons, out=electrons).astype(np.int32)
