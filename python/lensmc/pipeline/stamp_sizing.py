"""Stamp sizes from the objects' light radii (paper Sect. 2.4 and App. A).

The stamp side follows the object's size: at least `size_factor` disc scale lengths plus
the group's extent, with room for the PSF image, rounded up to one of the template bank's
sizes. The scale length is estimated from SEP's 50% and 90% light radii measured in the
image (neighbours and bad pixels masked) and from the catalogue's FLUX_RADIUS when given,
with the PSF's radii removed in quadrature.
"""

from __future__ import annotations

from typing import Collection, Optional, Sequence

import numpy as np
import sep

from ..constants import STAMP_SIZES
from .inputs import ExposureInput, PSFInput
from .stamps import dilate, window

__all__ = ["STAMP_SIZES", "DISC_RADII", "SIZE_MARGIN", "SIZE_MIN_SNR", "psf_radii",
           "choose_stamp"]

#: Exponential disc: the radii holding 50% and 90% of the light, in scale lengths.
DISC_RADII = (1.678, 3.890)
#: Circularised sizes under-estimate the semi-major scale length of inclined or
#: bulge-dominated galaxies; this factor would size stamps for more (1: none, since the
#: light beyond the stamps' 9 r_e radius is well under 1% even at twice the estimate).
SIZE_MARGIN = 1.0
#: Below this aperture signal-to-noise ratio light radii are noise: the stamp keeps its
#: minimum size (faint objects are small).
SIZE_MIN_SNR = 10.0
_SIZE_FLAGS_REJECTED = int(sep.APER_ALLMASKED) | int(sep.APER_NONPOSITIVE)


def psf_radii(psf: PSFInput) -> np.ndarray:
    """The PSF image's 50% and 90% light radii in native pixels.

    A PSF model that varies is measured at the centre of its valid region. A callable PSF,
    or an image SEP cannot measure, is taken as about a pixel: (1, 3). Callers that size many
    stamps cache the result per PSF.
    """
    radii = np.array([1.0, 3.0])
    image = psf.image
    if image is None and psf.function is None and hasattr(psf, "reference_image"):
        image = psf.reference_image()
    if image is not None:
        ny, nx = image.shape
        cx, cy = psf.centre if psf.centre is not None else (0.5 * (nx - 1), 0.5 * (ny - 1))
        try:
            value, _ = sep.flux_radius(np.ascontiguousarray(image), np.array([cx]),
                                       np.array([cy]), np.array([0.5 * min(nx, ny) - 1]),
                                       np.array([0.5, 0.9]), subpix=5)
            if np.all(np.isfinite(value[0])) and np.all(value[0] > 0):
                radii = value[0] / psf.oversampling
        except Exception:  # a PSF SEP cannot measure: assume about a pixel
            pass
    return radii


def _re_from_radii(radii, psf_radii):
    """Disc scale length (pixels) from measured 50%/90% light radii, PSF removed."""
    radii = np.atleast_1d(np.asarray(radii, dtype=np.float64))
    estimates = [np.sqrt(max(r**2 - p**2, 0.0)) / k
                 for r, p, k in zip(radii, psf_radii, DISC_RADII) if np.isfinite(r)]
    return SIZE_MARGIN * max(estimates) if estimates else None


def _size_from_image(exposure, x, y, segments, psf_radii, half, extent=0.0):
    """Disc scale length (pixels) from SEP's 50% and 90% light radii around (x, y), in
    apertures of 1.5 r_90, neighbours and bad pixels masked, less the group's `extent`
    (members' distance from the centre, pixels); None if it fails."""
    ix, iy = int(np.floor(x + 0.5)), int(np.floor(y + 0.5))
    x0, y0 = ix - half, iy - half
    sub = window(exposure.image, x0, y0, 2 * half, np.nan) - exposure.bias
    bad = ~np.isfinite(sub)
    if exposure.mask is not None:
        bad |= window(exposure.mask, x0, y0, 2 * half, False)
    if exposure.weight is not None:
        bad |= window(exposure.weight, x0, y0, 2 * half, 0.0) <= 0
    if exposure.segmentation is not None:
        seg = window(exposure.segmentation, x0, y0, 2 * half, 0)
        bad |= dilate((seg != 0) & ~np.isin(seg, sorted(segments)))
    if (~bad).sum() <= 16:
        return None
    good = sub[~bad]
    centre = np.median(good)
    noise = 1.4826 * np.median(np.abs(good - centre))
    data = np.ascontiguousarray(np.where(bad, 0.0, sub - centre))
    radius, radii = 16.0, None
    position = (np.array([x - x0]), np.array([y - y0]))
    try:
        for _ in range(3):
            value, flag = sep.flux_radius(data, *position, np.array([radius]),
                                          np.array([0.5, 0.9]), mask=bad, subpix=5)
            radii = value[0]
            if flag[0] & _SIZE_FLAGS_REJECTED or not np.all(np.isfinite(radii)) \
                    or np.any(radii <= 0):
                return None
            radius = float(np.clip(1.5 * radii[1], 10.0, half - 1.0))
        flux, error, _ = sep.sum_circle(data, *position, radius, err=max(noise, 1e-30),
                                        mask=bad, subpix=5)
    except Exception:  # a failed size estimate just keeps the minimum stamp
        return None
    if not (np.isfinite(flux[0]) and flux[0] >= SIZE_MIN_SNR * error[0]):
        return None
    return _re_from_radii(np.maximum(radii - extent, 0.5 * radii), psf_radii)


def choose_stamp(exposure: ExposureInput, psf: PSFInput, x: float, y: float,
                 extent_pixels: float, segments: Collection[int], sizes: Sequence[float],
                 min_stamp: int, size_factor: float,
                 radii: Optional[np.ndarray] = None) -> int:
    """The stamp side for a group centred on pixel (x, y) of `exposure`.

    Parameters
    ----------
    exposure, psf : ExposureInput, PSFInput
    x, y : float
        The group's centre, 0-based exposure pixels.
    extent_pixels : float
        The members' largest distance from the centre, pixels.
    segments : collection of int
        The group's own segment ids (not masked while measuring its light radii).
    sizes : sequence of float
        The members' catalogue FLUX_RADIUS (pixels; NaN when unknown).
    min_stamp : int
        Smallest side, pixels.
    size_factor : float
        The stamp spans at least this many disc scale lengths.
    radii : numpy.ndarray, optional
        The PSF's light radii (:func:`psf_radii`), if already known.

    Returns
    -------
    int
        At least `min_stamp`, `size_factor` r_e plus the group's extent (r_e the larger of
        the estimates from the image and from the catalogue), and the PSF image (plus
        margins); rounded up to :data:`STAMP_SIZES`.
    """
    radii = psf_radii(psf) if radii is None else radii
    sizes = np.asarray(sizes, dtype=np.float64)
    estimates = [_size_from_image(exposure, x, y, segments, radii, min_stamp, extent_pixels)]
    if np.any(np.isfinite(sizes) & (sizes > 0)):
        estimates.append(_re_from_radii([np.nanmax(sizes)], radii))
    estimates = [e for e in estimates if e is not None and np.isfinite(e)]
    re = max(estimates) if estimates else None
    n = min_stamp
    if re is not None and np.isfinite(re):
        n = max(n, int(np.ceil(size_factor * re + 2 * extent_pixels + 8)))
    # Every member keeps a margin of the PSF's size (at least half the minimum stamp)
    # to the stamp's edges, and the stamp holds the PSF image.
    psf_side = 0 if psf.image is None else int(np.ceil(max(psf.image.shape) / psf.oversampling))
    n = max(n, psf_side, int(np.ceil(2 * extent_pixels + max(psf_side, min_stamp // 2))))
    return next((s for s in STAMP_SIZES if s >= n), STAMP_SIZES[-1])
