"""Detection with SEP (Source Extractor as a library): background, extraction, segmentation.

Detection runs on one image in the pixel frame of the first exposure (the reference): by
default a coadd of every exposure, each resampled to the reference grid by nearest
neighbour through the WCSs and normalised to e-/s at the mean zero point, which is deep
enough for detection and changes no measured pixel (the measurement uses the individual
exposures). The segmentation map found there is remapped to each exposure the same way
(paper Sect. 4: coadd, run SEP, remap the segmentation back to the exposures).

SEP needs native-endian C-contiguous float arrays and no NaN: unusable pixels (non-finite,
masked, zero weight, outside every exposure) are set to 0 and passed as SEP's mask.

Examples
--------
>>> catalogue, exposures = detect_and_segment(exposures)          # doctest: +SKIP
>>> table = measure_catalogue(exposures, psfs, catalogue)          # doctest: +SKIP
"""

import dataclasses
import logging
import warnings
from dataclasses import dataclass

import numpy as np
import sep
from astropy.table import Table

from ..errors import InvalidArgumentError

__all__ = ["DetectionConfig", "DetectionResult", "detect", "detect_and_segment",
           "remap_segmentation", "with_segmentation"]

log = logging.getLogger(__name__)

#: Rows of the reference grid mapped through the WCSs at a time (bounds memory).
_CHUNK_PIXELS = 1 << 20


@dataclass
class DetectionConfig:
    """Settings of the SEP detection (SEP's own names in brackets).

    Attributes
    ----------
    threshold : float
        Detection threshold in units of the local background rms [thresh].
    min_area : int
        Fewest connected pixels above the threshold [minarea].
    deblend_nthresh : int
        Deblending sub-thresholds [deblend_nthresh].
    deblend_cont : float
        Minimum flux contrast for deblending; 1 disables it [deblend_cont].
    clean, clean_param : bool, float
        Remove spurious detections next to bright objects [clean, clean_param].
    filter : bool
        Smooth with SEP's default 3x3 kernel before thresholding [filter_kernel].
    filter_type : {"conv", "matched"}
        "conv" (SExtractor's convention): the smoothed image is compared with `threshold`
        times the rms of the unsmoothed background, so 1.5 is SExtractor's DETECT_THRESH;
        "matched": with the rms of the smoothed image, which detects much fainter (and
        many more spurious) objects at the same threshold [filter_type].
    background_box, background_filter : int
        Mesh size (pixels) and median-filter size (meshes) of the background [bw/bh, fw/fh].
    image : {"coadd", "first"}
        Detect on the coadd of all exposures or on the first exposure alone (exposures
        given as detectors are detected one detector at a time instead: :mod:`.detector_detection`).
    match_radius : float
        Detections on different detectors or exposures closer than this (arcsec) are one
        object (:func:`~.detector_detection.detect_detectors`).
    """

    threshold: float = 1.5
    min_area: int = 5
    deblend_nthresh: int = 32
    deblend_cont: float = 0.005
    clean: bool = True
    clean_param: float = 1.0
    filter: bool = True
    filter_type: str = "conv"
    background_box: int = 64
    background_filter: int = 3
    image: str = "coadd"
    match_radius: float = 0.3

    def validate(self):
        def require(ok, name, message):
            if not ok:
                raise InvalidArgumentError(f"detection.{name}: {message}")

        require(np.isfinite(self.threshold) and self.threshold > 0, "threshold",
                "must be positive")
        require(int(self.min_area) == self.min_area and self.min_area >= 1, "min_area",
                "must be a positive integer")
        require(int(self.deblend_nthresh) == self.deblend_nthresh and self.deblend_nthresh >= 1,
                "deblend_nthresh", "must be a positive integer")
        require(0 <= self.deblend_cont <= 1, "deblend_cont", "must be in [0, 1]")
        require(self.clean_param > 0, "clean_param", "must be positive")
        require(int(self.background_box) == self.background_box and self.background_box >= 4,
                "background_box", "must be an integer >= 4")
        require(int(self.background_filter) == self.background_filter
                and self.background_filter >= 1, "background_filter",
                "must be a positive integer")
        require(self.image in ("coadd", "first"), "image", "must be 'coadd' or 'first'")
        require(self.filter_type in ("conv", "matched"), "filter_type",
                "must be 'conv' or 'matched'")
        require(np.isfinite(self.match_radius) and self.match_radius > 0, "match_radius",
                "must be positive (arcsec)")


@dataclass
class DetectionResult:
    """What :func:`detect` found.

    Attributes
    ----------
    catalogue : astropy.table.Table
        OBJECT_ID (= the segment id, from 1), X, Y (0-based, reference exposure), RA, DEC
        (degrees), FLUX (e-/s above the background, isophotal), FLUX_RADIUS (half-light
        radius, pixels), A, B (pixels), THETA (radians), NPIX, SEP_FLAGS.
    segmentation : numpy.ndarray of int64
        In the reference (first) exposure's pixels; 0 = background.
    background_rms : float
        Global rms of the detection image's background, e-/s per pixel.
    """

    catalogue: Table
    segmentation: np.ndarray
    background_rms: float


def _usable(exposure):
    good = np.isfinite(exposure.image)
    if exposure.mask is not None:
        good &= ~exposure.mask
    if exposure.weight is not None:
        good &= exposure.weight > 0
    return good


#: WCS header keys of the time and place of an observation (DATE-OBS, MJD-OBS, OBSGEO-X, ...).
_EPOCH_KEYS = ("DATE", "MJD", "OBSGEO", "TSTART", "TSTOP", "TELAPSE", "XPOSURE", "TIMESYS",
               "TREFPOS", "TIMEUNIT")


def _pixel_shift(source_wcs, target_wcs, shape):
    """(dx, dy) when `target_wcs` maps every pixel of `source_wcs` to itself plus (dx, dy),
    as for dithers that differ only in CRPIX; None otherwise.

    Two WCSs identical but for CRPIX and free of pixel-level distortion tables (which are
    tied to absolute pixels) map pixel p to p + (CRPIX_target - CRPIX_source) exactly, for
    any projection: the sky point of p is the same function of p - CRPIX in both. The
    nearest target pixel is then floor(p + d + 0.5), which is what the full transform
    gives whenever its rounding error (~1e-10 px) cannot move p + d across a half-pixel
    boundary: the shift is used only when frac(d) is at least 1e-4 from 0.5 and the full
    transform agrees with it to 1e-6 px at the grid's corners and centre (which also keeps
    out grids reaching beyond a projection's domain, convex for every FITS projection,
    where the full transform gives no pixel).
    """
    try:
        from astropy.wcs import WCS
    except ImportError:  # pragma: no cover - astropy is a dependency
        return None
    if not (isinstance(source_wcs, WCS) and isinstance(target_wcs, WCS)):
        return None
    if source_wcs.naxis != 2 or target_wcs.naxis != 2:
        return None
    for w in (source_wcs, target_wcs):
        if w.sip is not None or any(t is not None for t in (w.cpdis1, w.cpdis2, w.det2im1,
                                                                w.det2im2)):
            return None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        headers = [w.to_header(relax=True) for w in (source_wcs, target_wcs)]
    for h in headers:
        # CRPIX, and the epoch and observatory of each exposure: dithers taken one after
        # the other differ in these, which do not enter a celestial pixel-to-sky map.
        for key in list(h.keys()):
            if key in ("CRPIX1", "CRPIX2") or key.startswith(_EPOCH_KEYS):
                del h[key]
    if headers[0].tostring() != headers[1].tostring():
        return None
    # astropy pixel coordinates are 0-based, CRPIX 1-based: the offset is the same.
    d = np.asarray(target_wcs.wcs.crpix, dtype=np.float64) - np.asarray(
        source_wcs.wcs.crpix, dtype=np.float64)
    if not np.all(np.isfinite(d)) or np.any(np.abs(d - np.floor(d) - 0.5) < 1e-4):
        return None
    ny, nx = shape
    x = np.array([0.0, nx - 1.0, 0.0, nx - 1.0, 0.5 * (nx - 1)])
    y = np.array([0.0, 0.0, ny - 1.0, ny - 1.0, 0.5 * (ny - 1)])
    with warnings.catch_warnings(), np.errstate(invalid="ignore"):
        warnings.simplefilter("ignore")
        ra, dec = source_wcs.pixel_to_world_values(x, y)
        tx, ty = target_wcs.world_to_pixel_values(ra, dec)
    if not (np.all(np.abs(np.asarray(tx) - (x + d[0])) < 1e-6) and
            np.all(np.abs(np.asarray(ty) - (y + d[1])) < 1e-6)):
        return None
    return float(d[0]), float(d[1])


def _integer_shift(source_wcs, target_wcs, shape):
    """(kx, ky) when every source pixel's nearest target pixel is itself plus (kx, ky)
    (:func:`_pixel_shift` rounded: floor(p + d + 0.5) = p + floor(d + 0.5) for integer p
    when frac(d) is not near 0.5); None otherwise."""
    shift = _pixel_shift(source_wcs, target_wcs, shape)
    if shift is None:
        return None
    return int(np.floor(shift[0] + 0.5)), int(np.floor(shift[1] + 0.5))


def _shifted(array, shift, shape, fill):
    """out[y, x] = array[y + ky, x + kx] on a `shape` grid, `fill` where that is outside."""
    kx, ky = shift
    ny, nx = shape
    tny, tnx = array.shape
    out = np.full(shape, fill, dtype=array.dtype)
    y0, y1 = max(0, -ky), min(ny, tny - ky)
    x0, x1 = max(0, -kx), min(nx, tnx - kx)
    if y0 < y1 and x0 < x1:
        out[y0:y1, x0:x1] = array[y0 + ky:y1 + ky, x0 + kx:x1 + kx]
    return out


def _map_grid(source_wcs, target_wcs, shape, target_shape):
    """For each pixel of a `shape` grid (source WCS), the nearest target pixel index, in
    row chunks; yields (row slice, flat target index or -1 outside)."""
    ny, nx = shape
    tny, tnx = target_shape
    rows = max(1, _CHUNK_PIXELS // max(nx, 1))
    for start in range(0, ny, rows):
        stop = min(start + rows, ny)
        y, x = np.mgrid[start:stop, 0:nx].astype(np.float64)
        with warnings.catch_warnings(), np.errstate(invalid="ignore"):
            warnings.simplefilter("ignore")
            ra, dec = source_wcs.pixel_to_world_values(x.ravel(), y.ravel())
            tx, ty = target_wcs.world_to_pixel_values(ra, dec)
        tx, ty = np.asarray(tx), np.asarray(ty)
        ok = np.isfinite(tx) & np.isfinite(ty)
        ix = np.where(ok, np.floor(np.where(ok, tx, 0) + 0.5), -1).astype(np.int64)
        iy = np.where(ok, np.floor(np.where(ok, ty, 0) + 0.5), -1).astype(np.int64)
        inside = ok & (ix >= 0) & (ix < tnx) & (iy >= 0) & (iy < tny)
        yield slice(start, stop), np.where(inside, iy * tnx + ix, -1).reshape(stop - start, nx)


def _same_grid(a, b):
    """True when two exposures certainly share their pixel grid (same shape and WCS)."""
    if a.image.shape != b.image.shape:
        return False
    if a.wcs is b.wcs:
        return True
    ny, nx = a.image.shape
    x = np.array([0.0, nx - 1.0, 0.0, nx - 1.0, 0.5 * (nx - 1)])
    y = np.array([0.0, 0.0, ny - 1.0, ny - 1.0, 0.5 * (ny - 1)])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ra, dec = a.wcs.pixel_to_world_values(x, y)
        bx, by = b.wcs.world_to_pixel_values(ra, dec)
    return bool(np.all(np.abs(np.asarray(bx) - x) < 1e-6) and
                np.all(np.abs(np.asarray(by) - y) < 1e-6))


def _detection_image(exposures, config, zero_point):
    """The image to detect on, in e-/s, and its usable-pixel map, in the reference frame."""
    reference = exposures[0]
    used = exposures if config.image == "coadd" else exposures[:1]
    total = np.zeros(reference.image.shape)
    count = np.zeros(reference.image.shape)
    for exposure in used:
        factor = exposure.electron_rate_factor(zero_point)
        values = (exposure.image - exposure.bias) * factor
        good = _usable(exposure)
        if exposure is reference or _same_grid(reference, exposure):
            total += np.where(good, values, 0.0)
            count += good
            continue
        shift = _integer_shift(reference.wcs, exposure.wcs, reference.image.shape)
        if shift is not None:
            # The same sums as below, by slicing: a pixel shift maps rows to rows.
            ok = _shifted(good, shift, reference.image.shape, False)
            total += np.where(ok, _shifted(values, shift, reference.image.shape, 0.0), 0.0)
            count += ok
            continue
        flat_values, flat_good = values.ravel(), good.ravel()
        for rows, index in _map_grid(reference.wcs, exposure.wcs, reference.image.shape,
                                     exposure.image.shape):
            hit = index >= 0
            take = np.where(hit, index, 0)
            ok = hit & flat_good[take]
            total[rows] += np.where(ok, flat_values[take], 0.0)
            count[rows] += ok
    good = count > 0
    image = np.where(good, total / np.maximum(count, 1), 0.0)
    return np.ascontiguousarray(image), good


def _extract(data, threshold, err, mask, config):
    """sep.extract, enlarging SEP's pixel stack and sub-object limit when they overflow."""
    kwargs = dict(err=err, mask=mask, minarea=int(config.min_area),
                  deblend_nthresh=int(config.deblend_nthresh),
                  deblend_cont=float(config.deblend_cont), clean=bool(config.clean),
                  clean_param=float(config.clean_param), filter_type=config.filter_type,
                  segmentation_map=True)
    if not config.filter:
        kwargs["filter_kernel"] = None
    for _ in range(6):
        try:
            return sep.extract(data, threshold, **kwargs)
        except Exception as error:  # SEP reports overflows as plain exceptions
            message = str(error)
            if "pixel buffer full" in message:
                sep.set_extract_pixstack(sep.get_extract_pixstack() * 4)
            elif "deblending overflow" in message or "sub_object" in message:
                sep.set_sub_object_limit(sep.get_sub_object_limit() * 4)
            else:
                raise InvalidArgumentError(f"detection: SEP failed ({message})") from None
    raise InvalidArgumentError("detection: SEP buffers overflowed; raise the threshold or "
                               "min_area")


def detect(exposures, config=None):
    """Detect objects with SEP.

    Parameters
    ----------
    exposures : sequence of ExposureInput
        The first is the reference frame of the detection image and segmentation map.
    config : DetectionConfig, optional

    Returns
    -------
    DetectionResult
    """
    config = config or DetectionConfig()
    config.validate()
    exposures = list(exposures)
    if not exposures:
        raise InvalidArgumentError("exposures: need at least one exposure")
    zero_point = float(np.mean([e.zero_point for e in exposures]))
    image, good = _detection_image(exposures, config, zero_point)
    empty = Table({name: np.zeros(0, dtype=dtype) for name, dtype in _COLUMNS})
    if not good.any():
        log.warning("detection: no usable pixel in the detection image")
        return DetectionResult(empty, np.zeros(image.shape, dtype=np.int64), np.nan)
    mask = np.ascontiguousarray(~good)
    box = int(min(config.background_box, *image.shape))
    background = sep.Background(image, mask=mask, bw=box, bh=box,
                                fw=int(config.background_filter),
                                fh=int(config.background_filter))
    data = np.ascontiguousarray(np.where(good, image - background.back(), 0.0))
    rms = np.ascontiguousarray(background.rms())
    if not np.all(np.isfinite(rms)) or not np.any(rms > 0):
        log.warning("detection: the background rms is zero or undefined; nothing detected")
        return DetectionResult(empty, np.zeros(image.shape, dtype=np.int64),
                               float(background.globalrms))
    rms = np.where(rms > 0, rms, np.max(rms))
    objects, segmentation = _extract(data, float(config.threshold), rms, mask, config)
    n = len(objects)
    table = Table()
    table["OBJECT_ID"] = np.arange(1, n + 1, dtype=np.int64)
    x = np.asarray(objects["x"], dtype=np.float64)
    y = np.asarray(objects["y"], dtype=np.float64)
    table["X"] = x
    table["Y"] = y
    if n:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ra, dec = exposures[0].wcs.pixel_to_world_values(x, y)
        table["RA"] = np.asarray(ra, dtype=np.float64) % 360.0
        table["DEC"] = np.asarray(dec, dtype=np.float64)
        radius = np.clip(6.0 * np.asarray(objects["a"], dtype=np.float64), 3.0, None)
        r50, r50_flags = sep.flux_radius(data, x, y, radius, 0.5, mask=mask,
                                         seg_id=np.arange(1, n + 1, dtype=np.int32),
                                         segmap=segmentation, subpix=5)
        r50 = np.where(r50_flags == 0, r50, np.nan)
    else:
        table["RA"] = np.zeros(0)
        table["DEC"] = np.zeros(0)
        r50 = np.zeros(0)
    table["FLUX"] = np.asarray(objects["flux"], dtype=np.float64)
    table["FLUX_RADIUS"] = np.asarray(r50, dtype=np.float64)
    table["A"] = np.asarray(objects["a"], dtype=np.float64)
    table["B"] = np.asarray(objects["b"], dtype=np.float64)
    table["THETA"] = np.asarray(objects["theta"], dtype=np.float64)
    table["NPIX"] = np.asarray(objects["npix"], dtype=np.int64)
    table["SEP_FLAGS"] = np.asarray(objects["flag"], dtype=np.int64)
    for name, unit in (("X", "pix"), ("Y", "pix"), ("RA", "deg"), ("DEC", "deg"),
                       ("FLUX_RADIUS", "pix"), ("A", "pix"), ("B", "pix"), ("THETA", "rad")):
        table[name].unit = unit
    table.meta.update({"DETIMAGE": config.image, "DETTHRSH": config.threshold,
                       "DETMINAR": config.min_area, "DEBLNTHR": config.deblend_nthresh,
                       "DEBLCONT": config.deblend_cont, "FLUXUNIT": "e-/s",
                       "ZP": zero_point, "BKGRMS": float(background.globalrms)})
    return DetectionResult(table, np.ascontiguousarray(segmentation, dtype=np.int64),
                           float(background.globalrms))


_COLUMNS = [("OBJECT_ID", np.int64), ("X", np.float64), ("Y", np.float64), ("RA", np.float64),
            ("DEC", np.float64), ("FLUX", np.float64), ("FLUX_RADIUS", np.float64),
            ("A", np.float64), ("B", np.float64), ("THETA", np.float64), ("NPIX", np.int64),
            ("SEP_FLAGS", np.int64)]


def remap_segmentation(segmentation, reference, exposure):
    """The reference exposure's segmentation map seen in `exposure`'s pixels (nearest
    neighbour through both WCSs; 0 outside the reference image)."""
    segmentation = np.asarray(segmentation)
    if segmentation.shape != reference.image.shape:
        raise InvalidArgumentError(f"segmentation: shape {segmentation.shape} differs from the "
                                   f"reference image's {reference.image.shape}")
    if exposure is reference or _same_grid(reference, exposure):
        return np.ascontiguousarray(segmentation, dtype=np.int64)
    shift = _integer_shift(exposure.wcs, reference.wcs, exposure.image.shape)
    if shift is not None:
        return _shifted(np.asarray(segmentation, dtype=np.int64), shift, exposure.image.shape,
                        0)
    out = np.zeros(exposure.image.shape, dtype=np.int64)
    flat = segmentation.ravel()
    for rows, index in _map_grid(exposure.wcs, reference.wcs, exposure.image.shape,
                                 reference.image.shape):
        out[rows] = np.where(index >= 0, flat[np.where(index >= 0, index, 0)], 0)
    return out


def detect_and_segment(exposures, config=None):
    """Detect, and give every exposure the segmentation map.

    Parameters
    ----------
    exposures : sequence of ExposureInput
    config : DetectionConfig, optional

    Returns
    -------
    (astropy.table.Table, list of ExposureInput)
        The detection catalogue and copies of the exposures carrying the segmentation
        (remapped to each exposure's pixels).
    """
    exposures = list(exposures)
    result = detect(exposures, config)
    return result.catalogue, with_segmentation(exposures, result.segmentation)


def with_segmentation(exposures, segmentation):
    """Copies of `exposures` carrying `segmentation` (in the first exposure's pixels),
    remapped to each exposure's pixels."""
    exposures = list(exposures)
    return [dataclasses.replace(e, segmentation=remap_segmentation(segmentation, exposures[0], e))
            for e in exposures]
