"""Stamps, masks, background and noise (:mod:`lensmc.pipeline.stamps`): segmentation masking of
neighbours, an unquantised background of digitised data, bad pixels left out, fully masked
stamps flagged, exact zeros kept, objects on the edge and off the image.
"""

import numpy as np
import pytest
from astropy.table import Table

from lensmc.pipeline import (
    PipelineConfig,
    detect_and_segment,
    load_exposure,
    load_psf,
    measure_catalogue,
)
from lensmc.pipeline.stamps import cut_stamp
from pipeline_helpers import (
    ERROR,
    NO_DATA,
    OFF_IMAGE,
    assert_no_unflagged_nan,
    fast,
    first_object_pixel,
    measure,
    paint,
    with_image,
)


def test_segmentation_masking_removes_a_neighbours_flux(field, bank):
    """A faint galaxy 1.6" from a bright one (separate groups): with the segmentation the
    neighbour's pixels are masked, and the faint galaxy's flux and shape are recovered."""
    objects = dict(x=[47.3, 63.3], y=[48.2, 52.2], mag=[22.0, 19.5], e1=[0.2, -0.3],
                   e2=[0.1, 0.2], re=[0.3, 0.6])
    exposure, ra, dec = paint(objects, 112, 3, field[0].psfs[0], bank)
    _, (segmented,) = detect_and_segment([exposure])
    x, y = (float(v) for v in exposure.wcs.world_to_pixel_values(ra[0], dec[0]))
    own = int(segmented.segmentation[int(round(y)), int(round(x))])
    neighbour = int(segmented.segmentation[int(round(objects["y"][1])),
                                           int(round(objects["x"][1]))])
    assert own != 0 and neighbour not in (0, own)
    true_flux = 10 ** (-0.4 * (22.0 - exposure.zero_point))
    factor = exposure.electron_rate_factor(exposure.zero_point)
    stamp_plain = cut_stamp(exposure, x, y, 64, set(), factor)
    stamp_masked = cut_stamp(segmented, x, y, 64, {own}, factor)
    # Every pixel of the neighbour's segment (dilated by 1 pixel) has weight 0.
    seg = segmented.segmentation[stamp_masked.origin[1]:stamp_masked.origin[1] + 64,
                                 stamp_masked.origin[0]:stamp_masked.origin[0] + 64]
    assert np.all(stamp_masked.weight[seg == neighbour] == 0)
    # The own segment is kept, except where the dilated neighbour's mask covers it.
    from lensmc.pipeline.stamps import dilate
    assert np.all(stamp_masked.weight[(seg == own) & ~dilate(seg == neighbour)] > 0)
    assert np.mean(stamp_masked.weight[seg == own] > 0) > 0.6
    in_stamp = lambda s: np.sum(np.where(s.weight > 0, s.data, 0.0))  # noqa: E731
    assert in_stamp(stamp_plain) > 5 * true_flux
    assert in_stamp(stamp_masked) < 1.2 * true_flux
    catalogue = Table({"OBJECT_ID": [1, 2], "RA": ra, "DEC": dec})
    plain = measure_catalogue([exposure], [load_psf(field[0].psfs[0])], catalogue,
                              measure_config=fast(), bank=bank, progress=False)
    masked = measure_catalogue([segmented], [load_psf(field[0].psfs[0])], catalogue,
                               measure_config=fast(), bank=bank, progress=False)
    assert plain["GROUP_SIZE"][0] == 1
    assert abs(masked["FLUX"][0] / true_flux - 1) < 0.1
    assert abs(plain["FLUX"][0] / true_flux - 1) > 0.5
    assert np.hypot(masked["G1"][0] - 0.2, masked["G2"][0] - 0.1) < 0.05
    assert masked["UNMASKED_FRACTION"][0] < 0.9


def test_background_of_digitised_data_is_not_quantised(field):
    """The local background of integer ADU data: the plain median is stuck on integers
    (up to 0.5 ADU off, several per cent of a faint galaxy's flux), the pipeline's is not."""
    from lensmc.pipeline.stamps import background_level
    rng = np.random.default_rng(2)
    e = field[1][0]
    for level in (0.25, 0.5, 0.75):
        values = np.rint(rng.normal(700.0 + level, 3.9, 20000))
        assert abs(np.median(values) - 700.0 - level) >= 0.24
        assert background_level(values) == pytest.approx(700.0 + level, abs=0.1)
        image = np.rint(rng.normal(700.0 + level, 3.9, (80, 80)))
        exposure = with_image(e, image, bias=0.0, wcs=e.wcs)
        stamp = cut_stamp(exposure, 40.0, 40.0, 64, set(), 1.0)
        assert stamp.background == pytest.approx(700.0 + level, abs=0.15)
        assert stamp.noise == pytest.approx(np.hypot(3.9, np.sqrt(1 / 12)), rel=0.05)
    assert background_level([1.5, 2.5, 3.25]) == 2.5  # not integers: the plain median


def test_nan_and_infinite_pixels_are_left_out(field, bank):
    _, exposures, _, _ = field
    damaged = []
    for e, (x, y) in zip(exposures, first_object_pixel(field)):
        image = e.image.copy()
        ix, iy = int(round(x)), int(round(y))
        image[iy - 1:iy + 2, ix - 1:ix + 2] = np.nan
        image[iy + 5, ix] = np.inf
        image[iy - 5, ix] = -np.inf
        damaged.append(with_image(e, image))
    table = measure(field, bank, exposures=damaged)
    reference = measure(field, bank)
    assert not np.any(table["FIT_FLAGS"] & ERROR)
    assert_no_unflagged_nan(table)
    assert table["UNMASKED_FRACTION"][0] < 1.0
    assert np.isfinite(table["G1"][0]) and abs(table["G1"][0] - reference["G1"][0]) < 0.05
    np.testing.assert_array_equal(table["G1"][1:], reference["G1"][1:])


def test_fully_masked_stamp_and_zero_weights_are_flagged(field, bank):
    _, exposures, _, _ = field
    masked = []
    for e, (x, y) in zip(exposures, first_object_pixel(field)):
        mask = np.zeros(e.image.shape, dtype=bool)
        ix, iy = int(round(x)), int(round(y))
        mask[max(iy - 60, 0):iy + 60, max(ix - 60, 0):ix + 60] = True
        masked.append(with_image(e, e.image, mask=mask))
    table = measure(field, bank, exposures=masked)
    assert table["FIT_FLAGS"][0] & NO_DATA
    assert np.isnan(table["G1"][0]) and table["SHEAR_WEIGHT"][0] == 0
    assert not np.any(table["FIT_FLAGS"][1:] & (NO_DATA | ERROR))
    assert_no_unflagged_nan(table)
    # Zero weights everywhere, with the noise from the weight maps: every row flagged.
    # Zero weights everywhere: they mark every pixel unusable, whichever noise is used.
    zero = [with_image(e, e.image, weight=np.zeros(e.image.shape)) for e in exposures]
    for noise in ("background", "weight"):
        flagged = measure_catalogue(zero, field[2], field[3], measure_config=fast(),
                                    config=PipelineConfig(noise=noise), bank=bank,
                                    progress=False)
        assert np.all(flagged["FIT_FLAGS"] & NO_DATA)
        assert np.all(np.isnan(flagged["G1"])) and np.all(flagged["SHEAR_WEIGHT"] == 0)
    # Weights from the maps work when they are there; rms maps give the same weights.
    result = field[0]
    weighted = [load_exposure(f.image, weight=str(f.weight)) for f in result.exposures]
    rms = [with_image(e, e.image, weight=None, rms=1 / np.sqrt(e.weight)) for e in weighted]
    np.testing.assert_allclose(rms[0].weight, weighted[0].weight, rtol=1e-12)
    table = measure_catalogue(weighted, field[2], field[3], measure_config=fast(),
                              config=PipelineConfig(noise="weight"), bank=bank, progress=False)
    assert not np.any(table["FIT_FLAGS"] & (NO_DATA | ERROR))
    assert_no_unflagged_nan(table)


def test_exact_zeros_are_valid_data(field, bank):
    """Zero-valued pixels (zero-padded or noiseless data) are data, not holes."""
    _, exposures, _, _ = field
    zeroed = []
    for e, (x, y) in zip(exposures, first_object_pixel(field)):
        image = e.image - e.bias  # the background now sits near the sky level
        ix, iy = int(round(x)), int(round(y))
        image[iy + 10:iy + 20, ix - 20:ix + 20] = 0.0
        zeroed.append(with_image(e, image, bias=0.0))
    table = measure(field, bank, exposures=zeroed)
    assert table["UNMASKED_FRACTION"][0] == 1.0
    assert np.isfinite(table["G1"][0])
    assert not np.any(table["FIT_FLAGS"] & (ERROR | NO_DATA))


def test_objects_on_the_edge_corner_and_off_the_image(field, bank):
    _, exposures, _, _ = field
    ny, nx = exposures[0].image.shape
    positions = [(0.0, ny / 2), (0.0, 0.0), (nx - 1.0, ny - 1.0), (-40.0, -40.0),
                 (nx + 500.0, 10.0), (nx / 2, ny / 2)]
    catalogue = Table({"OBJECT_ID": np.arange(100, 100 + len(positions)),
                       "X": [p[0] for p in positions], "Y": [p[1] for p in positions]})
    catalogue.add_row((200, np.nan, 5.0))
    table = measure(field, bank, catalogue=catalogue)
    assert len(table) == len(catalogue)
    np.testing.assert_array_equal(table["OBJECT_ID"], catalogue["OBJECT_ID"])
    flags = np.asarray(table["FIT_FLAGS"])
    assert np.all(flags[[3, 4, 6]] & OFF_IMAGE)
    assert not np.any(flags[[0, 1, 2, 5]] & (OFF_IMAGE | ERROR))
    assert_no_unflagged_nan(table)
    assert np.all(table["SHEAR_WEIGHT"][[3, 4, 6]] == 0)
