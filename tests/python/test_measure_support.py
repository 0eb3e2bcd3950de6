"""Rows the data cannot support are flagged and carry no shear weight (MASKED_CORE,
FLUX_EXTRAPOLATED, NOISE_MISMATCH, LOW_SNR), COVERAGE columns say how much of each model the
usable pixels hold, OFF_IMAGE is decided per object, and the star/galaxy cut's size does
not change under shear.

Engine cases use the library's own renderer (matched model) with unit Gaussian noise;
pipeline cases use the shared simulated grid field (``field``) or a painted exposure.
"""

import numpy as np
import pytest
from astropy.table import Table

import lensmc
from lensmc import MEASUREMENT_FLAGS, MeasureConfig
from lensmc.pipeline import PIPELINE_FLAGS, PipelineConfig, load_psf
from lensmc.simulation import PSFConfig, diffraction_psf, shear_ellipticity, sheared_size
from pipeline_helpers import fast, first_object_pixel, measure, paint, with_image

PIXEL = 0.1
JACOBIAN = np.array([[PIXEL, 0.0], [0.0, PIXEL]])
MASKED_CORE = MEASUREMENT_FLAGS["MASKED_CORE"]
LOW_SNR = MEASUREMENT_FLAGS["LOW_SNR"]
NOISE_MISMATCH = MEASUREMENT_FLAGS["NOISE_MISMATCH"]
FLUX_EXTRAPOLATED = MEASUREMENT_FLAGS["FLUX_EXTRAPOLATED"]
OFF_IMAGE = PIPELINE_FLAGS["OFF_IMAGE"]


@pytest.fixture(scope="module")
def psf():
    return diffraction_psf(PSFConfig(), 0.03, 0.01, PIXEL)


def stamp(bank, psf, n, snr, re=0.3):
    """A convolver and a noiseless disc at the centre of an n x n stamp, scaled to `snr`."""
    convolver = lensmc.PSFConvolver(psf.image, stamp_size=n, oversampling=3)
    renderer = lensmc.GalaxyRenderer(bank, convolver, JACOBIAN, (n / 2, n / 2))
    disc, _ = renderer.render(e1=0.2, e2=-0.1, re=re, du=0.0, dv=0.0)
    return convolver, disc * (snr / np.sqrt(np.sum(disc ** 2)))


def measure_one(bank, convolver, data, weight, config=None):
    n = data.shape[0]
    exposure = lensmc.Exposure(data, weight, convolver, JACOBIAN, [(n / 2, n / 2)])
    return lensmc.measure_group([exposure], [1], bank, config or MeasureConfig())[0]


def test_zero_weight_core_of_81_pixels_is_flagged_without_weight(bank, psf):
    """The issue's case: a zero-weight 81 x 81 core; the fit to the surrounding ring used to
    come back unflagged with a flux 1e5 times the truth."""
    n = 128
    convolver, model = stamp(bank, psf, n, 100.0, re=0.5)
    weight = np.ones((n, n))
    weight[n // 2 - 40:n // 2 + 41, n // 2 - 40:n // 2 + 41] = 0.0
    data = model + np.random.default_rng(1).normal(size=(n, n))
    m = measure_one(bank, convolver, data, weight)
    assert m["flags"] & MASKED_CORE and m["flags"] & FLUX_EXTRAPOLATED
    assert m["coverage_flux"] < 0.05 and m["coverage_shape"] < 0.05
    assert m["weight"] == 0.0 and m["weight_kids"] == 0.0
    assert np.isfinite(m["e1"]) and np.isfinite(m["flux"])  # estimates kept
    assert m["coverage_exposures"].shape == (1,)
    assert m["coverage_exposures"][0] == pytest.approx(m["coverage_flux"])


def test_pure_noise_is_low_snr_without_weight_in_five_draws(bank, psf):
    """64 x 64 pure noise measured as if a galaxy were at the centre, five draws: every one
    LOW_SNR with zero weight (they used to get a quarter to half a bright galaxy's)."""
    convolver, _ = stamp(bank, psf, 64, 1.0)
    for seed in range(5):
        data = np.random.default_rng(100 + seed).normal(size=(64, 64))
        m = measure_one(bank, convolver, data, np.ones((64, 64)))
        assert m["flags"] & LOW_SNR, (seed, m["snr"])
        assert m["snr"] < MeasureConfig().min_snr
        assert m["weight"] == 0.0 and m["weight_kids"] == 0.0


def test_snr_threshold_is_a_setting(bank, psf):
    convolver, model = stamp(bank, psf, 64, 8.0)
    data = model + np.random.default_rng(3).normal(size=(64, 64))
    config = MeasureConfig()
    config.map_only = True
    default = measure_one(bank, convolver, data, np.ones((64, 64)), config)
    assert not default["flags"] & LOW_SNR and default["weight"] > 0
    config.min_snr = 1e3
    strict = measure_one(bank, convolver, data, np.ones((64, 64)), config)
    assert strict["flags"] & LOW_SNR and strict["weight"] == 0.0
    assert strict["e1"] == default["e1"]  # the flag does not change the estimate


def test_nan_hole_on_the_centre_is_masked_core_in_the_pipeline(field, bank):
    """A 5 x 5 NaN hole on the first object's centre in both exposures: the pipeline gives
    NaN pixels zero weight, the row is MASKED_CORE with zero weight; the other rows are
    unaffected by the flag."""
    _, exposures, psfs, catalogue = field
    holed = []
    for exposure, (x, y) in zip(exposures, first_object_pixel(field)):
        image = np.array(exposure.image, dtype=np.float64)
        ix, iy = int(round(x)), int(round(y))
        image[iy - 2:iy + 3, ix - 2:ix + 3] = np.nan
        holed.append(with_image(exposure, image))
    table = measure(field, bank, exposures=holed)
    plain = measure(field, bank)
    row = table[0]
    assert row["FIT_FLAGS"] & MASKED_CORE
    assert row["SHEAR_WEIGHT"] == 0.0
    assert min(row["COVERAGE_FLUX"], row["COVERAGE_SHAPE"]) < 0.8
    assert np.isfinite(row["G1"]) and np.isfinite(row["FLUX"])
    assert plain[0]["COVERAGE_FLUX"] > 0.99 and not plain[0]["FIT_FLAGS"] & MASKED_CORE
    assert not np.any(table["FIT_FLAGS"][1:] & MASKED_CORE)


def rms_adu(exposure):
    """The noise rms of an exposure's sky, from the median absolute deviation (ADU)."""
    image = np.asarray(exposure.image, dtype=np.float64)
    return 1.4826 * np.median(np.abs(image - np.median(image)))


def test_rms_map_given_as_weight_map_is_noise_mismatch(field, bank):
    """noise="weight" with the rms map passed as the weight map: chi^2/dof far from 1 in
    object and background, so NOISE_MISMATCH and no weight; the true weight map 1/rms^2 is
    clean."""
    _, exposures, _, _ = field
    wrong = [with_image(e, e.image, weight=np.full(e.image.shape, rms_adu(e)))
             for e in exposures]
    right = [with_image(e, e.image, weight=np.full(e.image.shape, rms_adu(e) ** -2))
             for e in exposures]
    _, _, psfs, catalogue = field

    def run(exposures):
        return lensmc.pipeline.measure_catalogue(exposures, psfs, catalogue,
                                                 measure_config=fast(),
                                                 config=PipelineConfig(noise="weight"),
                                                 bank=bank, progress=False)

    bad, good = run(wrong), run(right)
    galaxies = np.isfinite(good["G1"]) & (good["SNR"] > 20)
    assert np.all(bad["FIT_FLAGS"][galaxies] & NOISE_MISMATCH)
    assert np.all(bad["SHEAR_WEIGHT"][galaxies] == 0.0)
    ratio = np.asarray(bad["CHI2"][galaxies])
    assert np.all((ratio > 2) | (ratio < 0.5))
    assert not np.any(good["FIT_FLAGS"] & NOISE_MISMATCH)
    # Near 1 (the MAD rms is a rough one), far from the mismatch of the rms map.
    assert np.all(np.abs(np.asarray(good["CHI2_BKG"][galaxies]) - 1) < 0.4)


def test_only_the_off_image_member_of_a_group_is_off_image(field, bank):
    """A galaxy 5 pixels inside the left edge and a catalogue neighbour 0.8" away, off the
    image, are one friend-of-friend group; the group's centre is off the image. Only the
    neighbour is OFF_IMAGE; the galaxy is measured as it is alone."""
    objects = dict(x=[5.0], y=[40.0], mag=[21.0], e1=[0.2], e2=[-0.1], re=[0.3])
    exposure, ra, dec = paint(objects, 80, 5, field[0].psfs[0], bank)
    off_ra, off_dec = exposure.wcs.wcs_pix2world([-3.0], [40.0], 0)
    psf = load_psf(field[0].psfs[0])
    pair = Table({"OBJECT_ID": [1, 2], "RA": np.concatenate([ra, off_ra]),
                  "DEC": np.concatenate([dec, off_dec])})
    alone = Table({"OBJECT_ID": [1], "RA": ra, "DEC": dec})
    config = PipelineConfig(r_friend=1.0)
    both = lensmc.pipeline.measure_catalogue([exposure], [psf], pair, measure_config=fast(),
                                             config=config, bank=bank, progress=False)
    single = lensmc.pipeline.measure_catalogue([exposure], [psf], alone,
                                               measure_config=fast(), config=config,
                                               bank=bank, progress=False)
    by_id = {int(r["OBJECT_ID"]): r for r in both}
    assert by_id[1]["GROUP_SIZE"] == 2 and by_id[2]["GROUP_SIZE"] == 2
    assert by_id[2]["FIT_FLAGS"] & OFF_IMAGE
    assert not by_id[1]["FIT_FLAGS"] & OFF_IMAGE
    assert np.isfinite(by_id[1]["G1"])
    assert by_id[1]["G1"] == single[0]["G1"] and by_id[1]["G2"] == single[0]["G2"]
    assert abs(by_id[1]["G1"] - 0.2) < 0.1 and abs(by_id[1]["G2"] + 0.1) < 0.1


def test_circularised_size_does_not_change_under_shear():
    """sqrt(a b) of a sheared ellipse changes at O(g^2); the semi-major axis at O(g)."""
    rng = np.random.default_rng(4)
    for _ in range(20):
        e = complex(*rng.normal(0, 0.25, 2))
        re = rng.uniform(0.15, 0.6)
        g = 0.02 * np.exp(2j * rng.uniform(0, np.pi))

        def circular(size, ell):
            return size * np.sqrt((1 - abs(ell)) / (1 + abs(ell)))

        e_s = complex(shear_ellipticity(e, g))
        re_s = float(sheared_size(re, e, e_s))
        assert abs(circular(re_s, e_s) / circular(re, e) - 1) < 2 * abs(g) ** 2
        if abs(e) > 0.1:  # the semi-major axis moves at first order
            assert abs(re_s / re - 1) > 0.1 * abs(g) * abs(e) or abs(e_s) < abs(e)
