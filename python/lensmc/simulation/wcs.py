"""World coordinates of the simulated exposures: TAN projections, dithers, local Jacobians.

Every exposure of a patch has a gnomonic (TAN) WCS about the patch centre with square
pixels, north up and east to the left (CD = diag(-s, s)). A dither of (dx, dy) pixels
shifts the reference pixel, CRPIX -> CRPIX + (dx, dy): the same sky position then falls
(dx, dy) pixels further along x and y in that exposure, so positions computed from each
exposure's own header are consistent on the sky.

Galaxy shapes live on the tangent plane at each object: u towards decreasing RA (west), v
towards increasing Dec, in arcsec, the frame of :class:`lensmc.GalaxyRenderer`. Pixel
coordinates here are 0-based with pixel centres at integers.
"""

from __future__ import annotations

from typing import Any, Sequence, Tuple

import numpy as np
import numpy.typing as npt
from astropy.wcs import WCS

from .._arrays import FloatArray

from ..constants import ARCSEC_PER_RADIAN

__all__ = ["exposure_wcs", "dither_offsets", "tangent_plane", "local_jacobians"]


def exposure_wcs(shape: Sequence[int], centre: Sequence[float], pixel_scale: float,
                 dither: Sequence[float] = (0.0, 0.0)) -> Any:
    """TAN WCS of an exposure.

    Parameters
    ----------
    shape : (int, int)
        Image shape (ny, nx).
    centre : (float, float)
        (RA, Dec) of the reference point, degrees; at the image centre without dither.
    pixel_scale : float
        arcsec per pixel.
    dither : (float, float)
        (dx, dy) in pixels.

    Returns
    -------
    astropy.wcs.WCS
    """
    wcs = WCS(naxis=2)
    wcs.wcs.ctype = ["RA---TAN", "DEC--TAN"]
    wcs.wcs.cunit = ["deg", "deg"]
    wcs.wcs.crval = [float(centre[0]), float(centre[1])]
    # FITS pixel centres are 1-based: the image centre is at (n + 1) / 2.
    wcs.wcs.crpix = [(shape[1] + 1) / 2.0 + dither[0], (shape[0] + 1) / 2.0 + dither[1]]
    scale = pixel_scale / 3600.0
    wcs.wcs.cd = [[-scale, 0.0], [0.0, scale]]
    return wcs


def dither_offsets(n_exposures: int, mode: str, rng: np.random.Generator) -> FloatArray:
    """(dx, dy) pixel dithers: zero for the first exposure and for mode "none"; for
    "subpixel" uniform in [0, 1) for the others. Returns an (n_exposures, 2) array."""
    offsets = np.zeros((n_exposures, 2))
    if mode == "subpixel":
        offsets[1:] = rng.random((n_exposures - 1, 2))
    return offsets


def tangent_plane(ra: npt.ArrayLike, dec: npt.ArrayLike, ra0: npt.ArrayLike,
                  dec0: npt.ArrayLike) -> Tuple[FloatArray, FloatArray]:
    """Gnomonic projection about (ra0, dec0): (u, v) in arcsec, u towards decreasing RA."""
    ra, dec, ra0, dec0 = (np.radians(np.asarray(a, dtype=np.float64)) for a in (ra, dec, ra0, dec0))
    cos_c = np.sin(dec0) * np.sin(dec) + np.cos(dec0) * np.cos(dec) * np.cos(ra - ra0)
    xi = np.cos(dec) * np.sin(ra - ra0) / cos_c
    eta = (np.cos(dec0) * np.sin(dec) - np.sin(dec0) * np.cos(dec) * np.cos(ra - ra0)) / cos_c
    return -xi * ARCSEC_PER_RADIAN, eta * ARCSEC_PER_RADIAN


def local_jacobians(wcs: Any, x: npt.ArrayLike, y: npt.ArrayLike, step: float = 2.0,
                    ) -> FloatArray:
    """Local Jacobians [[du/dx, du/dy], [dv/dx, dv/dy]] (arcsec/pixel) at pixel positions.

    Central differences of the tangent-plane position about each object's own sky
    position, over ±`step` pixels: exact for an affine map, and the TAN projection's
    departure from one over a few pixels is far below the rounding of the sky positions,
    which a wider step divides down.

    Returns
    -------
    numpy.ndarray, shape (n, 2, 2)
    """
    xs = np.asarray(x, dtype=np.float64)
    ys = np.asarray(y, dtype=np.float64)
    ra0, dec0 = wcs.wcs_pix2world(xs, ys, 0)
    px = np.concatenate([xs + step, xs - step, xs, xs])
    py = np.concatenate([ys, ys, ys + step, ys - step])
    ra, dec = wcs.wcs_pix2world(px, py, 0)
    n = len(xs)
    u, v = tangent_plane(ra, dec, np.tile(ra0, 4), np.tile(dec0, 4))
    jacobians = np.empty((n, 2, 2))
    jacobians[:, 0, 0] = (u[:n] - u[n:2 * n]) / (2 * step)
    jacobians[:, 1, 0] = (v[:n] - v[n:2 * n]) / (2 * step)
    jacobians[:, 0, 1] = (u[2 * n:3 * n] - u[3 * n:]) / (2 * step)
    jacobians[:, 1, 1] = (v[2 * n:3 * n] - v[3 * n:]) / (2 * step)
    return jacobians
