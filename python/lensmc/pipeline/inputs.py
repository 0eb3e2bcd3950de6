"""Survey inputs: exposures (image, weight, mask, segmentation, WCS, photometry) and PSFs.

Arrays are converted once, here, to native-endian C-contiguous float64 (astropy returns
big-endian arrays). Header keys are read by default and can be overridden:

==========  ==========================================================================
GAIN        e-/ADU (default 1 when absent)
EXPTIME     exposure time in s (default 1 when absent)
ZP, MAGZP,  magnitude zero point (the first present; required unless given)
MAGZERO
BIAS        level subtracted before anything else (default 0)
OVERSAMP    integer oversampling of a PSF image (required unless given)
PSFCX/CY    PSF centre in 0-based oversampled pixels (default: the central pixel)
==========  ==========================================================================
"""

from dataclasses import dataclass, field
from typing import Callable, Optional, Union

import numpy as np
from astropy.io import fits
from astropy.wcs import WCS

from .._arrays import as_image
from ..errors import InvalidArgumentError

__all__ = ["ExposureInput", "PSFInput", "load_exposure", "load_psf"]

ZERO_POINT_KEYS = ("ZP", "MAGZP", "MAGZERO")


@dataclass
class ExposureInput:
    """One exposure, in ADU as stored.

    Attributes
    ----------
    image : numpy.ndarray (ny, nx)
    wcs : astropy.wcs.WCS or an object with ``pixel_to_world_values`` and
        ``world_to_pixel_values`` (0-based pixels, degrees), e.g. a GalSim WCS wrapped by
        :func:`galsim_wcs`.
    gain, exposure_time, zero_point, bias : float
    weight : numpy.ndarray or None
        Inverse variance in ADU^-2 (0 = bad); used when the noise comes from weight maps.
    mask : numpy.ndarray of bool or None
        True marks a bad pixel.
    segmentation : numpy.ndarray of int or None
        Detection segment ids, 0 = background.
    name : str
        For messages.
    """

    image: np.ndarray
    wcs: object
    zero_point: float
    gain: float = 1.0
    exposure_time: float = 1.0
    bias: float = 0.0
    weight: Optional[np.ndarray] = None
    mask: Optional[np.ndarray] = None
    segmentation: Optional[np.ndarray] = None
    name: str = "exposure"

    def __post_init__(self):
        self.image = as_image(self.image, f"{self.name}.image")
        shape = self.image.shape
        if self.weight is not None:
            self.weight = as_image(self.weight, f"{self.name}.weight")
            if self.weight.shape != shape:
                raise InvalidArgumentError(f"{self.name}.weight: shape {self.weight.shape} differs "
                                           f"from the image's {shape}")
            if np.any(~np.isfinite(self.weight) | (self.weight < 0)):
                raise InvalidArgumentError(f"{self.name}.weight: must be finite and >= 0")
        if self.mask is not None:
            self.mask = np.ascontiguousarray(np.asarray(self.mask) != 0)
            if self.mask.shape != shape:
                raise InvalidArgumentError(f"{self.name}.mask: shape {self.mask.shape} differs "
                                           f"from the image's {shape}")
        if self.segmentation is not None:
            seg = np.asarray(self.segmentation)
            if seg.dtype.kind not in "iu" or seg.shape != shape:
                raise InvalidArgumentError(f"{self.name}.segmentation: expected an integer array "
                                           f"of shape {shape}")
            self.segmentation = np.ascontiguousarray(seg, dtype=np.int64)
        for key in ("gain", "exposure_time", "zero_point", "bias"):
            value = getattr(self, key)
            if value is None or not np.isfinite(value):
                raise InvalidArgumentError(f"{self.name}.{key}: must be a finite number")
        if self.gain <= 0 or self.exposure_time <= 0:
            raise InvalidArgumentError(f"{self.name}: gain and exposure_time must be positive")
        for method in ("pixel_to_world_values", "world_to_pixel_values"):
            if not hasattr(self.wcs, method):
                raise InvalidArgumentError(f"{self.name}.wcs: has no {method}()")

    def electron_rate_factor(self, reference_zero_point):
        """Multiplier from ADU to e-/s at a common zero point: G 10^{-(ZP - ZP_ref)/2.5} / τ."""
        return (self.gain * 10.0 ** (-(self.zero_point - reference_zero_point) / 2.5)
                / self.exposure_time)


@dataclass
class PSFInput:
    """A PSF: an oversampled image (no pixel response) or a callable of position.

    Attributes
    ----------
    image : numpy.ndarray or None
    oversampling : int
    centre : (float, float) or None
        (x, y) in 0-based oversampled pixels; None = the central pixel (odd sizes only).
    function : callable or None
        ``function(x, y) -> image`` (same conventions) at a pixel position of the exposure,
        called once per object and exposure.
    """

    image: Optional[np.ndarray] = None
    oversampling: int = 3
    centre: Optional[tuple] = None
    function: Optional[Callable] = None

    def __post_init__(self):
        if (self.image is None) == (self.function is None):
            raise InvalidArgumentError("psf: give exactly one of an image or a callable")
        if int(self.oversampling) != self.oversampling or self.oversampling < 1:
            raise InvalidArgumentError(
                f"psf.oversampling: must be a positive integer, got {self.oversampling}")
        self.oversampling = int(self.oversampling)
        if self.image is not None:
            self.image = as_image(self.image, "psf")

    def at(self, x, y):
        """The PSF image to use at pixel (x, y)."""
        if self.function is None:
            return self.image
        return as_image(self.function(x, y), "psf (from the callable)")


def _header_number(header, keys, override, name, default=None):
    if override is not None:
        return float(override)
    for key in keys:
        if key in header:
            return float(header[key])
    if default is not None:
        return default
    raise InvalidArgumentError(f"{name}: none of the header keys {', '.join(keys)} is present; "
                               f"give it explicitly")


def _first_image(path):
    with fits.open(path) as hdus:
        for hdu in hdus:
            if hdu.data is not None and hdu.data.ndim == 2:
                return np.array(hdu.data), hdu.header.copy()
    raise InvalidArgumentError(f"{path}: no 2-D image HDU")


def load_exposure(path, weight=None, mask=None, segmentation=None, gain=None, exposure_time=None,
                  zero_point=None, bias=None):
    """Read an exposure from FITS; optional weight/mask/segmentation FITS files or arrays.

    Header values are overridden by the keyword arguments when given.
    """
    image, header = _first_image(path)

    def optional(value):
        if value is None or isinstance(value, np.ndarray):
            return value
        return _first_image(value)[0]

    return ExposureInput(
        image=image,
        wcs=WCS(header),
        gain=_header_number(header, ("GAIN",), gain, f"{path}: gain", 1.0),
        exposure_time=_header_number(header, ("EXPTIME",), exposure_time,
                                     f"{path}: exposure time", 1.0),
        zero_point=_header_number(header, ZERO_POINT_KEYS, zero_point, f"{path}: zero point"),
        bias=_header_number(header, ("BIAS",), bias, f"{path}: bias", 0.0),
        weight=optional(weight),
        mask=optional(mask),
        segmentation=optional(segmentation),
        name=str(path),
    )


def load_psf(path, oversampling=None):
    """Read an oversampled PSF image from FITS (OVERSAMP, optional PSFCX/PSFCY)."""
    image, header = _first_image(path)
    factor = _header_number(header, ("OVERSAMP",), oversampling, f"{path}: PSF oversampling")
    if factor != int(factor):
        raise InvalidArgumentError(f"{path}: PSF oversampling must be an integer, got {factor}")
    centre = None
    if "PSFCX" in header and "PSFCY" in header:
        centre = (float(header["PSFCX"]), float(header["PSFCY"]))
    return PSFInput(image=image, oversampling=int(factor), centre=centre)
