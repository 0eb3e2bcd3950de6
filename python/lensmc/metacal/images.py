"""The metacalibration images of one exposure's stamp, drawn with GalSim.

The stamp's pixels sample I = G ⊗ P ⊗ Π (galaxy, PSF, pixel top-hat). Interpolating them
gives a continuous profile whose Fourier transform is Ĩ(k); dividing by P̂(k) Π̂(k) gives the
galaxy, which is sheared by s, convolved with the round reconvolution PSF Γ and drawn again
with the pixel response (``method="auto"``), so that a metacal image samples
shear(G, s) ⊗ Γ ⊗ Π: exactly what the engine fits with Γ as the model PSF and its own pixel
response. Everything is done in the world frame (u, v) of the stamp's local Jacobian, the
frame the engine measures ellipticities in; the shear is applied about a fixed point (the
group's centre), so objects there stay put.

With ``fix_noise`` (Sheldon & Huff 2017, Sect. 4.2) a pure-noise stamp of the same variance
is rotated by 90°, put through the same operations, rotated back and added: the sheared,
correlated noise then has no preferred direction on average, which removes the noise's own
response. The added noise doubles the variance, so the weights are halved.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Dict, Mapping, Optional, Tuple

import numpy as np

from .._arrays import FloatArray

__all__ = ["SHEAR_TYPES", "StampGeometry", "metacal_images", "pixel_frame_psf", "psf_profile"]

#: The sheared versions of a metacal set: name -> (g1, g2) in units of the step δ.
SHEAR_TYPES: Mapping[str, Tuple[float, float]] = {
    "noshear": (0.0, 0.0), "1p": (1.0, 0.0), "1m": (-1.0, 0.0), "2p": (0.0, 1.0),
    "2m": (0.0, -1.0)}

#: The interpolant of the stamp's pixels and of the PSF image (see GSParams below): a wide
#: Lanczos kernel is close to the band-limited interpolation the data are assumed to obey.
_INTERPOLANT = "lanczos15"


@dataclass(frozen=True)
class StampGeometry:
    """Where a stamp is on the sky: its local Jacobian and the point shears are applied about.

    Attributes
    ----------
    jacobian : numpy.ndarray, shape (2, 2)
        [[du/dx, du/dy], [dv/dx, dv/dy]], arcsec per pixel.
    centre : (float, float)
        The fixed point of the shear, 0-based pixel (x, y) in the stamp.
    """

    jacobian: FloatArray
    centre: Tuple[float, float]


def _galsim() -> Any:
    import galsim  # an optional dependency: imported when metacal is used

    return galsim


def _gsparams(galsim: Any) -> Any:
    # Tighter than GalSim's defaults: the shear steps are 1e-2 and the responses must be
    # right to ~1e-4, so folding and k-range truncation must stay well below that.
    return galsim.GSParams(folding_threshold=1e-3, maxk_threshold=1e-4,
                           kvalue_accuracy=1e-6)


def _wcs(galsim: Any, jacobian: FloatArray, factor: float = 1.0) -> Any:
    j = np.asarray(jacobian, dtype=np.float64) / factor
    return galsim.JacobianWCS(j[0, 0], j[0, 1], j[1, 0], j[1, 1])


def _offset(shape: Tuple[int, int], centre: Tuple[float, float]) -> Tuple[float, float]:
    """GalSim's offset of 0-based pixel `centre` from the true centre of an image."""
    ny, nx = shape
    return (centre[0] - 0.5 * (nx - 1), centre[1] - 0.5 * (ny - 1))


def psf_profile(psf: FloatArray, oversampling: int, jacobian: FloatArray,
                centre: Optional[Tuple[float, float]] = None) -> Any:
    """The PSF image as a GalSim profile in world coordinates, including the pixel.

    Parameters
    ----------
    psf : numpy.ndarray
        Oversampled pixel-frame PSF image without the pixel response, unit sum.
    oversampling : int
    jacobian : numpy.ndarray, shape (2, 2)
        The native pixels' local Jacobian.
    centre : (float, float), optional
        The PSF's centre in 0-based oversampled pixels; default the central pixel (odd
        sizes) or the geometric centre.

    Returns
    -------
    galsim.GSObject
        P ⊗ Π: what a stamp's pixels are sampled from, apart from the galaxy.
    """
    galsim = _galsim()
    gsp = _gsparams(galsim)
    image = galsim.Image(np.ascontiguousarray(psf, dtype=np.float64),
                         wcs=_wcs(galsim, jacobian, oversampling))
    ny, nx = psf.shape
    c = centre if centre is not None else ((nx - 1) / 2.0 if nx % 2 else nx / 2.0,
                                           (ny - 1) / 2.0 if ny % 2 else ny / 2.0)
    profile = galsim.InterpolatedImage(image, x_interpolant=_INTERPOLANT, normalization="flux",
                                       offset=_offset(psf.shape, c), gsparams=gsp)
    j = np.asarray(jacobian, dtype=np.float64)
    # Transform scales the flux by |det J|: the pixel must keep unit flux.
    pixel = galsim.Transform(galsim.Pixel(1.0, gsparams=gsp), jac=j.ravel(),
                             flux_ratio=1.0 / abs(float(np.linalg.det(j))))
    return galsim.Convolve(profile, pixel, gsparams=gsp)


def pixel_frame_psf(reconvolution: Any, oversampling: int, jacobian: FloatArray,
                    size: int) -> FloatArray:
    """The reconvolution PSF Γ as the engine's PSF input: an odd, centred, oversampled
    pixel-frame image without the pixel response, unit sum.

    Parameters
    ----------
    reconvolution : galsim.GSObject
        Γ in world coordinates.
    oversampling : int
    jacobian : numpy.ndarray, shape (2, 2)
        The native pixels' local Jacobian.
    size : int
        Side of the image in oversampled pixels (made odd).

    Returns
    -------
    numpy.ndarray
    """
    galsim = _galsim()
    size = int(size) | 1
    image = galsim.ImageD(size, size, wcs=_wcs(galsim, jacobian, oversampling))
    reconvolution.drawImage(image, method="no_pixel")
    array: FloatArray = np.array(image.array, dtype=np.float64)
    return array / float(array.sum())


def _metacal_set(galsim: Any, data: FloatArray, psf: Any, reconvolution: Any,
                 geometry: StampGeometry, delta: float,
                 types: Tuple[str, ...]) -> Dict[str, FloatArray]:
    gsp = _gsparams(galsim)
    wcs = _wcs(galsim, geometry.jacobian)
    offset = _offset(data.shape, geometry.centre)
    observed = galsim.InterpolatedImage(
        galsim.Image(np.ascontiguousarray(data, dtype=np.float64), wcs=wcs),
        x_interpolant=_INTERPOLANT, offset=offset, calculate_stepk=False,
        calculate_maxk=False, gsparams=gsp)
    galaxy = galsim.Convolve(observed, galsim.Deconvolve(psf, gsparams=gsp), gsparams=gsp)
    ny, nx = data.shape
    out = {}
    for name in types:
        s1, s2 = SHEAR_TYPES[name]
        sheared = galaxy if (s1, s2) == (0.0, 0.0) else galaxy.shear(g1=s1 * delta,
                                                                    g2=s2 * delta)
        image = galsim.ImageD(nx, ny, wcs=wcs)
        galsim.Convolve(sheared, reconvolution, gsparams=gsp).drawImage(
            image, method="auto", offset=offset)
        out[name] = np.array(image.array, dtype=np.float64)
    return out


def metacal_images(data: FloatArray, psf: Any, reconvolution: Any, geometry: StampGeometry,
                   delta: float = 0.01, noise: Optional[FloatArray] = None,
                   types: Tuple[str, ...] = tuple(SHEAR_TYPES)) -> Dict[str, FloatArray]:
    """The metacal versions of one stamp.

    Parameters
    ----------
    data : numpy.ndarray, shape (ny, nx)
        The stamp, finite everywhere (masked pixels filled, e.g. with 0).
    psf : galsim.GSObject
        P ⊗ Π of the stamp (:func:`psf_profile`).
    reconvolution : galsim.GSObject
        The round reconvolution PSF Γ, world coordinates, without the pixel.
    geometry : StampGeometry
    delta : float
        The shear step δ.
    noise : numpy.ndarray, optional
        A pure-noise stamp of the data's variance: given, it is rotated by 90°, put through
        the same operations, rotated back and added to each version (``fix_noise``).
    types : tuple of str
        Which versions (keys of :data:`SHEAR_TYPES`).

    Returns
    -------
    dict of numpy.ndarray
        One image per type: shear(G, s δ) ⊗ Γ ⊗ Π, sampled like the stamp.
    """
    galsim = _galsim()
    images = _metacal_set(galsim, data, psf, reconvolution, geometry, delta, types)
    if noise is not None:
        ny, nx = data.shape
        # np.rot90 turns pixel (x, y) about the stamp centre; the fixed point of the shear
        # turns with it, so the rotated stamp is sheared about the same physical point.
        cx, cy = geometry.centre
        rotated = StampGeometry(geometry.jacobian, (cy, (nx - 1) - cx))
        noisy = _metacal_set(galsim, np.rot90(noise, 1), psf, reconvolution, rotated, delta,
                             types)
        for name in types:
            images[name] = images[name] + np.rot90(noisy[name], -1)
    return images
