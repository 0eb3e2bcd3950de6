"""The pixel-shift shortcut of detection's resampling (:mod:`lensmc.pipeline.detection`):
exposures whose WCSs differ only in CRPIX are mapped onto the reference grid by slicing,
with exactly the pixels, coadd and segmentation maps that the per-pixel sky transform gives.
"""

import dataclasses

import numpy as np
import pytest
from astropy.wcs import WCS

from lensmc.pipeline import DetectionConfig, ExposureInput, detect, remap_segmentation
from lensmc.pipeline import detection


def tan_wcs(crpix, crval=(150.0, 2.0), rotation_deg=0.0, ctype=("RA---TAN", "DEC--TAN")):
    w = WCS(naxis=2)
    w.wcs.ctype = list(ctype)
    w.wcs.crval = list(crval)
    w.wcs.crpix = list(crpix)
    scale = 0.1 / 3600.0
    c, s = np.cos(np.radians(rotation_deg)), np.sin(np.radians(rotation_deg))
    w.wcs.cd = scale * np.array([[-c, s], [s, c]])
    return w


def exposure(wcs, shape, seed, mask_fraction=0.02):
    rng = np.random.default_rng(seed)
    image = rng.normal(100.0, 3.0, shape)
    # A few bright blobs so that SEP finds objects and the segmentation is not empty.
    yy, xx = np.mgrid[0:shape[0], 0:shape[1]]
    for k in range(6):
        x0, y0 = rng.uniform(10, shape[1] - 10), rng.uniform(10, shape[0] - 10)
        image += 400.0 * np.exp(-((xx - x0) ** 2 + (yy - y0) ** 2) / (2 * 2.0 ** 2))
    mask = rng.random(shape) < mask_fraction
    weight = np.full(shape, 1.0 / 9.0)
    weight[rng.random(shape) < 0.01] = 0.0
    return ExposureInput(image=image, wcs=wcs, zero_point=25.0, weight=weight, mask=mask)


def full_path(monkeypatch):
    """Force the per-pixel sky transform."""
    monkeypatch.setattr(detection, "_pixel_shift", lambda *args: None)


SHAPE = (70, 90)


@pytest.mark.parametrize("crpix", [(45.8, 36.3), (44.2, 33.6), (51.3, 30.1), (-30.7, 36.2)])
def test_shifted_exposures_give_the_same_coadd_and_segmentation(crpix, monkeypatch):
    reference = exposure(tan_wcs((45.0, 35.5)), SHAPE, 1)
    other = exposure(tan_wcs(crpix), SHAPE, 2)
    d = np.array(crpix) - np.array([45.0, 35.5])
    assert detection._pixel_shift(reference.wcs, other.wcs, SHAPE) == pytest.approx(tuple(d))
    # The nearest pixel of the reference pixel p is p + round(d): checked through the sky.
    kx, ky = detection._integer_shift(reference.wcs, other.wcs, SHAPE)
    assert (kx, ky) == (int(np.floor(d[0] + 0.5)), int(np.floor(d[1] + 0.5)))
    exposures = [reference, other]
    config = DetectionConfig()
    fast_image, fast_good = detection._detection_image(exposures, config, 25.0)
    fast = detect(exposures, config)
    fast_remapped = remap_segmentation(fast.segmentation, reference, other)
    full_path(monkeypatch)
    assert detection._integer_shift(reference.wcs, other.wcs, SHAPE) is None
    image, good = detection._detection_image(exposures, config, 25.0)
    assert np.array_equal(fast_image, image) and np.array_equal(fast_good, good)
    assert good.sum() > 0.5 * good.size
    full = detect(exposures, config)
    assert len(full.catalogue) > 0
    for name in full.catalogue.colnames:
        assert np.array_equal(fast.catalogue[name], full.catalogue[name], equal_nan=True), name
    assert np.array_equal(fast.segmentation, full.segmentation)
    remapped = remap_segmentation(full.segmentation, reference, other)
    assert remapped.dtype == fast_remapped.dtype == np.int64
    assert np.array_equal(fast_remapped, remapped)


def test_an_exposure_of_another_shape_is_shifted_exactly(monkeypatch):
    reference = exposure(tan_wcs((45.0, 35.5)), SHAPE, 1)
    other = exposure(tan_wcs((20.4, 50.2)), (100, 40), 3)
    assert detection._integer_shift(reference.wcs, other.wcs, SHAPE) == (-25, 15)
    seg = np.arange(SHAPE[0] * SHAPE[1], dtype=np.int64).reshape(SHAPE) + 1
    fast = remap_segmentation(seg, reference, other)
    fast_image = detection._detection_image([reference, other], DetectionConfig(), 25.0)
    full_path(monkeypatch)
    assert np.array_equal(fast, remap_segmentation(seg, reference, other))
    image = detection._detection_image([reference, other], DetectionConfig(), 25.0)
    assert np.array_equal(fast_image[0], image[0]) and np.array_equal(fast_image[1], image[1])
    # Reference pixel (x, y) is other's (x - 25, y + 15): its segment id lands there.
    assert fast[15 + 10, 30 - 25] == seg[10, 30]


def test_exposures_taken_at_other_times_are_still_shifted():
    a = tan_wcs((45.0, 35.5))
    b = tan_wcs((46.3, 35.9))
    for w, date, mjd in ((a, "2026-01-01T00:00:00", 61041.0),
                         (b, "2026-01-01T00:20:00", 61041.0 + 1.0 / 72.0)):
        w.wcs.dateobs, w.wcs.mjdobs = date, mjd
        w.wcs.set()
    assert detection._pixel_shift(a, b, SHAPE) == pytest.approx((1.3, 0.4))
    # Any other difference of the headers (here the frame) takes the sky transform.
    b.wcs.radesys = "FK5"
    b.wcs.equinox = 2000.0
    b.wcs.set()
    assert detection._pixel_shift(a, b, SHAPE) is None


@pytest.mark.parametrize("other", [
    dict(crval=(150.0, 2.0001)),          # another tangent point: not a pure shift
    dict(rotation_deg=0.01),              # another rotation
    dict(ctype=("RA---SIN", "DEC--SIN")),  # another projection
])
def test_wcs_that_differ_in_more_than_crpix_take_the_sky_transform(other):
    a = tan_wcs((45.0, 35.5))
    b = tan_wcs((46.3, 35.9), **other)
    assert detection._pixel_shift(a, b, SHAPE) is None


def test_half_pixel_shifts_and_distortions_take_the_sky_transform():
    a = tan_wcs((45.0, 35.5))
    # frac(d) = 0.5: the nearest pixel is decided by rounding of the sky transform.
    assert detection._pixel_shift(a, tan_wcs((46.5, 35.9)), SHAPE) is None
    assert detection._pixel_shift(a, tan_wcs((46.3, 35.5 + 0.49996)), SHAPE) is None
    assert detection._pixel_shift(a, tan_wcs((46.3, 35.5 + 0.4999)), SHAPE) is not None
    # SIP distortion on either side.
    sip = tan_wcs((46.3, 35.9))
    header = sip.to_header()
    header["CTYPE1"], header["CTYPE2"] = "RA---TAN-SIP", "DEC--TAN-SIP"
    header.update({"A_ORDER": 2, "B_ORDER": 2, "A_2_0": 1e-6, "B_0_2": 1e-6})
    sip = WCS(header)
    assert sip.sip is not None
    assert detection._pixel_shift(a, sip, SHAPE) is None
    assert detection._pixel_shift(sip, a, SHAPE) is None
    # Objects that are not astropy WCSs (e.g. a GalSim WCS adapter).
    fake = dataclasses.make_dataclass("Fake", [])()
    assert detection._pixel_shift(a, fake, SHAPE) is None


def test_grids_beyond_the_projection_domain_take_the_sky_transform():
    # A SIN projection with 2.2 deg/px: the corners lie beyond the sphere's edge, where the
    # sky transform gives no pixel; the shift would give one.
    a = tan_wcs((5.0, 5.5), ctype=("RA---SIN", "DEC--SIN"))
    b = tan_wcs((6.3, 5.9), ctype=("RA---SIN", "DEC--SIN"))
    for w in (a, b):
        w.wcs.cd = w.wcs.cd * 80000.0
        w.wcs.set()
    assert detection._pixel_shift(a, b, SHAPE) is None
    assert detection._pixel_shift(a, b, (10, 10)) is not None
