"""The simulator: noise model, clones, fluxes, WCS, determinism, PSF files, shear law, CLI.

Small patches throughout (a few objects, one or two exposures), so that the module runs in
seconds; the statistical tests use enough pixels that their tolerances are a few sigma.
"""

import math

import numpy as np
import pytest
from astropy.io import fits
from astropy.table import Table
from astropy.wcs import WCS

from lensmc.cli import main
from lensmc.errors import InvalidArgumentError
from lensmc.simulation import (
    PopulationConfig,
    SimulationConfig,
    adaptive_ellipticity,
    background_variance_adu,
    diffraction_psf,
    draw_sources,
    flux_to_magnitude,
    rotate_ellipticity,
    shear_ellipticity,
    sheared_size,
    simulate_field,
)


def small_config(**layout):
    """A grid patch of 6 galaxies and 2 stars, 2 dithered exposures, 4 clones."""
    config = SimulationConfig()
    config.layout.n_galaxies = 6
    config.layout.n_stars = 2
    config.instrument.n_exposures = 2
    config.instrument.dither = "subpixel"
    for key, value in layout.items():
        setattr(config.layout, key, value)
    return config


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    return simulate_field(small_config(), tmp_path_factory.mktemp("small"), seed=7)


def background_subtracted_electrons(path):
    """An exposure in e- above bias and sky, as downstream code computes it from the keys."""
    with fits.open(path) as hdul:
        header = hdul[0].header
        adu = hdul[0].data.astype(np.float64)
    return (adu - header["BIAS"] - header["SKY"]) * header["GAIN"], header


def test_empty_field_noise_matches_model(tmp_path):
    """Mean and variance of empty exposures (ADU) are the noise model's: bias + (sky + dark)
    tau over G, and ((sky + dark) tau + read noise^2) / G^2 + 1/12 for the rounding."""
    config = SimulationConfig()
    config.layout.kind = "random"
    config.layout.n_galaxies = 0
    config.layout.n_stars = 0
    config.layout.image_size = 1024
    config.shear.n_clones = 1
    result = simulate_field(config, tmp_path, seed=3)
    inst = config.instrument
    pixels = np.concatenate([fits.getdata(f.image).ravel() for f in result.exposures])
    assert fits.getdata(result.exposures[0].image).dtype.kind == "i"
    expected_mean = (inst.bias + (inst.sky_rate + inst.dark_rate) * inst.exposure_time) / inst.gain
    expected_variance = (((inst.sky_rate + inst.dark_rate) * inst.exposure_time
                          + inst.read_noise**2) / inst.gain**2 + 1.0 / 12.0)
    assert background_variance_adu(inst) == pytest.approx(expected_variance, rel=1e-14)
    n = pixels.size
    assert pixels.mean() == pytest.approx(expected_mean, abs=5 * math.sqrt(expected_variance / n))
    # 5 sigma of the sample variance is 0.05 ADU^2: the 1/12 of digitisation is resolved.
    assert pixels.var() == pytest.approx(expected_variance,
                                         abs=5 * expected_variance * math.sqrt(2.0 / n))
    header = fits.getheader(result.exposures[0].image)
    assert header["BIAS"] == pytest.approx(inst.bias / inst.gain)
    assert header["SKY"] == pytest.approx((inst.sky_rate + inst.dark_rate) * inst.exposure_time
                                          / inst.gain)
    weight = fits.getdata(result.exposures[0].weight)
    assert weight.shape == (1024, 1024)
    assert np.allclose(weight, 1.0 / expected_variance, rtol=1e-6)


def test_clones_cancel_the_mean_intrinsic_ellipticity_exactly(small_run):
    """Over each object's four clones the intrinsic ellipticities add up to exactly zero,
    and the clones agree in everything but orientation."""
    truth = small_run.truth
    assert sorted(set(truth["CLONE_ID"])) == [0, 1, 2, 3]
    for source in set(truth["SOURCE_ID"]):
        rows = truth[truth["SOURCE_ID"] == source]
        assert len(rows) == 4
        assert math.fsum(rows["E1_INTRINSIC"]) == 0.0
        assert math.fsum(rows["E2_INTRINSIC"]) == 0.0
        modulus = np.hypot(rows["E1_INTRINSIC"], rows["E2_INTRINSIC"])
        assert np.all(modulus == modulus[0])
        for name in ("RA", "DEC", "X", "Y", "MAG", "FLUX", "RE_INTRINSIC", "BULGE_FRAC",
                     "IS_STAR", "G1", "G2"):
            assert np.all(rows[name] == rows[name][0]), name
    assert len(set(truth["OBJECT_ID"])) == len(truth) and truth["OBJECT_ID"].min() == 1


def test_two_clones_are_opposite_ellipticities():
    e = np.array([0.3 - 0.1j, -0.05 + 0.6j])
    assert np.array_equal(rotate_ellipticity(e, 1, 2), -e)
    assert np.array_equal(rotate_ellipticity(e, 1, 4), 1j * e)


def test_truth_records_the_shear_applied(small_run):
    truth = small_run.truth
    galaxy = ~truth["IS_STAR"]
    g = complex(truth["G1"][0], truth["G2"][0])
    assert abs(g) == pytest.approx(0.02, rel=1e-12)
    e_int = truth["E1_INTRINSIC"] + 1j * truth["E2_INTRINSIC"]
    e_obs = truth["E1_SHEARED"] + 1j * truth["E2_SHEARED"]
    assert np.allclose(e_obs[galaxy], shear_ellipticity(e_int[galaxy], g), rtol=0, atol=1e-15)
    assert np.all(e_obs[~galaxy] == 0) and np.all(truth["RE"][~galaxy] == 0)
    assert np.allclose(truth["RE"][galaxy],
                       sheared_size(truth["RE_INTRINSIC"][galaxy], e_int[galaxy], e_obs[galaxy]))
    assert np.allclose(truth["MAG"], flux_to_magnitude(truth["FLUX"], 25.719), atol=1e-12)
    assert np.all(truth["STAMP_SIZE"][galaxy] >= 18 * truth["RE"][galaxy] / 0.1)


def test_bright_isolated_galaxy_flux_matches_truth(tmp_path):
    """Summed over the image, (ADU - BIAS - SKY) x GAIN / EXPTIME is the catalogue flux."""
    config = SimulationConfig()
    config.layout.kind = "random"
    config.layout.n_galaxies = 1
    config.layout.n_stars = 0
    config.layout.image_size = 128
    config.layout.border = 5.0  # the 64-pixel stamp lies inside the image
    config.population.galaxy_magnitudes = (17.0, 17.0)
    config.population.size_reference_magnitude = 17.0  # r_e = 0.3": a 64-pixel stamp
    config.population.size_scatter = 0.0
    config.shear.n_clones = 1
    result = simulate_field(config, tmp_path, seed=11)
    flux = result.truth["FLUX"][0]
    assert result.truth["STAMP_SIZE"][0] == 64
    for files in result.exposures:
        electrons, header = background_subtracted_electrons(files.image)
        measured = electrons.sum() / header["EXPTIME"]
        # Noise: sky, dark and read noise over 128^2 pixels plus the galaxy's own Poisson
        # noise, about 1e-3 of the flux; the tolerance is 5 sigma.
        assert measured == pytest.approx(flux, rel=5e-3)


def test_positions_round_trip_through_each_exposure_wcs(tmp_path):
    """A bright star's centroid in every dithered exposure is where that exposure's own WCS
    puts the truth RA/Dec, and that is the truth X, Y."""
    config = SimulationConfig()
    config.layout.kind = "random"
    config.layout.n_galaxies = 0
    config.layout.n_stars = 1
    config.layout.image_size = 96
    config.layout.border = 3.0
    config.population.star_magnitudes = (16.0, 16.0)
    config.instrument.n_exposures = 3
    config.instrument.dither = "subpixel"
    config.shear.n_clones = 1
    result = simulate_field(config, tmp_path, seed=5)
    star = result.truth[0]
    dithers = []
    for files in result.exposures:
        electrons, header = background_subtracted_electrons(files.image)
        wcs = WCS(header)
        x, y = wcs.wcs_world2pix(star["RA"], star["DEC"], 0)
        assert x == pytest.approx(star["X"][files.exposure], abs=1e-8)
        assert y == pytest.approx(star["Y"][files.exposure], abs=1e-8)
        ra, dec = wcs.wcs_pix2world(x, y, 0)
        assert ra == pytest.approx(star["RA"], abs=1e-12)
        assert dec == pytest.approx(star["DEC"], abs=1e-12)
        ix, iy = int(round(float(x))), int(round(float(y)))
        box = electrons[iy - 20:iy + 21, ix - 20:ix + 21]
        yy, xx = np.mgrid[iy - 20:iy + 21, ix - 20:ix + 21]
        assert (box * xx).sum() / box.sum() == pytest.approx(float(x), abs=0.02)
        assert (box * yy).sum() / box.sum() == pytest.approx(float(y), abs=0.02)
        dithers.append((header["DITHX"], header["DITHY"]))
    assert dithers[0] == (0.0, 0.0) and len(set(dithers)) == 3
    assert np.allclose(star["X"] - star["X"][0], [d[0] for d in dithers], atol=1e-9)


def test_same_seed_gives_identical_files_whatever_the_threads(tmp_path):
    config = small_config(n_galaxies=3, n_stars=1)
    config.shear.n_clones = 2
    first = simulate_field(config, tmp_path / "a", seed=21, workers=1)
    second = simulate_field(config, tmp_path / "b", seed=21, workers=3)
    other = simulate_field(config, tmp_path / "c", seed=22)
    names = sorted(p.name for p in (tmp_path / "a").iterdir())
    assert names == sorted(p.name for p in (tmp_path / "b").iterdir())
    assert len(names) == 2 * 2 * 2 + 3  # images and weights, PSF, truth, config
    for name in names:
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name
    assert not np.array_equal(fits.getdata(first.exposures[0].image),
                              fits.getdata(other.exposures[0].image))
    assert np.array_equal(first.truth["E1_SHEARED"], second.truth["E1_SHEARED"])


def test_psf_file_header_and_conventions(small_run):
    with fits.open(small_run.psfs[0]) as hdul:
        header, psf = hdul[0].header, hdul[0].data.astype(np.float64)
    assert header["OVERSAMP"] == 3
    assert header["PSFCENTR"] == "CENTRAL PIXEL"
    assert psf.shape[0] % 2 == 1 and psf.shape[0] == psf.shape[1]
    assert header["PSFCX"] == header["PSFCY"] == psf.shape[0] // 2
    assert header["PIXSCALE"] == 0.1
    assert header["PSFSCALE"] == pytest.approx(0.1 / 3)
    assert header["PIXRESP"] is False
    assert psf.sum() == pytest.approx(1.0, abs=1e-12)
    assert np.unravel_index(psf.argmax(), psf.shape) == (psf.shape[0] // 2,) * 2
    # Adaptive moments recover the isophote ellipticity the model was given.
    assert (header["MODEL_E1"], header["MODEL_E2"]) == (0.03, 0.01)
    assert header["PSF_E1"] == pytest.approx(header["MODEL_E1"], abs=1e-3)
    assert header["PSF_E2"] == pytest.approx(header["MODEL_E2"], abs=1e-3)
    assert fits.getheader(small_run.exposures[0].image)["PSFFILE"] == small_run.psfs[0].name
    assert np.allclose(small_run.truth["PSF_E1"], header["PSF_E1"])


def test_model_psf_is_symmetric_and_euclid_sized():
    """The diffraction PSF is point-symmetric about its centre, round without distortion,
    and its FWHM is near 1.03 lambda / D at 800 nm (0.14")."""
    config = SimulationConfig().psf
    psf = diffraction_psf(config, 0.0, 0.0, 0.1)
    assert np.allclose(psf.image, psf.image[::-1, ::-1], rtol=0, atol=1e-12 * psf.image.max())
    assert abs(complex(*adaptive_ellipticity(psf.image))) < 1e-3
    centre = psf.image.shape[0] // 2
    profile = psf.image[centre, centre:]
    below = np.argmax(profile < profile[0] / 2)  # first sample under half maximum
    fraction = (profile[below - 1] - profile[0] / 2) / (profile[below - 1] - profile[below])
    fwhm = 2 * (below - 1 + fraction) * 0.1 / 3
    assert 0.12 < fwhm < 0.16


def test_user_psf_file_is_used_and_validated(tmp_path):
    y, x = np.mgrid[-22:23, -22:23]
    gaussian = np.exp(-0.5 * (x**2 / 2.4**2 + y**2 / 2.0**2))
    fits.PrimaryHDU(3.0 * gaussian, header=fits.Header({"OVERSAMP": 3})).writeto(
        tmp_path / "user.fits")
    config = small_config(n_galaxies=2, n_stars=0)
    config.shear.n_clones = 1
    config.psf.file = str(tmp_path / "user.fits")
    result = simulate_field(config, tmp_path / "out", seed=1)
    with fits.open(result.psfs[0]) as hdul:
        assert hdul[0].header["PSFMODEL"] == "FILE"
        assert np.allclose(hdul[0].data, gaussian / gaussian.sum())
        assert hdul[0].header["PSF_E1"] > 0.05  # wider along x
    fits.PrimaryHDU(np.ones((44, 44))).writeto(tmp_path / "even.fits")
    config.psf.file = str(tmp_path / "even.fits")
    with pytest.raises(InvalidArgumentError, match="psf.file"):
        simulate_field(config, tmp_path / "out", seed=1)


def test_shear_composition_law():
    """e = 0 becomes g; -g undoes g; and ε_s is the ellipticity of the sheared isophotes,
    computed independently from the distortion matrices."""
    g = 0.02 * np.exp(1.3j)
    assert shear_ellipticity(0.0, g) == pytest.approx(g, abs=1e-17)
    rng = np.random.default_rng(0)
    e = 0.7 * np.sqrt(rng.random(50)) * np.exp(2j * np.pi * rng.random(50))
    assert np.allclose(shear_ellipticity(shear_ellipticity(e, g), -g), e, rtol=0, atol=1e-15)
    for gg in (g, 0.3 - 0.4j):
        sheared = shear_ellipticity(e, gg)
        re = sheared_size(0.4, e, sheared)
        for k in range(len(e)):
            expected, semi_major = sheared_isophote(e[k], gg, 0.4)
            assert sheared[k] == pytest.approx(expected, abs=1e-12)
            assert re[k] == pytest.approx(semi_major, rel=1e-12)


def sheared_isophote(e, g, re):
    """Ellipticity and semi-major axis of the isophote |S_e A_g θ| = re, where the source
    isophote |S_e θ| = re has semi-major axis re and A_g is the unit-determinant lensing
    matrix; from the singular values of S_e A_g."""
    def distortion(z):
        return np.array([[1 - z.real, -z.imag], [-z.imag, 1 + z.real]])

    source = distortion(e) / (1 - abs(e))
    lens = distortion(g) / math.sqrt(1 - abs(g) ** 2)
    _, singular, rows = np.linalg.svd(source @ lens)
    a, b = re / singular[1], re / singular[0]
    major = rows[1]  # the image direction least compressed: the major axis
    angle = math.atan2(major[1], major[0])
    return (a - b) / (a + b) * np.exp(2j * angle), a


def test_population_follows_its_documented_distributions():
    config = PopulationConfig()
    sources = draw_sources(40000, 2000, config, 25.719, np.random.default_rng(4))
    galaxy = ~sources.is_star
    mag = sources.magnitude[galaxy]
    assert mag.min() >= 20.0 and mag.max() <= 24.5
    counts, edges = np.histogram(mag, bins=9, range=(20.0, 24.5))
    slope = np.polyfit(0.5 * (edges[1:] + edges[:-1]), np.log10(counts), 1)[0]
    assert slope == pytest.approx(0.3, abs=0.02)
    near_22 = np.abs(mag - 22.0) < 0.1
    assert np.median(sources.re[galaxy][near_22]) == pytest.approx(0.3, rel=0.05)
    assert sources.re[galaxy].min() >= 0.05 and sources.re[galaxy].max() <= 1.5
    e = np.hypot(sources.e1, sources.e2)[galaxy]
    assert e.max() < 0.9 and np.std(sources.e1[galaxy]) == pytest.approx(0.25, rel=0.05)
    assert np.mean(sources.bulge_fraction[galaxy]) == pytest.approx(0.25, abs=0.01)
    stars = sources.is_star
    assert np.all(sources.re[stars] == 0) and sources.magnitude[stars].max() <= 26.0


def test_invalid_settings_name_the_field(tmp_path):
    config = SimulationConfig()
    config.shear.n_clones = 3
    with pytest.raises(InvalidArgumentError, match="shear.n_clones"):
        simulate_field(config, tmp_path, seed=0)
    with pytest.raises(InvalidArgumentError, match="seed"):
        simulate_field(SimulationConfig(), tmp_path, seed=-1)
    with pytest.raises(InvalidArgumentError, match="unknown"):
        SimulationConfig.from_dict({"layout": {"spacing": 3}})


def test_cli_simulate_and_rerun_from_config(tmp_path, capsys):
    arguments = ["simulate", "--output", str(tmp_path / "a"), "--layout", "random",
                 "--galaxies", "4", "--exposures", "1", "--clones", "2", "--seed", "9"]
    assert main(arguments) == 0
    assert capsys.readouterr().out.strip().endswith("truth.fits")
    truth = Table.read(tmp_path / "a" / "truth.fits")
    assert set(truth["CLONE_ID"]) == {0, 1} and int((~truth["IS_STAR"]).sum()) == 8
    assert main(["simulate", "--output", str(tmp_path / "b"),
                 "--config", str(tmp_path / "a" / "config.json")]) == 0
    image = "patch000_clone1_exp0.fits"
    assert (tmp_path / "a" / image).read_bytes() == (tmp_path / "b" / image).read_bytes()
    assert main(["simulate", "--output", str(tmp_path / "c"), "--shear", "1.5"]) == 2
    assert "shear.magnitude" in capsys.readouterr().err


@pytest.mark.parametrize("sersic, ratio, bulge_fraction",
                         [(1.0, 0.15, 0.0), (1.0, 0.15, 0.3), (4.0, 0.5, 0.6), (4.0, 0.5, 1.0)])
def test_galsim_renderer_matches_ours(sersic, ratio, bulge_fraction):
    """The optional GalSim renderer draws the same galaxy as ours (pure disc, bulge+disc,
    pure bulge), for the default bulge and for a de Vaucouleurs one (measured: 1.2e-4 of
    the peak at most)."""
    pytest.importorskip("galsim")
    from lensmc import TemplateBank
    from lensmc.simulation.galsim_profiles import GalSimStampRenderer
    from lensmc.simulation.scene import LensMCStampRenderer

    config = SimulationConfig()
    config.galaxy_model.bulge_sersic_index = sersic
    config.galaxy_model.bulge_size_ratio = ratio
    psf = diffraction_psf(config.psf, 0.03, 0.01, 0.1)
    bank = TemplateBank(bulge_sersic_index=sersic, bulge_size_ratio=ratio)
    jacobian = np.array([[0.1, 0.01], [-0.02, 0.098]])
    args = (64, jacobian, 0.3, -0.2, 0.25, 0.03, -0.04, bulge_fraction)
    ours = LensMCStampRenderer(bank, psf).render(*args)
    theirs = GalSimStampRenderer(psf, config.galaxy_model,
                                 bank.config.bulge_sersic_b).render(*args)
    assert theirs.sum() == pytest.approx(1.0, abs=1e-4)
    assert np.max(np.abs(ours - theirs)) < 5e-4 * ours.max()
