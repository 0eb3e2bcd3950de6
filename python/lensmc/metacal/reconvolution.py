"""The round reconvolution PSF Γ of metacalibration and the check that it is safe.

Two things can make a metacal image garbage rather than noisy, and both are decided by the
PSF's Fourier transform P̂ against Γ̂ (world frame, k in radians per arcsec):

* **Aliasing.** Pixels of side p sample frequencies up to the Nyquist k_N = π/p; a PSF
  whose transform reaches k_P > k_N (Euclid's VIS is undersampled) folds power from k into
  2 k_N − k. Only ``|k| < k_A = 2 k_N − k_P`` is alias-free, so Γ̂ must be small there:
  Γ̂(k_A) ≤ ``alias_threshold``. A PSF with k_P ≥ 2 k_N − k_min (one too close to the pixel
  scale) leaves no usable band at all.
* **Deconvolution gain.** ``Γ̂(k) / |P̂(S k)|``, the factor by which a sheared version amplifies
  the data at k, must stay below ``max_gain`` wherever Γ̂ is not negligible: Γ must be
  larger than the sheared PSF in every direction.

The default Γ is the round Gaussian of the smallest FWHM that passes the aliasing test (and
at least ``min_fwhm_ratio`` times the PSF's own FWHM); an object whose PSF needs one wider
than ``max_fwhm``, or fails the gain test, is not calibrated and says why.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np

from .._arrays import FloatArray
from ..errors import InvalidArgumentError

__all__ = ["MetacalConfig", "Reconvolution", "choose_reconvolution", "psf_band_limit"]


@dataclass
class MetacalConfig:
    """Settings of the metacalibration response.

    Attributes
    ----------
    delta : float
        The shear step δ of the ±δ versions.
    reconvolution_fwhm : float or None
        FWHM (arcsec) of the round Gaussian Γ; None chooses it per object (module notes).
    alias_threshold : float
        Largest Γ̂ at the edge of the alias-free band.
    psf_threshold : float
        ``|P̂|`` below this (relative to P̂(0)) counts as outside the PSF's band. 1e-2 gives
        a 0.40" Γ for a broadband Euclid-like PSF at 0.1" pixels; 1e-3 a 0.63" one, exact to
        1e-4 but twice as noisy (``benchmarks/README.md``).
    max_gain : float
        Largest allowed ``Γ̂(k) / |P̂(S k)|`` where Γ̂ > ``gain_floor``.
    gain_floor : float
        Γ̂ below this is negligible for the gain test.
    min_fwhm_ratio : float
        Γ is at least this many times the PSF's FWHM.
    max_fwhm : float
        Widest Γ (arcsec) the automatic choice may take before the object is flagged.
    fix_noise : bool
        Add the 90°-rotated, equally processed noise stamp (Sheldon & Huff 2017), halving the
        weights.
    optimiser_tolerance : float
        The versions' fits stop their optimisers at this tolerance (in ln L) at most: the
        differences are over a shear of 2δ, so an optimiser that stops 1e-3 short in e
        would put 5 % of noise into R.
    """

    delta: float = 0.01
    reconvolution_fwhm: Optional[float] = None
    alias_threshold: float = 0.1
    psf_threshold: float = 1e-2
    max_gain: float = 2.0
    gain_floor: float = 1e-4
    min_fwhm_ratio: float = 1.2
    max_fwhm: float = 0.8
    fix_noise: bool = True
    optimiser_tolerance: float = 1e-6

    def validate(self) -> None:
        """Raise InvalidArgumentError naming the first unusable setting."""
        if not (math.isfinite(self.delta) and 0 < self.delta < 0.1):
            raise InvalidArgumentError("delta: must be in (0, 0.1)")
        if self.reconvolution_fwhm is not None and not (
                math.isfinite(self.reconvolution_fwhm) and self.reconvolution_fwhm > 0):
            raise InvalidArgumentError("reconvolution_fwhm: must be positive (or None)")
        for name in ("alias_threshold", "psf_threshold", "gain_floor"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0 < value < 1):
                raise InvalidArgumentError(f"{name}: must be in (0, 1)")
        for name in ("max_gain", "min_fwhm_ratio", "max_fwhm", "optimiser_tolerance"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise InvalidArgumentError(f"{name}: must be positive")


@dataclass(frozen=True)
class Reconvolution:
    """The chosen Γ of one object, or why there is none.

    Attributes
    ----------
    fwhm : float
        Γ's FWHM, arcsec (NaN when failed).
    reason : str
        Empty when usable; otherwise why the PSF cannot be deconvolved stably.
    """

    fwhm: float
    reason: str = ""

    @property
    def ok(self) -> bool:
        """Whether Γ is usable."""
        return not self.reason


def _spectrum(psf: FloatArray, oversampling: int, scale: float) -> Tuple[FloatArray, FloatArray]:
    """|P̂| (unit at k = 0) and |k| (rad/arcsec) on the FFT grid of the zero-padded PSF."""
    n = max(256, 2 * max(psf.shape))
    padded = np.zeros((n, n))
    padded[:psf.shape[0], :psf.shape[1]] = psf
    spectrum = np.abs(np.fft.rfft2(padded))
    spectrum /= spectrum[0, 0]
    step = scale / oversampling  # arcsec per oversampled pixel
    ky = 2 * np.pi * np.fft.fftfreq(n, d=step)
    kx = 2 * np.pi * np.fft.rfftfreq(n, d=step)
    return spectrum, np.hypot(*np.meshgrid(kx, ky))


def psf_band_limit(psf: FloatArray, oversampling: int, scale: float,
                   threshold: float = 1e-3) -> float:
    """The largest ``|k|`` (rad/arcsec) at which ``|P̂|`` (no pixel) exceeds `threshold`.

    Parameters
    ----------
    psf : numpy.ndarray
        Oversampled PSF image, unit sum.
    oversampling : int
    scale : float
        Native pixel scale, arcsec.
    threshold : float

    Returns
    -------
    float
    """
    spectrum, k = _spectrum(psf, oversampling, scale)
    inside = spectrum > threshold
    return float(k[inside].max()) if np.any(inside) else 0.0


def _fwhm(psf: FloatArray, oversampling: int, scale: float) -> float:
    """A PSF's FWHM (arcsec) from the area above half its peak (round-equivalent)."""
    peak = float(psf.max())
    area = float(np.count_nonzero(psf >= 0.5 * peak)) * (scale / oversampling) ** 2
    return 2.0 * math.sqrt(area / math.pi)


def choose_reconvolution(psf: FloatArray, oversampling: int, scale: float,
                         config: MetacalConfig) -> Reconvolution:
    """Γ for one exposure's PSF, or the reason none is safe (module notes).

    Parameters
    ----------
    psf : numpy.ndarray
        Oversampled pixel-frame PSF image without the pixel response, unit sum.
    oversampling : int
    scale : float
        Native pixel scale, arcsec (``sqrt |det J|``).
    config : MetacalConfig

    Returns
    -------
    Reconvolution
    """
    spectrum, k = _spectrum(psf, oversampling, scale)
    inside = spectrum > config.psf_threshold
    k_psf = float(k[inside].max()) if np.any(inside) else 0.0
    k_nyquist = math.pi / scale
    k_alias = 2.0 * k_nyquist - k_psf
    # Γ̂(k) = exp(-k² σ² / 2); Γ̂(k_A) ≤ t needs σ ≥ sqrt(-2 ln t) / k_A.
    factor = 2.0 * math.sqrt(2.0 * math.log(2.0))
    if config.reconvolution_fwhm is not None:
        fwhm = float(config.reconvolution_fwhm)
        if k_alias <= 0 or math.exp(-0.5 * (k_alias * fwhm / factor) ** 2) > config.alias_threshold:
            return Reconvolution(fwhm, f"aliasing: the PSF's band reaches {k_psf:.1f} rad/arcsec, "
                                       f"the alias-free band ends at {max(k_alias, 0):.1f}; "
                                       f"a {fwhm:.3g}\" reconvolution PSF keeps too much of it")
    else:
        if k_alias <= 0:
            return Reconvolution(math.nan, f"aliasing: the PSF's band ({k_psf:.1f} rad/arcsec) "
                                           f"reaches twice the Nyquist frequency "
                                           f"({2 * k_nyquist:.1f}): no alias-free band")
        sigma = math.sqrt(-2.0 * math.log(config.alias_threshold)) / k_alias
        fwhm = max(factor * sigma, config.min_fwhm_ratio * _fwhm(psf, oversampling, scale))
        if fwhm > config.max_fwhm:
            return Reconvolution(fwhm, f"aliasing: a safe reconvolution PSF needs FWHM "
                                       f"{fwhm:.3g}\" > max_fwhm {config.max_fwhm:.3g}\"")
    sigma = fwhm / factor
    # Sheared versions read P̂ at |S k| ≤ (1 + δ)|k|: test Γ̂ at the shrunk radius.
    gamma = np.exp(-0.5 * (k / (1.0 + config.delta) * sigma) ** 2)
    significant = gamma > config.gain_floor
    with np.errstate(divide="ignore"):
        gain = np.where(significant, gamma / np.maximum(spectrum, 1e-300), 0.0)
    worst = float(gain.max())
    if worst > config.max_gain:
        at = float(k[np.unravel_index(int(gain.argmax()), gain.shape)])
        return Reconvolution(fwhm, f"deconvolution gain {worst:.3g} > max_gain "
                                   f"{config.max_gain:.3g} at k = {at:.1f} rad/arcsec: the "
                                   f"reconvolution PSF is not larger than the PSF")
    return Reconvolution(fwhm)
