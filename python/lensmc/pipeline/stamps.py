"""Cutting an object group's stamp out of one exposure, with its mask, background and noise.

The pixels used are those inside the image, finite, with positive finite weight (when the
exposure has a weight map), and outside the binary mask that combines the user's mask with
the segments of objects outside the group, dilated by one pixel (paper Sect. 2.4). The
local background is the sigma-clipped median of the usable pixels outside every segment
(dilated) and the noise their sigma-clipped standard deviation, both after masking. Exact
zeros are valid data.

Digitised images hold integers, whose plain median is an integer (or half-integer): up to
half an ADU from the true level, which on a faint galaxy's footprint of hundreds of pixels
is a flux error of several per cent. For integer-valued data the median is therefore the
grouped-data median, interpolated within the integer bin that holds it.
"""

from dataclasses import dataclass
from typing import Optional

import numpy as np
from astropy.stats import sigma_clip

__all__ = ["StampData", "cut_stamp", "dilate", "background_level", "footprint_mask"]

#: Fewest background pixels for a local background and noise estimate.
MIN_BACKGROUND_PIXELS = 16


@dataclass
class StampData:
    """A stamp ready for the likelihood: e-/s data, inverse-variance weights, positions."""

    data: np.ndarray
    weight: np.ndarray
    origin: tuple          # (x, y) of the stamp's pixel (0, 0) in the exposure
    unmasked_fraction: float
    background: float      # e-/s per pixel, subtracted
    noise: float           # e-/s per pixel
    #: The pixels the background was estimated from (boolean, the stamp's shape).
    background_pixels: Optional[np.ndarray] = None


def window(array, x0, y0, n, fill):
    """The n x n window of `array` whose pixel (0, 0) is array pixel (x0, y0), padded."""
    out = np.full((n, n), fill, dtype=array.dtype)
    ny, nx = array.shape
    xs, ys = max(x0, 0), max(y0, 0)
    xe, ye = min(x0 + n, nx), min(y0 + n, ny)
    if xe > xs and ye > ys:
        out[ys - y0:ye - y0, xs - x0:xe - x0] = array[ys:ye, xs:xe]
    return out


def dilate(mask):
    """Binary dilation by one pixel (3x3 square)."""
    grown = mask.copy()
    grown[1:, :] |= mask[:-1, :]
    grown[:-1, :] |= mask[1:, :]
    step = grown.copy()
    grown[:, 1:] |= step[:, :-1]
    grown[:, :-1] |= step[:, 1:]
    return grown


def background_level(values):
    """Median of `values`, interpolated within its bin for integer-valued (digitised) data."""
    values = np.asarray(values, dtype=np.float64)
    median = float(np.median(values))
    if values.size and np.all(values == np.round(values)):
        centre = np.round(median)
        below = np.count_nonzero(values < centre)
        at = np.count_nonzero(values == centre)
        if at:
            median = float(centre - 0.5 + (0.5 * values.size - below) / at)
    return median


def footprint_mask(n, origin, xs, ys, radii):
    """The pixels of an n x n stamp (pixel (0, 0) at exposure pixel `origin`) within
    `radii` of the exposure positions (`xs`, `ys`): other objects' light footprints.

    Parameters
    ----------
    n : int
    origin : (int, int)
    xs, ys, radii : array_like
        Centres and radii, exposure pixels.

    Returns
    -------
    numpy.ndarray of bool, shape (n, n)
    """
    mask = np.zeros((n, n), dtype=bool)
    grid = np.arange(n, dtype=np.float64)
    for x, y, r in zip(np.atleast_1d(xs), np.atleast_1d(ys), np.atleast_1d(radii)):
        if not (np.isfinite(x) and np.isfinite(y) and r > 0):
            continue
        cx, cy = x - origin[0], y - origin[1]
        # Only the bounding box of the disc is tested.
        x0, x1 = max(int(np.floor(cx - r)), 0), min(int(np.ceil(cx + r)) + 1, n)
        y0, y1 = max(int(np.floor(cy - r)), 0), min(int(np.ceil(cy + r)) + 1, n)
        if x1 <= x0 or y1 <= y0:
            continue
        dx, dy = grid[x0:x1] - cx, grid[y0:y1] - cy
        mask[y0:y1, x0:x1] |= dx[None, :] ** 2 + dy[:, None] ** 2 <= r * r
    return mask


def cut_stamp(exposure, x, y, n, group_segments, factor, noise="background",
              extra_mask=None):
    """Cut the stamp of side `n` centred on pixel (x, y) of `exposure`.

    Parameters
    ----------
    exposure : ExposureInput
    x, y : float
        The group's centre in exposure pixels (0-based).
    n : int
    group_segments : set of int
        Segment ids of the group's own objects (never masked).
    factor : float
        ADU → e-/s multiplier (ExposureInput.electron_rate_factor).
    noise : {"background", "weight"}
        Weights from the background noise (uniform over the usable pixels) or from the
        exposure's weight map.
    extra_mask : callable, optional
        ``extra_mask(n, origin)`` gives more pixels to mask (other objects' footprints,
        :func:`footprint_mask`); the group's own segments stay unmasked.

    Returns
    -------
    StampData or None
        None when the stamp has no usable pixel.
    """
    x0 = int(np.floor(x + 0.5)) - n // 2
    y0 = int(np.floor(y + 0.5)) - n // 2
    ny, nx = exposure.image.shape
    inside = np.zeros((n, n), dtype=bool)
    inside[max(-y0, 0):max(min(ny - y0, n), 0), max(-x0, 0):max(min(nx - x0, n), 0)] = True
    raw = window(exposure.image, x0, y0, n, np.nan)
    image = raw - exposure.bias
    usable = inside & np.isfinite(image)
    weight_map = None
    if exposure.weight is not None:
        weight_map = window(exposure.weight, x0, y0, n, 0.0)
        usable &= weight_map > 0
    # One binary mask: the user's bad pixels and the other groups' segments, dilated.
    masked = np.zeros((n, n), dtype=bool)
    if exposure.mask is not None:
        masked |= window(exposure.mask, x0, y0, n, False)
    in_any_segment = np.zeros((n, n), dtype=bool)
    if exposure.segmentation is not None:
        seg = window(exposure.segmentation, x0, y0, n, 0)
        in_any_segment = seg != 0
        masked |= in_any_segment & ~np.isin(seg, sorted(group_segments))
    if masked.any():
        usable &= ~dilate(masked)
    if extra_mask is not None:
        own = in_any_segment & ~masked
        usable &= ~(extra_mask(n, (x0, y0)) & ~own)
    if not usable.any():
        return None
    background_pixels = usable & ~dilate(in_any_segment)
    if background_pixels.sum() < MIN_BACKGROUND_PIXELS:
        background_pixels = usable
    # Clipped in the stored units, where digitised data are integers.
    values = np.asarray(sigma_clip(raw[background_pixels], sigma=3.0, maxiters=5,
                                   masked=False), dtype=np.float64)
    if values.size == 0:
        values = raw[background_pixels]
    median = background_level(values) - exposure.bias
    std = float(np.std(values)) if values.size > 1 else 0.0
    if not np.isfinite(std) or std <= 0:
        everything = raw[background_pixels]
        std = float(np.std(everything)) if everything.size > 1 else 0.0
    data = np.where(usable, (image - median) * factor, np.nan)
    if noise == "weight" and weight_map is not None:
        weight = np.where(usable, weight_map / factor**2, 0.0)
    else:
        sigma = std * factor
        weight = np.where(usable, 1.0 / sigma**2, 0.0) if sigma > 0 else np.zeros((n, n))
    if not (weight > 0).any():
        return None
    return StampData(data=np.ascontiguousarray(data), weight=np.ascontiguousarray(weight),
                     origin=(x0, y0), unmasked_fraction=float(usable.mean()),
                     background=float(median * factor), noise=float(std * factor),
                     background_pixels=background_pixels)
