"""Local affine approximation of a WCS at an object, in the tangent plane (paper Sect. 2.4).

Nine points on a 0.3" square grid in pixel coordinates, centred at the object's nominal
pixel position, are mapped to the sky and projected onto the plane tangent at the object's
nominal (RA, Dec) with u towards decreasing RA (west) and v towards increasing Dec; the
least-squares affine map from pixel offsets to (u, v) gives the Jacobian, and its constant
term the astrometric offset of this exposure (how far from the nominal position the pixel
position maps, which is ~0 when the position was computed with the same WCS).
"""

import numpy as np

from ..constants import ARCSEC_PER_RADIAN

__all__ = ["tangent_plane", "local_jacobian"]


def tangent_plane(ra, dec, ra0, dec0):
    """Gnomonic projection (u, v) in arcsec of (ra, dec) about (ra0, dec0), all in degrees.

    u = -ξ (towards decreasing RA), v = η.
    """
    a, d = np.radians(ra), np.radians(dec)
    a0, d0 = np.radians(ra0), np.radians(dec0)
    cos_c = np.sin(d) * np.sin(d0) + np.cos(d) * np.cos(d0) * np.cos(a - a0)
    xi = np.cos(d) * np.sin(a - a0) / cos_c
    eta = (np.sin(d) * np.cos(d0) - np.cos(d) * np.sin(d0) * np.cos(a - a0)) / cos_c
    return -xi * ARCSEC_PER_RADIAN, eta * ARCSEC_PER_RADIAN


def local_jacobian(wcs, x, y, ra0, dec0, grid=0.3, pixel_scale=0.1):
    """Jacobian [[du/dx, du/dy], [dv/dx, dv/dy]] (arcsec/pixel) and offset (u0, v0) (arcsec).

    Parameters
    ----------
    wcs : object with pixel_to_world_values (0-based pixels → degrees)
    x, y : float
        Nominal pixel position of the object.
    ra0, dec0 : float
        Nominal sky position (degrees): the tangent point.
    grid : float
        Side of the 3x3 grid, arcsec.
    pixel_scale : float
        Approximate pixel scale, arcsec, to size the grid in pixels.
    """
    half = 0.5 * grid / pixel_scale
    dx, dy = np.meshgrid([-half, 0.0, half], [-half, 0.0, half])
    dx, dy = dx.ravel(), dy.ravel()
    ra, dec = wcs.pixel_to_world_values(x + dx, y + dy)
    u, v = tangent_plane(np.asarray(ra), np.asarray(dec), ra0, dec0)
    design = np.column_stack([dx, dy, np.ones_like(dx)])
    (dudx, dudy, u0), *_ = np.linalg.lstsq(design, u, rcond=None)
    (dvdx, dvdy, v0), *_ = np.linalg.lstsq(design, v, rcond=None)
    return np.array([[dudx, dudy], [dvdx, dvdy]]), np.array([u0, v0])
