"""PSF images for the simulations: a user's FITS image or a Euclid-like diffraction model.

The built-in model is the diffraction pattern of a telescope with a centrally obscured
circular aperture and radial spider vanes, averaged over a broad band, and sheared to a
small ellipticity. For each wavelength λ the far-field amplitude is the Fourier transform
of the pupil transmission P::

    E(θ) = Σ_x P(x) exp(-2πi x·θ / λ),      PSF_λ(θ) = |E(θ)|² / (λ² Σ|P|²) dx² δθ²,

evaluated directly on the oversampled output grid by a matrix Fourier transform (a product
of two small dense matrices with the pupil), so there is no periodic wrap-around of the
wings and no resampling between wavelengths. The normalisation is Parseval's: each
monochromatic PSF integrates to 1 over the whole sky before the image crops its wings, so
the band average weights every wavelength equally (a flat photon spectrum). The pupil is
rasterised with 4 × 4 sub-samples per pixel to smooth its edges.

The ellipticity: PSF'(θ) = PSF(Aθ) with the unit-determinant
``A = [[1-e1, -e2], [-e2, 1+e1]] / sqrt(1 - |e|²)`` has elliptical isophotes of ellipticity
(a-b)/(a+b) = |e| along the phase of e1 + i e2, and is the diffraction pattern of the pupil P(A⁻¹ x): the distorted
pupil is rasterised instead of resampling the PSF.

Images are in the pixel frame (x = column, y = row), oversampled by an integer factor,
odd-sized and centred on the central pixel, normalised to sum 1 and without the pixel
response, which is what :class:`lensmc.PSFConvolver` expects.
"""

from __future__ import annotations

from dataclasses import dataclass
import os
from typing import Any, Optional, Tuple, Union

import numpy as np
import numpy.typing as npt
from astropy.io import fits

from .._arrays import FloatArray, as_image
from ..errors import InvalidArgumentError
from ..constants import ARCSEC_PER_RADIAN, STAMP_SIZES
from .config import PSFConfig

__all__ = ["ABERRATIONS", "PSFImage", "Pupil", "diffraction_psf", "load_psf",
           "adaptive_ellipticity"]

#: Pupil-plane samples across the rasterised pupil, and sub-samples per sample and axis.
PUPIL_SAMPLES = 256
PUPIL_SUBSAMPLES = 4


@dataclass
class PSFImage:
    """A PSF image with what the PSF file's header records about it.

    Attributes
    ----------
    image : numpy.ndarray
        Odd-sized, centred, unit-sum oversampled image in the pixel frame.
    oversampling : int
    e1, e2 : float
        Adaptive-moment ellipticity (a-b)/(a+b) of the image (see adaptive_ellipticity).
    model : str
        "diffraction" for the built-in model, "optical" for its field-varying form (the
        image at one position), "file" for a user image.
    model_e1, model_e2 : float, optional
        The built-in model's isophote ellipticity (the distortion applied).
    source : str, optional
        The user file's path.
    """

    image: FloatArray
    oversampling: int
    e1: float
    e2: float
    model: str
    model_e1: Optional[float] = None
    model_e2: Optional[float] = None
    source: Optional[str] = None


def diffraction_psf(config: PSFConfig, e1: float, e2: float, pixel_scale: float) -> PSFImage:
    """The built-in Euclid-like PSF (see the module notes).

    Parameters
    ----------
    config : PSFConfig
        Aperture, spiders, band, image size and oversampling.
    e1, e2 : float
        Isophote ellipticity to give the PSF, pixel frame.
    pixel_scale : float
        Native pixel scale, arcsec.

    Returns
    -------
    PSFImage
    """
    pupil = Pupil(config, e1, e2)
    image = pupil.broadband_image(config, pixel_scale)
    measured = adaptive_ellipticity(image)
    return PSFImage(image, config.oversampling, *measured, model="diffraction",
                    model_e1=float(e1), model_e2=float(e2))


#: Noll indices of the aberrations :class:`Pupil` takes: defocus, oblique and vertical
#: astigmatism, vertical and horizontal coma.
ABERRATIONS = (4, 5, 6, 7, 8)


class Pupil:
    """The rasterised (distorted) pupil of the built-in model, for one or many wavefronts.

    Rasterising the pupil is the costly part of the model and does not depend on the
    aberrations, so a PSF field evaluated at many positions builds one Pupil and calls
    :meth:`broadband_image` once per position.

    Parameters
    ----------
    config : PSFConfig
    e1, e2 : float
        Isophote ellipticity of the distortion applied to the pupil (see the module notes).
    """

    def __init__(self, config: PSFConfig, e1: float, e2: float) -> None:
        inverse = np.linalg.inv(_distortion(e1, e2))
        self.transmission, self.spacing = _pupil(config, inverse)
        x = (np.arange(PUPIL_SAMPLES) - (PUPIL_SAMPLES - 1) / 2.0) * self.spacing
        gy, gx = np.meshgrid(x, x, indexing="ij")
        # Undistorted pupil coordinates of the sample centres, in units of the aperture
        # radius: where the wavefront is evaluated, so that the distortion acts on the
        # aberrated PSF as on the unaberrated one.
        radius = config.diameter / 2.0
        self._u = (inverse[0, 0] * gx + inverse[0, 1] * gy) / radius
        self._v = (inverse[1, 0] * gx + inverse[1, 1] * gy) / radius

    def wavefront(self, zernikes: npt.ArrayLike) -> FloatArray:
        """Wavefront error in waves at the sample centres for the Noll-normalised
        coefficients (Z4, Z5, Z6, Z7, Z8) of :data:`ABERRATIONS`, in waves rms."""
        u, v = self._u, self._v
        r2 = u * u + v * v
        z4, z5, z6, z7, z8 = (float(z) for z in np.asarray(zernikes, dtype=np.float64))
        wave: FloatArray = (z4 * np.sqrt(3.0) * (2.0 * r2 - 1.0)
                            + z5 * np.sqrt(6.0) * 2.0 * u * v
                            + z6 * np.sqrt(6.0) * (u * u - v * v)
                            + np.sqrt(8.0) * (3.0 * r2 - 2.0) * (z7 * v + z8 * u))
        return wave

    def broadband_image(self, config: PSFConfig, pixel_scale: float,
                        zernikes: Optional[npt.ArrayLike] = None) -> FloatArray:
        """The band-averaged, unit-sum oversampled image, optionally aberrated.

        Parameters
        ----------
        config : PSFConfig
        pixel_scale : float
            Native pixel scale, arcsec.
        zernikes : sequence of 5 float, optional
            Wavefront coefficients (Z4..Z8) in waves rms at the band's central wavelength;
            the wavefront error in metres is fixed, so the phase scales as 1/λ.
        """
        pupil: npt.NDArray[Any] = self.transmission
        x = (np.arange(PUPIL_SAMPLES) - (PUPIL_SAMPLES - 1) / 2.0) * self.spacing
        step = pixel_scale / config.oversampling / ARCSEC_PER_RADIAN
        theta = (np.arange(config.size) - config.size // 2) * step
        # The centres of n equal sub-bands.
        low, high = (w * 1e-9 for w in config.wavelengths)
        band = (high - low) / config.n_wavelengths
        wavelengths = low + (np.arange(config.n_wavelengths) + 0.5) * band
        error = None
        if zernikes is not None:
            error = self.wavefront(zernikes) * 0.5 * (low + high)  # metres
        image = np.zeros((config.size, config.size))
        power = np.sum(self.transmission**2)
        for wavelength in wavelengths:
            if error is not None:
                pupil = self.transmission * np.exp(2j * np.pi * error / wavelength)
            transform = np.exp(-2j * np.pi * np.outer(theta, x) / wavelength)
            amplitude = (transform @ pupil) @ transform.T
            image += np.abs(amplitude) ** 2 * (self.spacing * step / wavelength) ** 2 / power
        image /= image.sum()
        return image


def load_psf(path: Union[str, os.PathLike[str]], oversampling: int) -> PSFImage:
    """Read a user PSF from the primary HDU of a FITS file.

    Parameters
    ----------
    path : str or path-like
    oversampling : int
        Used unless the header has OVERSAMP.

    Returns
    -------
    PSFImage
        The image normalised to sum 1.

    Raises
    ------
    InvalidArgumentError
        If the image is not 2-D, odd-sized, finite and of positive sum, or larger than the
        largest stamp, or OVERSAMP is not a positive integer.
    """
    with fits.open(path) as hdul:
        header = hdul[0].header
        image = as_image(hdul[0].data, "psf.file")
    oversampling = header.get("OVERSAMP", oversampling)
    if (not isinstance(oversampling, (int, float)) or oversampling < 1
            or oversampling != int(oversampling)):
        raise InvalidArgumentError(f"psf.file: OVERSAMP must be a positive integer, got "
                                   f"{oversampling!r}")
    oversampling = int(oversampling)
    if max(image.shape) > STAMP_SIZES[-1] * oversampling:
        raise InvalidArgumentError(f"psf.file: {path} spans more than the largest stamp "
                                   f"({STAMP_SIZES[-1]} native pixels)")
    if image.shape[0] % 2 == 0 or image.shape[1] % 2 == 0:
        raise InvalidArgumentError(f"psf.file: {path} is {image.shape[1]} x {image.shape[0]}; "
                                   "expected odd sides, centred on the central pixel")
    if not np.all(np.isfinite(image)) or image.sum() <= 0:
        raise InvalidArgumentError(f"psf.file: {path} must be finite with a positive sum")
    image /= image.sum()
    return PSFImage(image, oversampling, *adaptive_ellipticity(image), model="file",
                    source=str(path))


def adaptive_ellipticity(image: FloatArray, tolerance: float = 1e-10,
                         max_iterations: int = 500) -> Tuple[float, float]:
    """Ellipticity (a-b)/(a+b) of an image from adaptive (elliptical-Gaussian-weighted)
    second moments about its central pixel.

    The weight's covariance M is iterated to M = 2 Q, Q the weighted moments, which for a
    Gaussian makes the weight match the image; for any profile with elliptical isophotes
    the fixed point has the isophotes' shape. With χ = (M_xx - M_yy, 2 M_xy) / tr M the
    ellipticity is ``ε = χ / (1 + sqrt(1 - |χ|²))``.

    Returns
    -------
    (float, float)
        (e1, e2) in the image's pixel frame (x = column, y = row).
    """
    centre = (np.array(image.shape) - 1) / 2.0
    y, x = np.indices(image.shape).astype(np.float64)
    x -= centre[1]
    y -= centre[0]
    moments = np.eye(2) * (image.shape[0] / 8.0) ** 2
    for _ in range(max_iterations):
        inverse = np.linalg.inv(moments)
        weighted = image * np.exp(-0.5 * (inverse[0, 0] * x * x + 2 * inverse[0, 1] * x * y
                                          + inverse[1, 1] * y * y))
        total = weighted.sum()
        xx, xy, yy = ((weighted * x * x).sum(), (weighted * x * y).sum(),
                      (weighted * y * y).sum())
        updated = 2.0 * np.array([[xx, xy], [xy, yy]]) / total
        converged = np.max(np.abs(updated - moments)) < tolerance * np.trace(moments)
        moments = updated
        if converged:
            break
    chi = np.array([moments[0, 0] - moments[1, 1], 2 * moments[0, 1]]) / np.trace(moments)
    e = chi / (1.0 + np.sqrt(1.0 - chi @ chi))
    return float(e[0]), float(e[1])


def _distortion(e1: float, e2: float) -> FloatArray:
    """The unit-determinant A with PSF'(θ) = PSF(Aθ) of isophote ellipticity (e1, e2)."""
    matrix = np.array([[1 - e1, -e2], [-e2, 1 + e1]], dtype=np.float64)
    distortion: FloatArray = matrix / np.sqrt(1 - e1 * e1 - e2 * e2)
    return distortion


def _pupil(config: PSFConfig, inverse_distortion: npt.NDArray[np.floating[Any]],
           ) -> Tuple[FloatArray, float]:
    """Rasterised pupil transmission P(A⁻¹ x) and its sample spacing (m)."""
    # The distorted pupil is stretched by up to the largest singular value of A⁻¹.
    stretch = np.linalg.svd(inverse_distortion, compute_uv=False).max()
    spacing = 1.02 * stretch * config.diameter / PUPIL_SAMPLES
    n = PUPIL_SAMPLES * PUPIL_SUBSAMPLES
    grid = ((np.arange(n) + 0.5) / PUPIL_SUBSAMPLES - PUPIL_SAMPLES / 2.0) * spacing
    gy, gx = np.meshgrid(grid, grid, indexing="ij")
    px = inverse_distortion[0, 0] * gx + inverse_distortion[0, 1] * gy
    py = inverse_distortion[1, 0] * gx + inverse_distortion[1, 1] * gy
    radius2 = px * px + py * py
    outer = config.diameter / 2.0
    open_ = (radius2 <= outer**2) & (radius2 >= (config.obscuration * outer) ** 2)
    for k in range(config.n_spiders):
        angle = np.radians(config.spider_angle) + 2.0 * np.pi * k / config.n_spiders
        along = px * np.cos(angle) + py * np.sin(angle)
        across = -px * np.sin(angle) + py * np.cos(angle)
        open_ &= ~((along > 0) & (np.abs(across) < config.spider_width / 2.0))
    transmission = open_.reshape(PUPIL_SAMPLES, PUPIL_SUBSAMPLES, PUPIL_SAMPLES,
                                 PUPIL_SUBSAMPLES).mean(axis=(1, 3))
    return transmission, float(spacing)
