"""Survey inputs: exposures (image, weight or rms, mask, segmentation, WCS, photometry), PSFs
and detection catalogues.

Arrays are converted once, here, to native-endian C-contiguous arrays (astropy returns
big-endian ones). Header keys are read by default and can be overridden:

==========  ==========================================================================
GAIN        e-/ADU (default 1 when absent)
EXPTIME     exposure time in s (default 1 when absent)
ZP, MAGZP,  magnitude zero point (the first present; required unless given)
MAGZERO
BIAS        level subtracted before anything else (default 0)
OVERSAMP    integer oversampling of a PSF image (required unless given)
PSFCX/CY    PSF centre in 0-based oversampled pixels (default: the central pixel)
==========  ==========================================================================

World coordinates come from an astropy :class:`~astropy.wcs.WCS` (read from the image's
header by :func:`load_exposure`), a GalSim WCS (wrapped by :func:`galsim_wcs`; GalSim is
imported only if you use one) or any object with ``pixel_to_world_values`` and
``world_to_pixel_values`` in 0-based pixels and degrees. Each exposure's WCS is checked at
the image centre: it must be celestial and equatorial (RA/Dec), finite and non-degenerate.
An astropy WCS with the latitude axis first (CTYPE1 = 'DEC--TAN') is wrapped in
:class:`LatitudeFirstWCS`, so every caller sees world values in (RA, Dec) order.

Catalogues (:func:`read_catalogue`) need OBJECT_ID (or NUMBER) and either RA/DEC in degrees
(or ALPHA_J2000/DELTA_J2000) or pixel positions in the first exposure: X/Y 0-based, or
SExtractor's X_IMAGE/Y_IMAGE 1-based. Two-dimensional X/Y columns (one entry per exposure,
as the simulator's truth catalogue has) use their first entry.
"""

import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import numpy as np
from astropy.io import fits
from astropy.io.fits.verify import VerifyError
from astropy.table import Table
from astropy.wcs import WCS

from .._arrays import as_image
from ..errors import InvalidArgumentError, PSFNormalisationWarning
from .fits_files import check_input_file, hdu_data, open_fits
from .psf_models import PSFModel
from .local_wcs import tangent_plane

__all__ = ["ExposureInput", "PSFInput", "GalSimWCS", "LatitudeFirstWCS", "galsim_wcs", "as_wcs",
           "load_exposure", "load_psf", "read_catalogue"]

ZERO_POINT_KEYS = ("ZP", "MAGZP", "MAGZERO")
#: Relative tolerance on a PSF image's sum before it is renormalised (with a warning).
PSF_SUM_TOLERANCE = 1e-3
#: Local pixel scales outside this range (arcsec/pixel) mean a WCS that is not celestial
#: or not in degrees.
PIXEL_SCALE_RANGE = (1e-4, 3600.0)


class GalSimWCS:
    """A GalSim celestial WCS seen through the astropy-style interface the pipeline uses.

    Parameters
    ----------
    wcs : galsim.BaseWCS
        A celestial WCS (``wcs.isCelestial()``), e.g. ``galsim.TanWCS`` or
        ``galsim.FitsWCS``.
    origin : (float, float)
        GalSim image coordinates (x, y) of the array's pixel [0, 0]: (1, 1) for GalSim images
        made from arrays and for WCSs read from FITS headers, ``(image.xmin, image.ymin)``
        in general.

    Pixel coordinates are 0-based array coordinates (x = column, y = row); world
    coordinates are (RA, Dec) in degrees.
    """

    def __init__(self, wcs, origin=(1.0, 1.0)):
        if not hasattr(wcs, "isCelestial") or not wcs.isCelestial():
            raise InvalidArgumentError(
                "wcs: a GalSim WCS must be celestial (RA/Dec); wrap a Euclidean one with "
                "galsim.TanWCS or give it a world origin")
        self.wcs = wcs
        self.origin = (float(origin[0]), float(origin[1]))

    def pixel_to_world_values(self, x, y):
        import galsim

        x = np.asarray(x, dtype=np.float64) + self.origin[0]
        y = np.asarray(y, dtype=np.float64) + self.origin[1]
        ra, dec = self.wcs.toWorld(x, y, units=galsim.degrees)
        return np.asarray(ra, dtype=np.float64) % 360.0, np.asarray(dec, dtype=np.float64)

    def world_to_pixel_values(self, ra, dec):
        import galsim

        x, y = self.wcs.toImage(np.asarray(ra, dtype=np.float64),
                                np.asarray(dec, dtype=np.float64), units=galsim.degrees)
        return (np.asarray(x, dtype=np.float64) - self.origin[0],
                np.asarray(y, dtype=np.float64) - self.origin[1])

    def __repr__(self):
        return f"GalSimWCS({self.wcs!r}, origin={self.origin})"


def galsim_wcs(wcs, origin=None):
    """Wrap a GalSim WCS, or a GalSim image's WCS, for the pipeline.

    Parameters
    ----------
    wcs : galsim.BaseWCS or galsim.Image
    origin : (float, float), optional
        GalSim image coordinates of the array's pixel [0, 0]; default (1, 1), or the
        image's (xmin, ymin) when an image is given.
    """
    if hasattr(wcs, "bounds") and hasattr(wcs, "wcs"):  # a galsim.Image
        if origin is None:
            origin = (wcs.bounds.xmin, wcs.bounds.ymin)
        wcs = wcs.wcs
    return GalSimWCS(wcs, (1.0, 1.0) if origin is None else origin)


class LatitudeFirstWCS:
    """An astropy WCS whose first world axis is the latitude (e.g. CTYPE1 = 'DEC--TAN',
    CTYPE2 = 'RA---TAN', as some instruments write), seen with its world values in
    (RA, Dec) order like every other WCS the pipeline uses. The pixel axes are unchanged.

    :func:`as_wcs` wraps such a WCS in this class, so no caller needs to look at
    ``wcs.wcs.lng`` and ``wcs.wcs.lat`` itself.

    Parameters
    ----------
    wcs : astropy.wcs.WCS
        Two celestial axes, latitude first.

    Attributes
    ----------
    wcs : astropy.wcs.WCS
        The wrapped WCS, world axes in its own (Dec, RA) order.
    """

    def __init__(self, wcs):
        self.wcs = wcs

    def pixel_to_world_values(self, x, y):
        dec, ra = self.wcs.pixel_to_world_values(x, y)
        return ra, dec

    def world_to_pixel_values(self, ra, dec):
        return self.wcs.world_to_pixel_values(dec, ra)

    def __repr__(self):
        return f"LatitudeFirstWCS({' '.join(str(self.wcs).split())})"


def as_wcs(wcs, name="wcs"):
    """The pipeline's view of a WCS: astropy (celestial part), GalSim (wrapped) or any object
    with pixel_to_world_values/world_to_pixel_values (0-based pixels, degrees)."""
    if isinstance(wcs, WCS):
        try:
            celestial = wcs.has_celestial
            wcs = wcs.celestial if celestial and wcs.naxis != 2 else wcs
            if celestial:
                wcs.wcs.set()
        except Exception as error:  # wcslib: singular matrix, inconsistent axes, ...
            raise InvalidArgumentError(f"{name}: cannot map pixels to the sky "
                                       f"({' '.join(str(error).split())})") from None
        if not celestial:
            raise InvalidArgumentError(f"{name}: no celestial (RA/Dec) axes in the WCS")
        if wcs.wcs.lngtyp.strip() != "RA" or wcs.wcs.lattyp.strip() != "DEC":
            raise InvalidArgumentError(
                f"{name}: celestial axes {' and '.join(wcs.wcs.ctype)} are not equatorial "
                f"(RA/Dec); catalogue positions and the output are in RA/Dec")
        # World values in (RA, Dec) order whatever the order of the header's axes.
        return LatitudeFirstWCS(wcs) if wcs.wcs.lng == 1 else wcs
    if hasattr(wcs, "toWorld") and hasattr(wcs, "toImage"):
        try:
            return GalSimWCS(wcs)
        except InvalidArgumentError as error:
            raise InvalidArgumentError(f"{name}: {str(error).split(': ', 1)[1]}") from None
    for method in ("pixel_to_world_values", "world_to_pixel_values"):
        if not callable(getattr(wcs, method, None)):
            raise InvalidArgumentError(f"{name}: has no {method}() (expected an astropy WCS, "
                                       f"a GalSim WCS or an object with both methods)")
    return wcs


def wcs_pixel_scale(wcs, x, y, name="wcs"):
    """Local pixel scale sqrt|det J| (arcsec/pixel) at pixel (x, y), checking the WCS there."""
    dx = np.array([0.0, 1.0, 0.0])
    dy = np.array([0.0, 0.0, 1.0])
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ra, dec = wcs.pixel_to_world_values(x + dx, y + dy)
            ra, dec = np.asarray(ra, dtype=float), np.asarray(dec, dtype=float)
            u, v = tangent_plane(ra, dec, ra[0], dec[0])
    except Exception as error:  # a WCS that cannot map its own image centre
        raise InvalidArgumentError(f"{name}: cannot map pixel ({x:g}, {y:g}) to the sky "
                                   f"({error})") from None
    det = (u[1] - u[0]) * (v[2] - v[0]) - (u[2] - u[0]) * (v[1] - v[0])
    scale = float(np.sqrt(abs(det))) if np.isfinite(det) else np.nan
    if not (np.all(np.isfinite(ra)) and np.all(np.isfinite(dec))):
        raise InvalidArgumentError(f"{name}: maps pixel ({x:g}, {y:g}) to a non-finite "
                                   f"sky position")
    if not PIXEL_SCALE_RANGE[0] <= scale <= PIXEL_SCALE_RANGE[1]:
        raise InvalidArgumentError(
            f"{name}: degenerate or non-celestial at pixel ({x:g}, {y:g}): local pixel scale "
            f"{scale:.3g} arcsec/pixel (|det J| = {abs(det):.3g} arcsec^2)")
    return scale


@dataclass
class ExposureInput:
    """One exposure, in ADU as stored.

    Attributes
    ----------
    image : numpy.ndarray (ny, nx)
        NaN and infinite pixels are allowed: they are never used.
    wcs : astropy.wcs.WCS, a GalSim WCS (wrapped with :func:`galsim_wcs`, image origin 1)
        or an object with ``pixel_to_world_values`` and ``world_to_pixel_values``
        (0-based pixels, degrees, world values in (RA, Dec) order). An astropy WCS with
        the latitude axis first is stored wrapped in :class:`LatitudeFirstWCS`.
    zero_point, gain, exposure_time, bias : float
    weight : numpy.ndarray or None
        Inverse variance in ADU^-2; 0, NaN or infinity = a pixel not to use. Used for the
        noise when PipelineConfig.noise is "weight".
    mask : numpy.ndarray or None
        Non-zero (True) marks a bad pixel.
    segmentation : numpy.ndarray of int or None
        Detection segment ids, 0 = background.
    name : str
        For messages.
    rms : numpy.ndarray or None
        Noise rms in ADU instead of `weight` (weight = 1 / rms^2; rms <= 0 or non-finite
        marks a bad pixel).
    frame : str or None
        The exposure this image belongs to: the detectors of one multi-extension exposure
        share it (coverage counts exposures, not detectors); None: an exposure of its own.
    pixel_scale : float
        Set from the WCS: local pixel scale at the image centre, arcsec/pixel.

    Notes
    -----
    The maps may also be :class:`~.fits_windows.FitsWindow` objects (all of them, when the
    image is one), read window by window from their files instead of held in memory.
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
    rms: Optional[np.ndarray] = None
    frame: Optional[str] = None
    pixel_scale: float = field(default=np.nan, init=False)

    def __post_init__(self):
        if _is_windowed(self.image):
            self._check_windowed()
        else:
            self._check_arrays()
        for key in ("gain", "exposure_time", "zero_point", "bias"):
            value = getattr(self, key)
            try:
                value = float(value)
            except (TypeError, ValueError):
                value = np.nan
            if not np.isfinite(value):
                raise InvalidArgumentError(f"{self.name}.{key}: must be a finite number, got "
                                           f"{getattr(self, key)!r}")
            setattr(self, key, value)
        if self.gain <= 0 or self.exposure_time <= 0:
            raise InvalidArgumentError(f"{self.name}: gain and exposure_time must be positive")
        self.wcs = as_wcs(self.wcs, f"{self.name}.wcs")
        ny, nx = self.image.shape
        self.pixel_scale = wcs_pixel_scale(self.wcs, 0.5 * (nx - 1), 0.5 * (ny - 1),
                                           f"{self.name}.wcs")

    def _check_arrays(self):
        """Validate and convert in-memory maps."""
        self.image = as_image(self.image, f"{self.name}.image")
        shape = self.image.shape
        if self.rms is not None:
            if self.weight is not None:
                raise InvalidArgumentError(f"{self.name}: give a weight map or an rms map, "
                                           f"not both")
            rms = as_image(self.rms, f"{self.name}.rms")
            with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                self.weight = np.where(np.isfinite(rms) & (rms > 0), 1.0 / rms**2, 0.0)
            self.rms = None
            self._check_shape(self.weight, "rms")
        if self.weight is not None:
            weight = as_image(self.weight, f"{self.name}.weight")
            self._check_shape(weight, "weight")
            if np.any(weight < 0):
                raise InvalidArgumentError(f"{self.name}.weight: has negative values")
            # Non-finite weights mark unusable pixels, like 0.
            self.weight = np.where(np.isfinite(weight), weight, 0.0)
        if self.mask is not None:
            mask = np.asarray(self.mask)
            if mask.dtype.kind not in "biuf":
                raise InvalidArgumentError(f"{self.name}.mask: expected a boolean or numeric "
                                           f"array, got dtype {mask.dtype}")
            self._check_shape(mask, "mask")
            self.mask = np.ascontiguousarray(mask != 0)
        if self.segmentation is not None:
            seg = np.asarray(self.segmentation)
            if seg.dtype.kind == "f" and np.all(np.isfinite(seg)) and np.all(seg == np.round(seg)):
                seg = seg.astype(np.int64)
            if seg.dtype.kind not in "iu":
                raise InvalidArgumentError(f"{self.name}.segmentation: expected an integer "
                                           f"array, got dtype {seg.dtype}")
            self._check_shape(seg, "segmentation")
            self.segmentation = np.ascontiguousarray(seg, dtype=np.int64)

    def _check_windowed(self):
        """Maps read from files by windows (:mod:`.fits_windows`): converted window by
        window when read; here only their shapes are checked."""
        if self.rms is not None:
            if self.weight is not None:
                raise InvalidArgumentError(f"{self.name}: give a weight map or an rms map, "
                                           f"not both")
            self.weight, self.rms = self.rms, None
        for what in ("weight", "mask", "segmentation"):
            array = getattr(self, what)
            if array is not None:
                if not _is_windowed(array):
                    raise InvalidArgumentError(f"{self.name}.{what}: an image read from a "
                                               f"file needs its maps read from files too")
                self._check_shape(array, what)

    def _check_shape(self, array, what):
        if array.shape != self.image.shape:
            raise InvalidArgumentError(f"{self.name}.{what}: shape {array.shape} differs from "
                                       f"the image's {self.image.shape}")

    def electron_rate_factor(self, reference_zero_point):
        """Multiplier from ADU to e-/s at a common zero point: G 10^{-(ZP - ZP_ref)/2.5} / τ."""
        return (self.gain * 10.0 ** (-(self.zero_point - reference_zero_point) / 2.5)
                / self.exposure_time)


@dataclass
class PSFInput(PSFModel):
    """A PSF: an oversampled image (no pixel response) or a callable of position.

    The simplest :class:`~lensmc.pipeline.psf_models.PSFModel`: valid everywhere; a callable
    is evaluated at each group's exact position (no position quantum).

    Attributes
    ----------
    image : numpy.ndarray or None
        Checked on construction (finite, positive sum, a centre, centroid within half a
        native pixel of it) and renormalised to sum 1 with a
        :class:`~lensmc.errors.PSFNormalisationWarning` if needed.
    oversampling : int
    centre : (float, float) or None
        (x, y) in 0-based oversampled pixels; None = the central pixel (odd sizes only).
    function : callable or None
        ``function(x, y) -> image`` (same conventions) at a 0-based pixel position of the
        exposure, called once per object group and exposure; its images are renormalised
        silently and checked when used (a bad one flags the group's rows).
    name : str
        For messages.
    """

    image: Optional[np.ndarray] = None
    oversampling: int = 3
    centre: Optional[tuple] = None
    function: Optional[Callable] = None
    name: str = "psf"

    def __post_init__(self):
        if (self.image is None) == (self.function is None):
            raise InvalidArgumentError(f"{self.name}: give exactly one of an image or a "
                                       f"callable")
        if self.function is not None and not callable(self.function):
            raise InvalidArgumentError(f"{self.name}.function: is not callable")
        try:
            ok = int(self.oversampling) == self.oversampling and self.oversampling >= 1
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise InvalidArgumentError(
                f"{self.name}.oversampling: must be a positive integer, got "
                f"{self.oversampling!r}")
        self.oversampling = int(self.oversampling)
        if self.centre is not None:
            centre = np.asarray(self.centre, dtype=np.float64)
            if centre.shape != (2,) or not np.all(np.isfinite(centre)):
                raise InvalidArgumentError(f"{self.name}.centre: expected two finite numbers "
                                           f"(x, y)")
            self.centre = (float(centre[0]), float(centre[1]))
        if self.image is not None:
            self.image = self._checked(as_image(self.image, f"{self.name}.image"))

    def _checked(self, image):
        """Validate with the C++ checks (naming this PSF) and normalise to unit sum."""
        from ..rendering import PSFConvolver

        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", PSFNormalisationWarning)
                PSFConvolver(image, stamp_size=32, oversampling=self.oversampling,
                             centre=self.centre)
        except InvalidArgumentError as error:
            raise InvalidArgumentError(f"{self.name}: {error}") from None
        total = float(image.sum())
        if abs(total - 1.0) > PSF_SUM_TOLERANCE:
            warnings.warn(f"{self.name}: sums to {total:.6g}, not 1; renormalised to 1",
                          PSFNormalisationWarning, stacklevel=3)
        return image / total

    @property
    def varies(self) -> bool:
        """True for a callable of position."""
        return self.function is not None

    def position_quantum(self, tolerance=None) -> float:
        """0: a callable is evaluated at each exact position, never cached."""
        return 0.0

    def at(self, x, y, detector=None):
        """The PSF image to use at pixel (x, y) (every detector alike)."""
        if self.function is None:
            return self.image
        image = as_image(self.function(x, y), f"{self.name} (from the callable at "
                                              f"({x:.1f}, {y:.1f}))")
        total = image.sum()
        return image / total if np.isfinite(total) and total > 0 else image


def _is_windowed(array):
    """True for a map read from its file by windows (:mod:`.fits_windows`)."""
    from .fits_windows import FitsWindow, MaskUnion

    return isinstance(array, (FitsWindow, MaskUnion))


def _header_number(header, keys, override, name, default=None):
    if override is not None:
        try:
            return float(override)
        except (TypeError, ValueError):
            raise InvalidArgumentError(f"{name}: expected a number, got {override!r}") from None
    for key in keys:
        if key in header:
            return _card_number(header, key, name)
    if default is not None:
        return default
    raise InvalidArgumentError(f"{name}: none of the header keys {', '.join(keys)} is present; "
                               f"give it explicitly")


def _card_number(header, key, name):
    """A header card's value as a float; a card astropy cannot parse (it raises VerifyError
    on access) is an InvalidArgumentError too."""
    try:
        value = header[key]
    except VerifyError as error:
        raise InvalidArgumentError(f"{name}: header key {key} cannot be read "
                                   f"({' '.join(str(error).split())})") from None
    try:
        return float(value)
    except (TypeError, ValueError):
        raise InvalidArgumentError(f"{name}: header key {key} = {value!r} is not "
                                   f"a number") from None


def _first_image(path):
    """The first 2-D image HDU of a FITS file: (data, header)."""
    with open_fits(path) as hdus:
        for index, hdu in enumerate(hdus):
            if not hdu.is_image:
                continue
            data = hdu_data(hdu, index, path)
            if data is not None and data.ndim == 2:
                return np.array(data), hdu.header.copy()
    raise InvalidArgumentError(f"{path}: no 2-D image HDU")


def _optional_image(value):
    if value is None or isinstance(value, np.ndarray):
        return value
    return _first_image(value)[0]


def load_exposure(path, weight=None, mask=None, segmentation=None, gain=None, exposure_time=None,
                  zero_point=None, bias=None, rms=None, good_mask=None):
    """Read an exposure from FITS; optional weight (or rms), mask and segmentation as FITS
    files or arrays.

    `mask` is non-zero on bad pixels (flag maps); `good_mask` the other way round (non-zero
    on good pixels). Header values are overridden by the keyword arguments when given.

    Raises
    ------
    InvalidArgumentError
        Naming the file: missing, a directory, truncated or otherwise not readable FITS,
        no 2-D image, an unusable WCS or header value.
    """
    image, header = _first_image(path)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # astropy's FITSFixedWarning on odd headers
            wcs = WCS(header)
    except Exception as error:
        raise InvalidArgumentError(f"{path}: cannot read a WCS from the header ({error})") \
            from None
    mask = _optional_image(mask)
    if good_mask is not None:
        good = _optional_image(good_mask)
        if np.shape(good) != image.shape:
            raise InvalidArgumentError(f"{path}: good-pixel mask shape {np.shape(good)} differs "
                                       f"from the image's {image.shape}")
        bad = np.asarray(good) == 0
        mask = bad if mask is None else (np.asarray(mask) != 0) | bad
    return ExposureInput(
        image=image,
        wcs=wcs,
        gain=_header_number(header, ("GAIN",), gain, f"{path}: gain", 1.0),
        exposure_time=_header_number(header, ("EXPTIME",), exposure_time,
                                     f"{path}: exposure time", 1.0),
        zero_point=_header_number(header, ZERO_POINT_KEYS, zero_point, f"{path}: zero point"),
        bias=_header_number(header, ("BIAS",), bias, f"{path}: bias", 0.0),
        weight=_optional_image(weight),
        rms=_optional_image(rms),
        mask=mask,
        segmentation=_optional_image(segmentation),
        name=str(path),
    )


def load_psf(path, oversampling=None):
    """Read an oversampled PSF image from FITS (OVERSAMP, optional PSFCX/PSFCY).

    Raises :class:`InvalidArgumentError` naming the file, as :func:`load_exposure` does.
    """
    image, header = _first_image(path)
    factor = _header_number(header, ("OVERSAMP",), oversampling, f"{path}: PSF oversampling")
    if not np.isfinite(factor) or factor != int(factor) or factor < 1:
        raise InvalidArgumentError(f"{path}: PSF oversampling must be a positive integer, got "
                                   f"{factor:g}")
    centre = None
    if "PSFCX" in header and "PSFCY" in header:
        centre = tuple(_card_number(header, key, f"{path}: PSF centre")
                       for key in ("PSFCX", "PSFCY"))
    return PSFInput(image=image, oversampling=int(factor), centre=centre, name=str(path))


_ID_NAMES = ("OBJECT_ID", "NUMBER", "ID")
_SKY_NAMES = (("RA", "DEC"), ("ALPHA_J2000", "DELTA_J2000"))
_PIXEL_NAMES = ((("X", "Y"), 0.0), (("X_IMAGE", "Y_IMAGE"), 1.0))


def _column(table, name, what):
    """A numeric column as float64, masked entries as NaN; 2-D columns: the first entry."""
    column = table[name]
    data = np.asarray(np.ma.getdata(column))
    if data.dtype.kind not in "iuf":
        raise InvalidArgumentError(f"{what}: column {name} is not numeric (dtype {data.dtype})")
    values = data.astype(np.float64)
    values[np.ma.getmaskarray(column)] = np.nan
    if values.ndim == 2:  # one entry per exposure (the simulator's X/Y): the first
        values = values[:, 0]
    if values.ndim != 1:
        raise InvalidArgumentError(f"{what}: column {name} has shape {values.shape}")
    return values


def _ids(table, id_name, what):
    column = table[id_name]
    if np.any(np.ma.getmaskarray(column)):
        raise InvalidArgumentError(f"{what}: {id_name} has missing (masked) values")
    data = np.asarray(np.ma.getdata(column))
    if data.ndim != 1:
        raise InvalidArgumentError(f"{what}: {id_name} must be one-dimensional")
    if data.dtype.kind == "u" and data.size and data.max() > np.iinfo(np.int64).max:
        raise InvalidArgumentError(f"{what}: {id_name} values must fit in a signed 64-bit "
                                   f"integer")
    if data.dtype.kind in "iu":
        return data.astype(np.int64)
    if data.dtype.kind != "f":
        raise InvalidArgumentError(f"{what}: {id_name} is not numeric (dtype {data.dtype})")
    if (not np.all(np.isfinite(data)) or np.any(data != np.round(data))
            or np.any(np.abs(data) > 2.0**53)):
        raise InvalidArgumentError(f"{what}: {id_name} values must be integers")
    return data.astype(np.int64)


_FITS_SUFFIXES = (".fits", ".fit", ".fts", ".fits.gz", ".cat", ".ldac")


def _read_table_file(path, name):
    """A table from a file; FITS files (by name or by content) are checked for truncation
    and corruption first."""
    context = "cannot be read as a table: "
    check_input_file(path, context=context)
    with open(path, "rb") as f:
        is_fits = f.read(9) == b"SIMPLE  =" or str(path).lower().endswith(_FITS_SUFFIXES)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # unit warnings of foreign catalogues
            if not is_fits:
                return Table.read(path)
            with open_fits(path, context=context) as hdus:
                if not any(isinstance(h, (fits.BinTableHDU, fits.TableHDU)) for h in hdus):
                    raise InvalidArgumentError(f"{name}: {context}no table HDU in the FITS file")
                return Table.read(hdus, format="fits")
    except InvalidArgumentError:
        raise
    except Exception as error:
        # astropy follows some messages with a table of every format it knows.
        message = " ".join(str(error).split("The available formats")[0].split())
        raise InvalidArgumentError(f"{name}: {context}{message}") from None


def read_catalogue(source, wcs=None, name=None):
    """Object ids and sky positions from a detection catalogue.

    Parameters
    ----------
    source : astropy.table.Table, path of a FITS table, or anything ``Table()`` accepts
    wcs : optional
        The first exposure's WCS, to convert pixel positions (X/Y or X_IMAGE/Y_IMAGE).
    name : str, optional
        For messages (default: the path, or "catalogue").

    Returns
    -------
    dict
        ``id`` (int64), ``ra`` and ``dec`` (float64, degrees; NaN for unusable positions,
        which are measured as off-image), ``size`` (FLUX_RADIUS, the half-light radius in
        pixels, when the catalogue has it, as SEP's and SExtractor's do; else NaN: the
        pipeline then measures it to size the stamps), ``flux`` (FLUX, e-/s at the run's
        zero point, when the catalogue has it, else NaN) and ``a`` (A, the semi-major rms
        size in pixels, as SEP gives it, else NaN): both used only for light footprints.

    Raises
    ------
    InvalidArgumentError
        For missing, truncated or unreadable files and directories, missing columns,
        non-integer or duplicate ids. (Negative ids, as Euclid's, are fine.)
    """
    if isinstance(source, (str, Path)):
        name = name or str(source)
        table = _read_table_file(source, name)
    elif isinstance(source, Table):
        table = source
    else:
        try:
            table = Table(source)
        except Exception as error:
            raise InvalidArgumentError(f"{name or 'catalogue'}: cannot be read as a table "
                                       f"({error})") from None
    name = name or "catalogue"
    names = {c.upper(): c for c in table.colnames}
    id_name = next((names[n] for n in _ID_NAMES if n in names), None)
    if id_name is None:
        raise InvalidArgumentError(f"{name}: missing column OBJECT_ID")
    ids = _ids(table, id_name, name)
    unique, counts = np.unique(ids, return_counts=True)
    if np.any(counts > 1):
        repeated = unique[counts > 1]
        shown = ", ".join(str(i) for i in repeated[:5]) + (" ..." if len(repeated) > 5 else "")
        raise InvalidArgumentError(f"{name}: {id_name} values must be unique; "
                                   f"{len(repeated)} repeated ({shown})")
    for ra_name, dec_name in _SKY_NAMES:
        if ra_name in names and dec_name in names:
            ra = _column(table, names[ra_name], name)
            dec = _column(table, names[dec_name], name)
            break
    else:
        for (x_name, y_name), origin in _PIXEL_NAMES:
            if x_name in names and y_name in names:
                break
        else:
            raise InvalidArgumentError(f"{name}: needs RA/DEC (degrees) or X/Y (pixels) "
                                       f"columns")
        if wcs is None:
            raise InvalidArgumentError(f"{name}: has pixel positions ({x_name}/{y_name}) but "
                                       f"no WCS to convert them was given")
        x = _column(table, names[x_name], name) - origin
        y = _column(table, names[y_name], name) - origin
        ra = np.full(len(x), np.nan)
        dec = np.full(len(x), np.nan)
        good = np.isfinite(x) & np.isfinite(y)
        if good.any():
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                r, d = as_wcs(wcs).pixel_to_world_values(x[good], y[good])
            ra[good], dec[good] = r, d
    bad = ~(np.isfinite(ra) & np.isfinite(dec)) | (np.abs(dec) > 90)
    ra, dec = np.where(bad, np.nan, ra % 360.0), np.where(bad, np.nan, dec)
    size = np.full(len(ids), np.nan)
    if "FLUX_RADIUS" in names:
        size = _column(table, names["FLUX_RADIUS"], name)
    flux = np.full(len(ids), np.nan)
    if "FLUX" in names:
        flux = _column(table, names["FLUX"], name)
    a = np.full(len(ids), np.nan)
    if "A" in names:
        a = _column(table, names["A"], name)
    return {"id": ids, "ra": ra.astype(np.float64), "dec": dec.astype(np.float64),
            "size": size, "flux": flux, "a": a}
