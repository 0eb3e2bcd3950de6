"""The catalogue pipeline: inputs, detection, grouping, stamps, WCS, the run, the output.

Small simulated fields throughout (a few galaxies on a grid, or hand-placed pairs painted
with the simulator's building blocks), MAP-only fits where the test is about plumbing and
short chains where MCMC output is needed, so the module runs in about a minute on 2 cores.
"""

import json

import numpy as np
import pytest
from astropy.io import fits
from astropy.table import Table
from astropy.wcs import WCS
from astropy.wcs.utils import local_partial_pixel_derivatives
from scipy import stats

from lensmc import MEASUREMENT_FLAGS, MeasureConfig, TemplateBank
from lensmc.cli import main
from lensmc.errors import InvalidArgumentError, PSFNormalisationWarning
from lensmc.pipeline import (
    COLUMNS,
    PIPELINE_FLAGS,
    DetectionConfig,
    ExposureInput,
    PipelineConfig,
    PSFInput,
    detect,
    detect_and_segment,
    friends_of_friends,
    galsim_wcs,
    load_exposure,
    load_psf,
    local_jacobian,
    measure_catalogue,
    read_catalogue,
    read_catalogue_file,
    remap_segmentation,
    write_catalogue,
)
from lensmc.pipeline.stamps import cut_stamp
from lensmc.simulation import InstrumentConfig, SimulationConfig, simulate_field
from lensmc.simulation import load_psf as simulation_psf
from lensmc.simulation.noise import bias_adu, expose
from lensmc.simulation.scene import LensMCStampRenderer, paint_exposure
from lensmc.simulation.wcs import exposure_wcs, local_jacobians

FLOAT_COLUMNS = [name for name, dtype, *_ in COLUMNS if dtype == "f8"]
KEY_COLUMNS = ["G1", "G2", "E_VAR", "RE", "FLUX", "SNR", "SHEAR_WEIGHT"]
NO_DATA = MEASUREMENT_FLAGS["NO_DATA"]
OFF_IMAGE = PIPELINE_FLAGS["OFF_IMAGE"]
ERROR = PIPELINE_FLAGS["MEASUREMENT_ERROR"]


def fast():
    """MAP only: for tests of plumbing."""
    config = MeasureConfig()
    config.map_only = True
    return config


def short_chains(burn_in=200, samples=60):
    config = MeasureConfig()
    config.sampler.burn_in = burn_in
    config.sampler.samples = samples
    return config


def grid_config(galaxies=6, stars=1, exposures=2, exposure_time=565.0, magnitudes=(20.5, 22.5)):
    config = SimulationConfig()
    config.layout.kind = "grid"
    config.layout.n_galaxies = galaxies
    config.layout.n_stars = stars
    config.instrument.n_exposures = exposures
    config.instrument.exposure_time = exposure_time
    config.instrument.dither = "subpixel" if exposures > 1 else "none"
    config.shear.n_clones = 1
    config.population.galaxy_magnitudes = magnitudes
    return config


@pytest.fixture(scope="module")
def field(tmp_path_factory):
    """6 galaxies and a star on a grid, 2 sub-pixel-dithered exposures, from FITS files."""
    result = simulate_field(grid_config(), tmp_path_factory.mktemp("field"), seed=11)
    exposures = [load_exposure(f.image) for f in result.exposures]
    psfs = [load_psf(f.psf) for f in result.exposures]
    return result, exposures, psfs, result.truth["OBJECT_ID", "RA", "DEC"]


@pytest.fixture(scope="module")
def bank():
    return TemplateBank()


def measure(field, bank, catalogue=None, exposures=None, psfs=None, config=None, **kwargs):
    _, default_exposures, default_psfs, default_catalogue = field
    return measure_catalogue(exposures or default_exposures, psfs or default_psfs,
                             default_catalogue if catalogue is None else catalogue,
                             measure_config=config or fast(), bank=bank, progress=False,
                             **kwargs)


def assert_no_unflagged_nan(table):
    clean = table[table["FIT_FLAGS"] == 0]
    for name in KEY_COLUMNS:
        assert np.all(np.isfinite(clean[name])), name


def assert_tables_identical(a, b):
    assert a.colnames == b.colnames
    for name in a.colnames:
        np.testing.assert_array_equal(np.asarray(a[name]), np.asarray(b[name]), err_msg=name)


# --- painting hand-placed scenes with the simulator's building blocks -------------------------

def paint(objects, side, seed, psf_path, bank, instrument=None):
    """An ExposureInput of galaxies at pixel positions (pure discs), with Euclid-like noise.

    `objects`: dict of arrays x, y, mag, e1, e2, re. Returns (exposure, ra, dec).
    """
    inst = instrument or InstrumentConfig()
    psf = simulation_psf(psf_path, 3)
    wcs = exposure_wcs((side, side), inst.centre, inst.pixel_scale)
    x, y = np.asarray(objects["x"], float), np.asarray(objects["y"], float)
    electrons = 10 ** (-0.4 * (np.asarray(objects["mag"]) - inst.zero_point)) * inst.exposure_time
    image = paint_exposure((side, side), LensMCStampRenderer(bank, psf), x, y,
                           local_jacobians(wcs, x, y), np.full(len(x), 64), electrons,
                           np.asarray(objects["e1"]), np.asarray(objects["e2"]),
                           np.asarray(objects["re"]), np.zeros(len(x)))
    adu = expose(image, inst, np.random.default_rng(seed))
    ra, dec = wcs.wcs_pix2world(x, y, 0)
    exposure = ExposureInput(adu, wcs, zero_point=inst.zero_point, gain=inst.gain,
                             exposure_time=inst.exposure_time, bias=bias_adu(inst),
                             name=f"painted{seed}")
    return exposure, ra, dec


# --- accuracy ----------------------------------------------------------------------------------

def test_dithered_exposures_agree_with_one_exposure_of_the_combined_depth(tmp_path, bank):
    """Four dithered exposures and one exposure four times as long: the same ellipticities
    and magnitudes within the errors (independent noise, so the differences are pulls of
    variance var_a + var_b).

    MAP with Laplace errors on galaxies fainter than 22.5: the errors leave out the
    sources' own Poisson noise (as the paper's do), which matters for brighter ones, and
    the variance of 200 MCMC samples with effective sizes of 5-30 scatters too much for a
    chi-square test of 20 pulls."""
    mags = (22.5, 24.0)
    dithered = simulate_field(grid_config(galaxies=10, stars=0, exposures=4, magnitudes=mags),
                              tmp_path / "dithered", seed=5)
    deep = simulate_field(grid_config(galaxies=10, stars=0, exposures=1, exposure_time=4 * 565.0,
                                      magnitudes=mags), tmp_path / "deep", seed=5)
    np.testing.assert_allclose(dithered.truth["E1_SHEARED"], deep.truth["E1_SHEARED"])
    tables = []
    for result in (dithered, deep):
        exposures = [load_exposure(f.image) for f in result.exposures]
        psfs = [load_psf(f.psf) for f in result.exposures]
        tables.append(measure_catalogue(exposures, psfs, result.truth, bank=bank,
                                        measure_config=fast(), progress=False))
    a, b = tables
    assert list(a["NEXP"]) == [4] * 10 and list(b["NEXP"]) == [1] * 10
    serious = ~(MEASUREMENT_FLAGS["BULGE_MODE_SWAPPED"] | MEASUREMENT_FLAGS["BAD_FIT"])
    good = ((a["FIT_FLAGS"] & serious) == 0) & ((b["FIT_FLAGS"] & serious) == 0)
    assert good.sum() >= 8
    pulls = np.concatenate([
        (a[c][good] - b[c][good]) / np.sqrt(a[v][good] + b[v][good])
        for c, v in (("G1", "E1_VAR"), ("G2", "E2_VAR"))])
    assert np.all(np.abs(pulls) < 4.5), pulls
    assert np.sum(pulls**2) < stats.chi2.ppf(0.999, len(pulls)), pulls
    # Photometric normalisation: e-/s from GAIN, EXPTIME and the zero point.
    # (Flux errors are not reported; faint galaxies' sizes and fluxes are degenerate.)
    for table in (a, b):
        offsets = table["MAGNITUDE"][good] - dithered.truth["MAG"][good]
        assert abs(np.mean(offsets)) < 0.05 and np.median(np.abs(offsets)) < 0.1


@pytest.fixture(scope="module")
def pair_field(field, bank):
    """8 pairs of similar galaxies 0.7" apart, far from each other, with a SEP segmentation."""
    rng = np.random.default_rng(5)
    n, columns, spacing, separation = 8, 4, 60, 7.0
    cx = (np.arange(n) % columns + 0.5) * spacing
    cy = (np.arange(n) // columns + 0.5) * spacing
    angle = rng.uniform(0, np.pi, n)
    dx, dy = 0.5 * separation * np.cos(angle), 0.5 * separation * np.sin(angle)
    objects = dict(x=np.concatenate([cx - dx, cx + dx]) + rng.uniform(-0.5, 0.5, 2 * n),
                   y=np.concatenate([cy - dy, cy + dy]) + rng.uniform(-0.5, 0.5, 2 * n),
                   mag=rng.uniform(21.0, 22.0, 2 * n), re=rng.uniform(0.25, 0.4, 2 * n),
                   e1=rng.normal(0, 0.25, 2 * n), e2=rng.normal(0, 0.25, 2 * n))
    exposure, ra, dec = paint(objects, columns * spacing, 1, field[0].psfs[0], bank)
    _, segmented = detect_and_segment([exposure])
    catalogue = Table({"OBJECT_ID": np.arange(1, 2 * n + 1), "RA": ra, "DEC": dec})
    return segmented, load_psf(field[0].psfs[0]), catalogue, objects


def test_joint_fits_of_close_pairs_reduce_the_neighbour_bias(pair_field, bank):
    """Pairs within r_friend fitted jointly vs each member alone with the other masked by
    the segmentation: the joint fit removes most of the neighbour bias."""
    exposures, psf, catalogue, truth = pair_field
    errors = {}
    for name, r_friend in (("joint", 1.0), ("single", 0.0)):
        table = measure_catalogue(exposures, [psf], catalogue, measure_config=fast(),
                                  config=PipelineConfig(r_friend=r_friend), bank=bank,
                                  progress=False)
        expected_size = 2 if r_friend else 1
        assert np.all(table["GROUP_SIZE"] == expected_size)
        assert not np.any(table["FIT_FLAGS"] & (ERROR | NO_DATA | OFF_IMAGE))
        errors[name] = np.hypot(table["G1"] - truth["e1"], table["G2"] - truth["e2"])
    rms = {name: float(np.sqrt(np.mean(e**2))) for name, e in errors.items()}
    assert rms["joint"] < 0.05, rms
    assert rms["joint"] < 0.3 * rms["single"], rms
    assert np.median(errors["joint"]) < 0.5 * np.median(errors["single"]), rms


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


def sip_header():
    header = fits.Header()
    header.update({"CTYPE1": "RA---TAN-SIP", "CTYPE2": "DEC--TAN-SIP", "CRVAL1": 359.99,
                   "CRVAL2": -40.0, "CRPIX1": 120.0, "CRPIX2": 80.0, "CUNIT1": "deg",
                   "CUNIT2": "deg", "A_ORDER": 2, "B_ORDER": 2, "A_0_2": 2e-6, "A_1_1": -3e-6,
                   "A_2_0": 1e-6, "B_0_2": -1e-6, "B_1_1": 2e-6, "B_2_0": 4e-6})
    scale, angle, skew = 0.1 / 3600, np.radians(30.0), 0.02
    rotation = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    cd = scale * rotation @ np.array([[-1.0, skew], [0.0, 1.0]])
    for i in range(2):
        for j in range(2):
            header[f"CD{i + 1}_{j + 1}"] = cd[i, j]
    return header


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


def test_galsim_wcs_matches_astropy(field, bank):
    """A GalSim WCS (GSFitsWCS of the same header) maps pixels like astropy in 0-based
    pixels, gives the same Jacobian, and measures identically within rounding."""
    galsim = pytest.importorskip("galsim")
    header = sip_header()
    astropy_wcs = WCS(header)
    adapter = galsim_wcs(galsim.GSFitsWCS(header=header))
    x, y = np.array([0.0, 10.5, 300.0]), np.array([0.0, -20.0, 150.25])
    ra, dec = adapter.pixel_to_world_values(x, y)
    ra_a, dec_a = astropy_wcs.pixel_to_world_values(x, y)
    np.testing.assert_allclose(ra, ra_a, atol=1e-10)
    np.testing.assert_allclose(dec, dec_a, atol=1e-10)
    bx, by = adapter.world_to_pixel_values(ra, dec)
    np.testing.assert_allclose(bx, x, atol=1e-6)
    np.testing.assert_allclose(by, y, atol=1e-6)
    j_g, _ = local_jacobian(adapter, 10.5, -20.0, ra[1], dec[1])
    j_a, _ = local_jacobian(astropy_wcs, 10.5, -20.0, ra[1], dec[1])
    np.testing.assert_allclose(j_g, j_a, atol=1e-9)
    # A GalSim WCS given directly to an exposure is wrapped (image origin 1).
    result, exposures, psfs, catalogue = field
    header = fits.getheader(result.exposures[0].image)
    for key in ("PC1_1", "PC1_2", "PC2_1", "PC2_2"):  # GalSim wants all of them
        header.setdefault(key, 1.0 if key in ("PC1_1", "PC2_2") else 0.0)
    as_galsim = ExposureInput(exposures[0].image, galsim.GSFitsWCS(header=header),
                              zero_point=exposures[0].zero_point, gain=exposures[0].gain,
                              exposure_time=exposures[0].exposure_time, bias=exposures[0].bias)
    a = measure(field, bank, exposures=[exposures[0]], psfs=[psfs[0]])
    b = measure(field, bank, exposures=[as_galsim], psfs=[psfs[0]])
    galaxies = ~result.truth["IS_STAR"]  # (a star's ellipticity is not determined)
    np.testing.assert_allclose(b["G1"][galaxies], a["G1"][galaxies], atol=1e-5)
    np.testing.assert_allclose(b["RA"][galaxies], a["RA"][galaxies], atol=1e-9)


# --- detection ---------------------------------------------------------------------------------

def test_detection_finds_the_objects_and_segments_them(field):
    result, exposures, _, _ = field
    truth = result.truth
    found = detect(exposures)
    table = found.catalogue
    assert len(table) == len(truth)
    for name in ("OBJECT_ID", "X", "Y", "RA", "DEC", "FLUX", "FLUX_RADIUS"):
        assert name in table.colnames
    # Every object found within 0.15" of its true position.
    distance = np.hypot((table["RA"][:, None] - truth["RA"][None, :])
                        * np.cos(np.radians(truth["DEC"][None, :])),
                        table["DEC"][:, None] - truth["DEC"][None, :]) * 3600
    assert np.all(distance.min(axis=1) < 0.15) and np.all(distance.min(axis=0) < 0.15)
    # The segment under each detection is its own id.
    seg = found.segmentation
    ix, iy = np.rint(table["X"]).astype(int), np.rint(table["Y"]).astype(int)
    np.testing.assert_array_equal(seg[iy, ix], table["OBJECT_ID"])
    # Remapped to the dithered exposure, each object's segment sits under its position there.
    remapped = remap_segmentation(seg, exposures[0], exposures[1])
    x1, y1 = exposures[1].wcs.world_to_pixel_values(table["RA"], table["DEC"])
    np.testing.assert_array_equal(remapped[np.rint(y1).astype(int), np.rint(x1).astype(int)],
                                  table["OBJECT_ID"])
    # Thresholds are configurable: a very high one finds only the brightest.
    bright = detect(exposures, DetectionConfig(threshold=40.0)).catalogue
    assert 0 < len(bright) < len(table)
    with pytest.raises(InvalidArgumentError, match="detection.threshold"):
        detect(exposures, DetectionConfig(threshold=-1.0))


def test_detected_catalogue_measures_like_the_truth_catalogue(field, bank):
    result, exposures, psfs, catalogue = field
    detections, segmented = detect_and_segment(exposures)
    assert all(e.segmentation is not None for e in segmented)
    table = measure(field, bank, catalogue=detections, exposures=segmented)
    assert len(table) == len(detections)
    assert not np.any(table["FIT_FLAGS"] & (ERROR | NO_DATA | OFF_IMAGE))
    truth = result.truth
    galaxies = ~truth["IS_STAR"]
    order = [int(np.argmin(np.hypot(detections["RA"] - r, detections["DEC"] - d)))
             for r, d in zip(truth["RA"][galaxies], truth["DEC"][galaxies])]
    e_true = truth["E1_SHEARED"][galaxies] + 1j * truth["E2_SHEARED"][galaxies]
    e_measured = table["G1"][order] + 1j * table["G2"][order]
    assert np.max(np.abs(e_measured - e_true)) < 0.1


# --- catalogues --------------------------------------------------------------------------------

def test_catalogue_from_pixels_fits_file_and_table(field, bank, tmp_path):
    """X/Y (0-based, first exposure), X_IMAGE/Y_IMAGE (1-based) and RA/DEC give the same
    positions; a catalogue can be a FITS file; negative (Euclid-style) ids are fine."""
    result, exposures, _, catalogue = field
    truth = result.truth
    from_pixels = read_catalogue(truth["OBJECT_ID", "X", "Y"], wcs=exposures[0].wcs)
    np.testing.assert_allclose(from_pixels["ra"], truth["RA"], atol=1e-9)
    np.testing.assert_allclose(from_pixels["dec"], truth["DEC"], atol=1e-9)
    sextractor = Table({"NUMBER": truth["OBJECT_ID"], "X_IMAGE": truth["X"][:, 0] + 1,
                        "Y_IMAGE": truth["Y"][:, 0] + 1})
    np.testing.assert_allclose(read_catalogue(sextractor, wcs=exposures[0].wcs)["ra"],
                               truth["RA"], atol=1e-9)
    path = tmp_path / "catalogue.fits"
    negative = catalogue.copy()
    negative["OBJECT_ID"] = -negative["OBJECT_ID"] * 10**12
    negative.write(path)
    a = measure(field, bank)
    b = measure(field, bank, catalogue=str(path))
    np.testing.assert_array_equal(b["OBJECT_ID"], negative["OBJECT_ID"])
    assert np.all(np.isfinite(b["G1"]))
    c = measure(field, bank, catalogue=truth["OBJECT_ID", "X", "Y"])
    # Positions equal to 1e-9 deg; the optimiser's end point moves well within the errors.
    np.testing.assert_allclose(c["G1"], a["G1"], atol=0.2 * np.sqrt(np.nanmedian(a["E1_VAR"])))
    with pytest.raises(InvalidArgumentError, match="no WCS"):
        read_catalogue(truth["OBJECT_ID", "X", "Y"])
    with pytest.raises(InvalidArgumentError, match="RA/DEC"):
        read_catalogue(Table({"OBJECT_ID": [1]}))
    with pytest.raises(InvalidArgumentError, match="OBJECT_ID"):
        read_catalogue(Table({"RA": [1.0], "DEC": [1.0]}))
    with pytest.raises(InvalidArgumentError, match="integers"):
        read_catalogue(Table({"OBJECT_ID": [1.5], "RA": [1.0], "DEC": [1.0]}))
    with pytest.raises(InvalidArgumentError, match="cannot be read"):
        read_catalogue(str(tmp_path / "missing.fits"))


def test_friends_of_friends_on_the_sphere():
    """Chords on the sphere: pairs across RA = 0 and near the pole link at the right
    distance, chains link transitively, far objects and NaN positions stay alone."""
    arcsec = 1 / 3600
    ra = np.array([359.9999, 0.0001, 10.0, 10.0 + 0.9 * arcsec, 10.0 + 1.8 * arcsec, 45.0,
                   225.0, np.nan, 50.0])
    dec = np.array([0.0, 0.0, 20.0, 20.0, 20.0, 89.99999, 89.99999, 0.0, -30.0])
    # 0.0002 deg apart across RA = 0 is 0.72": linked; the chain 2-3-4 in RA at dec 20
    # is 0.85" per step: linked; the two points across the pole are 0.072" apart.
    labels = friends_of_friends(ra, dec, r_friend=1.0)
    assert labels[0] == labels[1]
    assert labels[2] == labels[3] == labels[4]
    assert labels[5] == labels[6]
    assert len(set(labels[[0, 2, 5, 7, 8]])) == 5
    assert list(labels[:3]) == [0, 0, 1]  # numbered by first member
    np.testing.assert_array_equal(friends_of_friends(ra, dec, 0.0), np.arange(9))
    assert len(friends_of_friends([], [], 1.0)) == 0
    # Against brute force on a random field.
    rng = np.random.default_rng(1)
    ra, dec = 150 + rng.uniform(0, 20 * arcsec, 300), 2 + rng.uniform(0, 20 * arcsec, 300)
    labels = friends_of_friends(ra, dec, 1.0)
    d = np.hypot((ra[:, None] - ra[None]) * np.cos(np.radians(2)), dec[:, None] - dec[None]) * 3600
    close = (d < 1.0) & ~np.eye(300, dtype=bool)
    i, j = np.nonzero(close)
    assert np.all(labels[i] == labels[j])
    for g in np.unique(labels):  # each group is connected
        members = np.flatnonzero(labels == g)
        reached = {members[0]}
        frontier = [members[0]]
        while frontier:
            k = frontier.pop()
            for m in np.flatnonzero(close[k]):
                if m not in reached:
                    reached.add(m)
                    frontier.append(m)
        assert reached == set(members)


# --- output, parallel runs, checkpoints -------------------------------------------------------

def test_results_identical_for_one_and_two_workers(field, bank):
    config = short_chains()
    one = measure(field, bank, config=config, workers=1)
    two = measure(field, bank, config=config, workers=2)
    assert_tables_identical(one, two)
    assert np.all(np.isfinite(one["ACCEPTANCE"]))
    # The seed matters, and the caller's configuration is left as it was.
    config.seed = 1
    other = measure(field, bank, config=config, workers=2)
    assert not np.array_equal(one["G1"], other["G1"])
    assert config.keep_chain is False


def test_resume_from_a_checkpoint(field, bank, tmp_path):
    path = tmp_path / "run.ckpt"
    full = measure(field, bank, checkpoint=path)
    lines = path.read_text().splitlines()
    assert len(lines) == 1 + len(full)  # header + one line per group (all isolated)
    # An interrupted run: two groups done, and a torn last line.
    path.write_text("\n".join(lines[:3]) + "\n" + lines[3][: len(lines[3]) // 2])
    resumed = measure(field, bank, checkpoint=path, workers=2)
    assert_tables_identical(full, resumed)
    records = [json.loads(line) for line in path.read_text().splitlines()[1:]]
    tasks = [r["task"] for r in records]
    assert sorted(tasks) == list(range(len(full)))
    # A finished checkpoint measures nothing more, and a different run refuses it.
    assert_tables_identical(full, measure(field, bank, checkpoint=path))
    other = fast()
    other.seed = 3
    with pytest.raises(InvalidArgumentError, match="checkpoint"):
        measure(field, bank, config=other, checkpoint=path)


def test_output_fits_hdf5_and_chains(field, bank, tmp_path):
    table, chains = measure(field, bank, config=short_chains(300, 40), return_chains=True)
    assert len(chains) == 40 * len(table)
    sampled = (table["FIT_FLAGS"] & MEASUREMENT_FLAGS["SAMPLER_FAILED"]) == 0
    assert sampled.sum() >= len(table) - 2
    for object_id, g1, ok in zip(table["OBJECT_ID"], table["G1"], sampled):
        samples = chains[chains["OBJECT_ID"] == object_id]
        assert list(samples["STEP"]) == list(range(40))
        if ok:  # the estimate is the chain mean (a failed chain falls back to the MAP)
            assert np.mean(samples["E1"]) == pytest.approx(g1, abs=1e-12)
    header = table.meta
    flags = json.loads(header["FLAGS"])
    assert flags["OFF_IMAGE"] == OFF_IMAGE and flags["NO_DATA"] == NO_DATA
    config = json.loads(header["CONFIG"])
    assert config["measure"]["sampler"]["burn_in"] == 300
    assert config["pipeline"]["r_friend"] == 1.0
    write_catalogue(table, tmp_path / "shear.fits", chains=chains)
    back, back_chains = read_catalogue_file(tmp_path / "shear.fits", chains=True)
    assert_tables_identical(table, back)
    np.testing.assert_array_equal(back_chains["E1"], chains["E1"])
    assert json.loads(fits.getheader(tmp_path / "shear.fits", 1)["FLAGS"]) == flags
    # Chains survive a checkpoint: a resumed run returns them unchanged.
    checkpoint = tmp_path / "chains.ckpt"
    first = measure(field, bank, config=short_chains(300, 40), return_chains=True,
                    checkpoint=checkpoint)
    lines = checkpoint.read_text().splitlines()
    checkpoint.write_text("\n".join(lines[:4]) + "\n")
    resumed = measure(field, bank, config=short_chains(300, 40), return_chains=True,
                      checkpoint=checkpoint, workers=2)
    for a, b in zip(first, resumed):
        assert_tables_identical(a, b)
    assert_tables_identical(first[1], chains)
    pytest.importorskip("h5py")
    write_catalogue(table, tmp_path / "shear.h5", chains=chains)
    back, back_chains = read_catalogue_file(tmp_path / "shear.h5", chains=True)
    assert_tables_identical(table, back)
    assert back.meta["CONFIG"] == header["CONFIG"]
    np.testing.assert_array_equal(back_chains["RE"], chains["RE"])


# --- bad inputs: a clear error or a flagged row, never a crash, hang or unflagged NaN ----------

def with_image(exposure, image, **changes):
    values = dict(image=image, wcs=exposure.wcs, zero_point=exposure.zero_point,
                  gain=exposure.gain, exposure_time=exposure.exposure_time, bias=exposure.bias,
                  weight=exposure.weight, mask=exposure.mask, name=exposure.name)
    values.update(changes)
    return ExposureInput(**values)


def first_object_pixel(field, k=0):
    """(x, y) of object k in each exposure."""
    result, exposures, _, _ = field
    truth = result.truth
    return [tuple(float(v) for v in e.wcs.world_to_pixel_values(truth["RA"][k], truth["DEC"][k]))
            for e in exposures]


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


def test_empty_and_duplicate_catalogues(field, bank, tmp_path):
    empty = Table({"OBJECT_ID": np.zeros(0, dtype=int), "RA": np.zeros(0), "DEC": np.zeros(0)})
    table = measure(field, bank, catalogue=empty)
    assert len(table) == 0 and table.colnames == [c[0] for c in COLUMNS]
    write_catalogue(table, tmp_path / "empty.fits")
    assert len(read_catalogue_file(tmp_path / "empty.fits")) == 0
    duplicated = field[3].copy()
    duplicated["OBJECT_ID"][1] = duplicated["OBJECT_ID"][0]
    with pytest.raises(InvalidArgumentError, match="unique"):
        measure(field, bank, catalogue=duplicated)


def psf_variant(psfs, image, **kwargs):
    return PSFInput(image=image, oversampling=psfs[0].oversampling, name="test.psf", **kwargs)


def test_bad_psfs_give_clear_errors(field):
    psfs = field[2]
    image = psfs[0].image
    with pytest.warns(PSFNormalisationWarning, match="test.psf"):
        unnormalised = psf_variant(psfs, 3.0 * image)
    np.testing.assert_allclose(unnormalised.image, image, rtol=1e-12)
    with pytest.raises(InvalidArgumentError, match="test.psf.*centroid"):
        psf_variant(psfs, np.roll(image, 6, axis=1))
    with pytest.raises(InvalidArgumentError, match="test.psf.*even size"):
        psf_variant(psfs, image[:-1, :-1])
    nan = image.copy()
    nan[3, 3] = np.nan
    with pytest.raises(InvalidArgumentError, match="test.psf.*NaN"):
        psf_variant(psfs, nan)
    with pytest.raises(InvalidArgumentError, match="test.psf.oversampling"):
        PSFInput(image=image, oversampling=2.5, name="test.psf")
    with pytest.raises(InvalidArgumentError, match="test.psf"):
        psf_variant(psfs, np.zeros_like(image))


def test_unusual_but_valid_psfs_measure(field, bank):
    psfs = field[2]
    image = psfs[0].image
    reference = measure(field, bank)
    # Even-sized with its centre given: the same PSF, trimmed by one row and column.
    n = image.shape[0] // 2
    even = psf_variant(psfs, image[:-1, :-1], centre=(n, n))
    table = measure(field, bank, psfs=[even, even])
    np.testing.assert_allclose(table["G1"], reference["G1"], atol=2e-3)
    # A delta function: a legal (if unrealistic) PSF; the rows are finite or flagged.
    delta = np.zeros_like(image)
    delta[n, n] = 1.0
    table = measure(field, bank, psfs=[psf_variant(psfs, delta)] * 2)
    assert not np.any(table["FIT_FLAGS"] & ERROR)
    assert_no_unflagged_nan(table)
    # A callable of position gives what the image gives; one that fails flags its rows.
    calls = []

    def psf_at(x, y):
        calls.append((x, y))
        return 2.0 * image  # normalised silently

    table = measure(field, bank, psfs=[PSFInput(function=psf_at)] * 2)
    assert len(calls) == 2 * len(table)
    np.testing.assert_allclose(table["G1"], reference["G1"], atol=1e-9)

    def broken(x, y):
        raise RuntimeError("no PSF here")

    table = measure(field, bank, psfs=[PSFInput(function=broken)] * 2)
    assert np.all(table["FIT_FLAGS"] & ERROR) and len(table) == len(reference)


def test_big_endian_and_fortran_ordered_arrays_give_identical_results(field, bank):
    _, exposures, psfs, _ = field
    reference = measure(field, bank, config=short_chains(150, 30))
    odd = [with_image(e, np.asfortranarray(e.image.astype(">f8")),
                      mask=np.asfortranarray(np.zeros(e.image.shape, dtype=">i2")))
           for e in exposures]
    odd_psfs = [PSFInput(image=np.asfortranarray(p.image.astype(">f8")),
                         oversampling=p.oversampling) for p in psfs]
    np.testing.assert_array_equal(odd_psfs[0].image, psfs[0].image)
    assert odd[0].image.flags.c_contiguous and odd[0].image.dtype.isnative
    table = measure(field, bank, exposures=odd, psfs=odd_psfs, config=short_chains(150, 30))
    assert_tables_identical(reference, table)


def test_exposures_that_disagree_in_size(field, bank):
    _, exposures, _, catalogue = field
    e = exposures[0]
    with pytest.raises(InvalidArgumentError, match="weight: shape"):
        with_image(e, e.image, weight=np.ones((10, 10)))
    with pytest.raises(InvalidArgumentError, match="mask: shape"):
        with_image(e, e.image, mask=np.ones((10, 10)))
    with pytest.raises(InvalidArgumentError, match="segmentation"):
        with_image(e, e.image, segmentation=np.ones((3, 3), dtype=int))
    # A second exposure covering only part of the field: rows for all objects, the ones
    # it misses flagged PARTIAL_COVERAGE and measured on the first exposure alone.
    second = exposures[1]
    half = second.image.shape[1] // 2
    cropped = with_image(second, second.image[:, :half].copy(), wcs=second.wcs)
    table = measure(field, bank, exposures=[e, cropped])
    x, _ = second.wcs.world_to_pixel_values(catalogue["RA"], catalogue["DEC"])
    outside = x > half + 40
    assert outside.any() and (~outside).any()
    partial = (table["FIT_FLAGS"] & PIPELINE_FLAGS["PARTIAL_COVERAGE"]) != 0
    assert np.all(partial[outside]) and np.all(table["NEXP"][outside] == 1)
    assert not np.any(table["FIT_FLAGS"] & ERROR)
    assert_no_unflagged_nan(table)


def test_inconsistent_exposure_inputs_name_the_input(field, tmp_path):
    result, exposures, _, _ = field
    e = exposures[0]
    with pytest.raises(InvalidArgumentError, match="flat.fits.wcs: no celestial"):
        with_image(e, e.image, wcs=WCS(naxis=2), name="flat.fits")  # identity: no sky
    for cd, message in (([[1e-5, 1e-5], [1e-5, 1e-5]], "degenerate"),
                        ([[0.0, 0.0], [0.0, 0.0]], "cannot map")):
        degenerate = WCS(naxis=2)
        degenerate.wcs.ctype = ["RA---TAN", "DEC--TAN"]
        degenerate.wcs.crval = [150.0, 2.0]
        degenerate.wcs.cd = cd
        with pytest.raises(InvalidArgumentError, match=f"flat.fits.wcs: {message}"):
            with_image(e, e.image, wcs=degenerate, name="flat.fits")
    with pytest.raises(InvalidArgumentError, match="wcs: has no"):
        with_image(e, e.image, wcs=object())
    header = fits.getheader(result.exposures[0].image)
    for key in ("ZP", "MAGZP"):
        del header[key]
    path = tmp_path / "nozp.fits"
    fits.writeto(path, e.image, header)
    with pytest.raises(InvalidArgumentError, match="nozp.fits: zero point"):
        load_exposure(path)
    assert load_exposure(path, zero_point=24.0).zero_point == 24.0
    psf_header = fits.getheader(result.psfs[0])
    psf_header["OVERSAMP"] = 2.5
    psf_path = tmp_path / "psf.fits"
    fits.writeto(psf_path, fits.getdata(result.psfs[0]), psf_header)
    with pytest.raises(InvalidArgumentError, match="psf.fits: PSF oversampling"):
        load_psf(psf_path)
    assert load_psf(psf_path, oversampling=3).oversampling == 3
    with pytest.raises(InvalidArgumentError, match="cannot be read as FITS"):
        load_exposure(tmp_path / "missing.fits")


def test_large_groups_are_capped_and_flagged(field, bank):
    """A chain of 6 objects 0.6" apart with max_group_size 3: each measured alone, flagged,
    promptly."""
    _, exposures, _, _ = field
    ny, nx = exposures[0].image.shape
    corner = nx / 3  # where four cells of the 3 x 3 grid meet: empty sky
    catalogue = Table({"OBJECT_ID": np.arange(1, 7), "X": corner - 15 + 6.0 * np.arange(6),
                       "Y": np.full(6, corner)})
    table = measure_catalogue(exposures, field[2], catalogue, measure_config=fast(),
                              config=PipelineConfig(max_group_size=3), bank=bank,
                              progress=False)
    assert np.all(table["GROUP_SIZE"] == 6) and len(set(table["GROUP_ID"])) == 1
    assert np.all(table["FIT_FLAGS"] & PIPELINE_FLAGS["GROUP_TOO_LARGE"])
    assert not np.any(table["FIT_FLAGS"] & ERROR)


# --- command line ------------------------------------------------------------------------------

def test_cli_measure(field, tmp_path, capsys):
    result = field[0]
    images = [a for f in result.exposures for a in ("--image", str(f.image))]
    output = tmp_path / "shear.fits"
    status = main(["measure", *images, "--psf", str(result.psfs[0]), "--catalog",
                   str(result.truth_path), "--output", str(output), "--fast", "--no-progress",
                   "--seed", "4"])
    assert status == 0
    assert capsys.readouterr().out.strip() == str(output)
    table = read_catalogue_file(output)
    assert len(table) == len(result.truth)
    assert not np.any(table["FIT_FLAGS"] & ERROR)
    # Detection instead of a catalogue, chains, two workers, HDF5 when h5py is there.
    detections = tmp_path / "detections.fits"
    output = tmp_path / "shear2.fits"
    status = main(["measure", *images, "--psf", str(result.psfs[0]), "--psf",
                   str(result.psfs[0]), "--output", str(output), "--detections",
                   str(detections), "--chains", "--burn-in", "150", "--samples", "20",
                   "--workers", "2", "--no-progress", "--zero-point", "26.719"])
    assert status == 0
    table, chains = read_catalogue_file(output, chains=True)
    assert len(table) == len(Table.read(detections)) == len(result.truth)
    assert len(chains) == 20 * len(table)
    zero_point_shift = table["MAGNITUDE"] - (-2.5 * np.log10(table["FLUX"]) + 25.719)
    np.testing.assert_allclose(zero_point_shift, 1.0, atol=1e-9)


@pytest.mark.parametrize("arguments, message", [
    (["--psf", "missing.fits"], "no such file"),
    (["--weight", "{image}"], "--weight: give one per --image"),
    (["--zero-point", "1", "2", "3"], "--zero-point"),
    (["--fast", "--chains"], "--chains"),
    (["--output", "/nonexistent/dir/out.fits"], "does not exist"),
    (["--r-friend", "-1"], "r_friend"),
    (["--detect-threshold", "0"], "threshold"),
    (["--burn-in", "-5"], "measurement settings"),
    (["--noise", "weight"], "needs --weight or --rms"),
    (["--oversampling", "3", "3"], "one per --psf"),
])
def test_cli_measure_rejects_unusable_arguments(field, tmp_path, capsys, arguments, message):
    result = field[0]
    image = str(result.exposures[0].image)
    base = {"--image": [image, str(result.exposures[1].image)],
            "--psf": [str(result.psfs[0])], "--output": [str(tmp_path / "out.fits")]}
    given = [a.format(image=image) for a in arguments]
    argv = ["measure"]
    for option, values in base.items():
        if option not in given:
            for value in values:
                argv += [option, value]
    status = main(argv + given + ["--no-progress"])
    assert status == 2
    assert message in capsys.readouterr().err
