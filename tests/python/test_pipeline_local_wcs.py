"""The 9-point least-squares local WCS Jacobian (:mod:`lensmc.pipeline.local_wcs`) against
astropy's derivatives of a rotated, skewed TAN-SIP WCS, and the CD matrix of a plain TAN one.
"""

import numpy as np
import pytest
from astropy.wcs import WCS
from astropy.wcs.utils import local_partial_pixel_derivatives

from lensmc.pipeline import local_jacobian
from pipeline_helpers import sip_header


@pytest.mark.parametrize("x, y", [(0.0, 0.0), (119.0, 79.0), (250.3, -30.7), (-200.0, 400.0)])
def test_local_jacobian_agrees_with_astropy(x, y):
    """The 9-point least-squares Jacobian of a rotated, skewed TAN-SIP WCS (across RA = 0)
    equals astropy's derivatives of the WCS at the point, in the tangent plane there."""
    wcs = WCS(sip_header())
    ra0, dec0 = (float(v) for v in wcs.pixel_to_world_values(x, y))
    jacobian, offset = local_jacobian(wcs, x, y, ra0, dec0)
    # astropy's forward differences d(ra, dec)/d(x, y) (degrees/pixel), made central by
    # averaging those at (x, y) and one pixel before, with RA differences wrapped.
    d = np.empty((2, 2))
    for axis in range(2):
        before = (x - 1, y) if axis == 0 else (x, y - 1)
        forward = local_partial_pixel_derivatives(wcs, x, y)[:, axis]
        backward = local_partial_pixel_derivatives(wcs, *before)[:, axis]
        d[:, axis] = 0.5 * (forward + backward)
    d[0] = (d[0] + 180.0) % 360.0 - 180.0
    expected = 3600.0 * np.array([-np.cos(np.radians(dec0)) * d[0], d[1]])
    np.testing.assert_allclose(jacobian, expected, rtol=0, atol=1e-8)
    np.testing.assert_allclose(offset, 0.0, atol=1e-5)  # the grid's curvature: ~1e-6"
    # The offset of this exposure's pixel from a nominal position 0.2" west and 0.1" north:
    nominal_ra = ra0 + 0.2 / 3600 / np.cos(np.radians(dec0))
    _, shifted = local_jacobian(wcs, x, y, nominal_ra, dec0 + 0.1 / 3600)
    np.testing.assert_allclose(shifted, [0.2, -0.1], atol=1e-6)


def test_local_jacobian_of_a_tan_wcs_at_its_reference_pixel_is_the_cd_matrix():
    header = sip_header()
    for key in [k for k in header if k[:2] in ("A_", "B_")]:
        del header[key]
    header["CTYPE1"], header["CTYPE2"] = "RA---TAN", "DEC--TAN"
    wcs = WCS(header)
    x, y = header["CRPIX1"] - 1, header["CRPIX2"] - 1
    jacobian, _ = local_jacobian(wcs, x, y, header["CRVAL1"], header["CRVAL2"])
    cd = 3600 * np.array([[header["CD1_1"], header["CD1_2"]], [header["CD2_1"], header["CD2_2"]]])
    np.testing.assert_allclose(jacobian, [-cd[0], cd[1]], atol=1e-10)
