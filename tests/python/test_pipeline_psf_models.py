"""PSF models: resampling, the FITS grid, real PSFEx and PIFF files fitted on a simulated star
field with a known varying PSF, per-position PSFs in the measurement, and bad input."""

import pickle
import shutil
import subprocess

import numpy as np
import pytest
from astropy.io import fits

from lensmc import InvalidArgumentError
from lensmc.pipeline import PIPELINE_FLAGS, PSFInput
from lensmc.pipeline.psf_cache import ConvolverCache
from lensmc.pipeline.psf_models import (GridPSFModel, PIFFModel, PSFExModel, PSFInvalidError,
                                        load_psf_model, psf_moments, resample_psf)

galsim = pytest.importorskip("galsim")

SIZE = 600           # field side, pixels
SCALE = 0.2          # arcsec per pixel
SPACING = 30         # star grid step, pixels
OVERSAMPLING = 3


def truth_profile(x, y):
    """The known PSF at 0-based pixel (x, y): a Moffat whose size and shape vary smoothly."""
    u, v = (x - SIZE / 2) / (SIZE / 2), (y - SIZE / 2) / (SIZE / 2)
    fwhm = 0.8 * (1.0 + 0.05 * u * v)
    return galsim.Moffat(beta=3.5, fwhm=fwhm).shear(g1=0.04 * u, g2=0.03 * v)


def moments(image, scale):
    """(e1, e2, sigma) of an image with GalSim's adaptive moments (e = distortion/2-ish)."""
    shape = galsim.hsm.FindAdaptiveMom(galsim.Image(image, scale=scale)).observed_shape
    result = galsim.hsm.FindAdaptiveMom(galsim.Image(image, scale=scale))
    return shape.e1, shape.e2, result.moments_sigma * scale


def truth_image(x, y, effective):
    """The truth on the model grid: with the pixel (effective PSF) or without it."""
    profile = truth_profile(x, y)
    if effective:
        profile = galsim.Convolve(profile, galsim.Pixel(1.0 * SCALE))
    n = 25 * OVERSAMPLING
    image = profile.drawImage(nx=n, ny=n, scale=SCALE / OVERSAMPLING, method="no_pixel").array
    return image / image.sum()


# ---------------------------------------------------------------- resampling and moments


def test_resampling_matches_the_profile_sampled_directly():
    profile = galsim.Gaussian(sigma=0.9).shear(g1=0.05, g2=-0.02)
    coarse = profile.drawImage(nx=31, ny=31, scale=0.5, method="no_pixel").array
    fine = resample_psf(coarse, 0.5, OVERSAMPLING)
    assert fine.shape == (45, 45)  # the largest odd side within 15.5 pixels at 1/3
    exact = profile.drawImage(nx=45, ny=45, scale=1 / 3, method="no_pixel").array
    assert abs(fine.sum() - coarse.sum()) < 1e-6
    # Band-limited interpolation is exact for a well-sampled PSF (float32 inputs: 1e-7).
    assert np.max(np.abs(fine - exact)) < 1e-6 * exact.max()
    # A larger output than the input (zero-padded, no wrap-around).
    wide = resample_psf(coarse, 0.5, OVERSAMPLING, size=61)
    exact = profile.drawImage(nx=61, ny=61, scale=1 / 3, method="no_pixel").array
    assert np.max(np.abs(wide - exact)) < 1e-6 * exact.max()
    e1, e2, size = psf_moments(fine, OVERSAMPLING)
    t1, t2, tsize = psf_moments(exact, OVERSAMPLING)
    assert abs(e1 - t1) < 1e-5 and abs(e2 - t2) < 1e-5 and abs(size / tsize - 1) < 1e-5
    # The same sampling: unchanged.
    np.testing.assert_array_equal(resample_psf(exact, 1 / 3, 3), exact)


def test_psf_moments_of_a_sheared_gaussian():
    # A Gaussian sheared by g has ε = g exactly, and det(Q)^(1/4) = sigma.
    image = galsim.Gaussian(sigma=0.5).shear(g1=0.03, g2=0.02).drawImage(
        nx=61, ny=61, scale=1 / 3, method="no_pixel").array
    e1, e2, size = psf_moments(image, 3)
    assert abs(e1 - 0.03) < 1e-6 and abs(e2 - 0.02) < 1e-6 and abs(size - 0.5) < 1e-4


# ---------------------------------------------------------------- FITS grid


def write_grid(path, xs, ys, oversampling=OVERSAMPLING, bad=None, pixel_included=None):
    images = np.array([truth_image(x, y, effective=False) for x, y in zip(xs, ys)])
    if bad is not None:
        images[bad] = np.nan
    cube = fits.ImageHDU(images)
    cube.header["OVERSAMP"] = oversampling
    if pixel_included is not None:
        cube.header["PIXRESP"] = pixel_included
    table = fits.BinTableHDU.from_columns([fits.Column("X", "D", array=np.asarray(xs, float)),
                                           fits.Column("Y", "D", array=np.asarray(ys, float))])
    fits.HDUList([fits.PrimaryHDU(), cube, table]).writeto(path, overwrite=True)
    return path


@pytest.fixture(scope="module")
def grid_file(tmp_path_factory):
    nodes = np.linspace(0, SIZE, 7)
    xs, ys = np.meshgrid(nodes, nodes)
    return write_grid(tmp_path_factory.mktemp("grid") / "grid.fits", xs.ravel(), ys.ravel())


def test_grid_interpolates_between_its_nodes_and_is_valid_on_their_hull(grid_file):
    model = load_psf_model(grid_file)
    assert isinstance(model, GridPSFModel) and model.oversampling == 3 and model.varies
    assert model.native_oversampling == 3.0
    x, y = 150.0, 420.0  # not a node
    image = model.at(x, y)
    assert abs(image.sum() - 1) < 1e-12
    e1, e2, size = psf_moments(image, 3)
    t1, t2, tsize = psf_moments(truth_image(x, y, effective=False), 3)
    # Linear interpolation over 100-pixel cells of a smooth PSF.
    assert abs(e1 - t1) < 2e-4 and abs(e2 - t2) < 2e-4 and abs(size / tsize - 1) < 1e-3
    assert model.valid(0.0, SIZE) and not model.valid(-1.0, 10.0)
    with pytest.raises(PSFInvalidError, match="outside"):
        model.at(SIZE + 5.0, 10.0)


def test_grid_pixresp_says_whether_the_images_include_the_pixel(tmp_path):
    # The simulator's PSF files write PIXRESP = F for images without the pixel response;
    # the grid reader must then apply it, and must not apply it twice for PIXRESP = T.
    xs, ys = [0.0, SIZE, 0.0], [0.0, 0.0, SIZE]
    without = load_psf_model(write_grid(tmp_path / "f.fits", xs, ys, pixel_included=False))
    unmarked = load_psf_model(write_grid(tmp_path / "u.fits", xs, ys))
    included = load_psf_model(write_grid(tmp_path / "t.fits", xs, ys, pixel_included=True))
    assert without.pixel_response and unmarked.pixel_response
    assert not included.pixel_response


def test_position_quantum_keeps_the_psf_ellipticity_within_1e_4(grid_file):
    model = load_psf_model(grid_file)
    q = model.position_quantum()
    assert 1.0 <= q <= 64.0
    rng = np.random.default_rng(1)
    worst = 0.0
    for x, y in rng.uniform(q, SIZE - q, size=(20, 2)):
        node = np.floor(np.array([x, y]) / q + 0.5) * q
        a = psf_moments(model.at(x, y), 3)[:2]
        b = psf_moments(model.at(*node), 3)[:2]
        worst = max(worst, float(np.max(np.abs(np.subtract(a, b)))))
    assert worst < 1e-4
    # A tolerance 10 times looser gives a quantum about 10 times larger (up to the clip).
    assert model.position_quantum(1e-3) >= min(9 * q, 64.0)


def test_the_cache_shares_convolvers_within_a_quantum_and_checks_validity(grid_file):
    model = load_psf_model(grid_file)
    q = model.position_quantum()
    cache = ConvolverCache()
    a = cache.get(0, model, 32, 200.0, 200.0)
    assert cache.get(0, model, 32, 200.0 + 0.3 * q, 200.0 - 0.3 * q) is a
    assert cache.get(0, model, 32, 200.0 + 1.2 * q, 200.0) is not a
    assert cache.get(0, model, 48, 200.0, 200.0) is not a
    with pytest.raises(PSFInvalidError):
        cache.get(0, model, 32, -50.0, 200.0)
    # A fixed image: one convolver per exposure and size, whatever the position.
    fixed = PSFInput(image=truth_image(300, 300, False), oversampling=3)
    b = cache.get(1, fixed, 32, 10.0, 10.0)
    assert cache.get(1, fixed, 32, 500.0, 90.0) is b


def test_bad_grid_files(tmp_path, grid_file):
    broken = tmp_path / "broken.fits"
    broken.write_bytes(b"SIMPLE  =                    T" + b" " * 50)
    with pytest.raises(InvalidArgumentError, match="broken.fits"):
        load_psf_model(broken)
    with pytest.raises(InvalidArgumentError, match="missing.fits"):
        load_psf_model(tmp_path / "missing.fits")
    nodes = np.array([0.0, 300.0, 600.0])
    xs, ys = np.meshgrid(nodes, nodes)
    path = write_grid(tmp_path / "nan.fits", xs.ravel(), ys.ravel(), bad=4)  # the centre
    model = load_psf_model(path)
    with pytest.raises(PSFInvalidError, match="non-finite"):
        model.at(310.0, 290.0)


# ---------------------------------------------------------------- real PSFEx and PIFF files

SEX_PARAMS = ["NUMBER", "X_IMAGE", "Y_IMAGE", "XWIN_IMAGE", "YWIN_IMAGE", "FLUX_APER(1)",
              "FLUXERR_APER(1)", "FLUX_RADIUS", "ELONGATION", "FLAGS", "SNR_WIN",
              "VIGNET(31,31)"]


def star_positions():
    rng = np.random.default_rng(7)
    nodes = np.arange(SPACING, SIZE - SPACING + 1, SPACING, dtype=float)
    xs, ys = np.meshgrid(nodes, nodes)
    jitter = rng.uniform(-5, 5, size=(2,) + xs.shape)
    return (xs + jitter[0]).ravel(), (ys + jitter[1]).ravel()


def held_out_positions():
    """Positions half-way between the stars: no star there was used in any fit."""
    nodes = np.arange(1.5 * SPACING, SIZE - 1.5 * SPACING + 1, 3 * SPACING, dtype=float)
    xs, ys = np.meshgrid(nodes, nodes)
    return list(zip(xs.ravel(), ys.ravel()))


@pytest.fixture(scope="module")
def star_field(tmp_path_factory):
    """A noisy star field with the truth PSF; 0-based star positions."""
    folder = tmp_path_factory.mktemp("stars")
    image = galsim.ImageF(SIZE, SIZE, scale=SCALE)  # 1-based bounds, as FITS
    xs, ys = star_positions()
    for x, y in zip(xs, ys):
        star = truth_profile(x, y).withFlux(2e5)
        stamp = star.drawImage(nx=41, ny=41, scale=SCALE, center=galsim.PositionD(x + 1, y + 1))
        overlap = stamp.bounds & image.bounds
        image[overlap] += stamp[overlap]
    image.addNoise(galsim.GaussianNoise(galsim.BaseDeviate(3), sigma=2.0))
    path = folder / "stars.fits"
    image.write(str(path))
    return folder, path, xs, ys


def run(command, cwd):
    done = subprocess.run(command, cwd=cwd, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr[-2000:]


@pytest.fixture(scope="module")
def psfex_files(star_field):
    if shutil.which("source-extractor") is None or shutil.which("psfex") is None:
        pytest.skip("Debian's source-extractor and psfex are not installed "
                    "(scripts/install_system_deps.sh)")
    folder, image, _, _ = star_field
    (folder / "stars.param").write_text("\n".join(SEX_PARAMS) + "\n")
    (folder / "sex.cfg").write_text(
        "CATALOG_NAME stars.cat\nCATALOG_TYPE FITS_LDAC\nPARAMETERS_NAME stars.param\n"
        "DETECT_THRESH 10\nANALYSIS_THRESH 10\nDETECT_MINAREA 5\nFILTER N\n"
        "PHOT_APERTURES 12\nSATUR_LEVEL 1e12\nGAIN 0\nPIXEL_SCALE 0\nBACK_SIZE 64\n"
        "CHECKIMAGE_TYPE NONE\nVERBOSE_TYPE QUIET\nCLEAN N\n")
    run(["source-extractor", str(image), "-c", "sex.cfg"], folder)
    (folder / "psfex.cfg").write_text(
        "BASIS_TYPE PIXEL_AUTO\nPSF_SIZE 31,31\nPSFVAR_KEYS X_IMAGE,Y_IMAGE\n"
        "PSFVAR_DEGREES 2\nSAMPLE_AUTOSELECT Y\nSAMPLE_FWHMRANGE 1.0,20.0\n"
        "SAMPLE_VARIABILITY 0.5\nSAMPLE_MINSN 20\nSAMPLE_MAXELLIP 0.3\nCHECKPLOT_TYPE NONE\n"
        "CHECKIMAGE_TYPE NONE\nWRITE_XML N\nVERBOSE_TYPE QUIET\n")
    files = {}
    for sampling in (1.0, 0.5):  # native, and super-sampled every half pixel
        suffix = f".{sampling:g}.psf"
        run(["psfex", "stars.cat", "-c", "psfex.cfg", "-PSF_SAMPLING", str(sampling),
             "-PSF_SUFFIX", suffix], folder)
        files[sampling] = folder / f"stars{suffix}"
    return files


def worst_residuals(model, effective):
    de, ds = 0.0, 0.0
    for x, y in held_out_positions():
        m1, m2, ms = moments(model.at(x, y), SCALE / OVERSAMPLING)
        t1, t2, ts = moments(truth_image(x, y, effective), SCALE / OVERSAMPLING)
        de, ds = max(de, abs(m1 - t1), abs(m2 - t2)), max(ds, abs(ms / ts - 1))
    return de, ds


def test_psfex_file_from_a_real_fit_matches_the_truth_where_no_star_was(psfex_files):
    model = load_psf_model(psfex_files[1.0])
    assert isinstance(model, PSFExModel)
    assert model.native_oversampling == 1.0 and model.oversampling == 3
    assert model.pixel_response is False  # PSFEx fits the pixel-convolved PSF
    image = model.at(300.0, 300.0)
    assert image.shape == (93, 93) and abs(image.sum() - 1) < 1e-12
    de, ds = worst_residuals(model, effective=True)
    # Reached: |Δe| <= 1.1e-3, |Δσ/σ| <= 3.2e-3 at 25 held-out positions (degree-2 polynomial,
    # 359 stars of S/N ~ 1000); the tolerances leave a factor ~2.
    assert de < 2.5e-3, de
    assert ds < 6e-3, ds
    # Outside the fitted stars' box (and its 5 % margin): invalid, so flagged per object.
    assert not model.valid(-40.0, 300.0)
    with pytest.raises(PSFInvalidError):
        model.at(300.0, SIZE + 40.0)


def test_psfex_super_sampled_model_is_read_at_its_psf_samp(psfex_files):
    """PSF_SAMP 0.5: resampled from half pixels to thirds. Our reading agrees with GalSim's
    own rendering of the file (its InterpolatedImage at the sample scale) to 1e-4 in e and
    size; both differ from the truth by what PSFEx's super-sampled fit itself does (-3.5 %
    in size and about 0.91 times the ellipticity on this well-sampled field), which is why
    the accuracy test above uses PSF_SAMP 1."""
    import galsim.des

    model = load_psf_model(psfex_files[0.5])
    assert model.native_oversampling == 2.0 and model.oversampling == 3
    reference = galsim.des.DES_PSFEx(str(psfex_files[0.5]))
    for x, y in held_out_positions()[::4]:
        ours = moments(model.at(x, y), SCALE / OVERSAMPLING)
        theirs = reference.getPSF(galsim.PositionD(x + 1, y + 1)).drawImage(
            nx=75, ny=75, scale=1 / OVERSAMPLING, method="no_pixel").array
        theirs = moments(theirs, SCALE / OVERSAMPLING)
        assert abs(ours[0] - theirs[0]) < 2e-4 and abs(ours[1] - theirs[1]) < 2e-4
        assert abs(ours[2] / theirs[2] - 1) < 1e-3


def test_piff_file_from_a_real_fit_matches_the_truth_where_no_star_was(star_field):
    piff = pytest.importorskip("piff")
    folder, image, xs, ys = star_field
    keep = np.arange(len(xs)) % 3 == 0  # a third of the stars keeps the fit short
    catalogue = folder / "piff_stars.fits"
    fits.BinTableHDU.from_columns([fits.Column("x", "D", array=xs[keep] + 1.0),
                                   fits.Column("y", "D", array=ys[keep] + 1.0)]).writeto(
        catalogue, overwrite=True)
    output = folder / "stars.piff"
    piff.piffify({"input": {"image_file_name": str(image), "cat_file_name": str(catalogue),
                            "x_col": "x", "y_col": "y", "stamp_size": 25},
                  "psf": {"type": "Simple",
                          "model": {"type": "Moffat", "beta": 3.5},
                          "interp": {"type": "Polynomial", "order": 2}},
                  "output": {"file_name": str(output)}, "verbose": 0})
    model = load_psf_model(output)
    assert isinstance(model, PIFFModel) and model.pixel_response is True
    assert model.native_oversampling is None and model.oversampling == 3
    assert model.valid(300.0, 300.0) and not model.valid(300.0, -40.0)  # the stars' box
    de, ds = worst_residuals(model, effective=False)
    # Reached: |Δe| <= 1.3e-4 and |Δσ/σ| <= 4e-5 (the model family contains the truth).
    assert de < 5e-4, de
    assert ds < 5e-4, ds


# ---------------------------------------------------------------- in the measurement


def test_measurement_uses_each_groups_own_psf_and_flags_invalid_positions(tmp_path):
    """A one-exposure field of round galaxies seen through a PSF that is round on the left
    and elongated on the right: with the model, the fitted e1 of the right-hand galaxies
    does not carry the PSF's e1 that a fixed left-hand PSF leaks into them. Off the grid's
    hull, the rows are flagged PSF_INVALID and still come back."""
    from astropy.wcs import WCS

    from lensmc.measure import MeasureConfig
    from lensmc.pipeline import ExposureInput, measure_catalogue

    n = 240
    def psf_at(x, y):
        return galsim.Gaussian(fwhm=0.7).shear(g1=0.12 * x / n, g2=0.0)
    xs = np.array([40.0, 120.0, 200.0, 40.0, 120.0, 200.0])
    ys = np.array([60.0, 60.0, 60.0, 180.0, 180.0, 180.0])
    image = galsim.ImageF(n, n, scale=SCALE)
    for x, y in zip(xs, ys):
        galaxy = galsim.Exponential(half_light_radius=0.35).withFlux(4e4)
        stamp = galsim.Convolve(galaxy, psf_at(x, y)).drawImage(
            nx=48, ny=48, scale=SCALE, center=galsim.PositionD(x + 1, y + 1))
        overlap = stamp.bounds & image.bounds
        image[overlap] += stamp[overlap]
    rng = np.random.default_rng(5)
    data = image.array.astype(np.float64) + rng.normal(0, 1.0, image.array.shape)
    wcs = WCS(naxis=2)
    wcs.wcs.ctype = ["RA---TAN", "DEC--TAN"]
    wcs.wcs.crval, wcs.wcs.crpix = [150.0, 2.0], [n / 2, n / 2]
    wcs.wcs.cdelt = [-SCALE / 3600, SCALE / 3600]
    exposure = ExposureInput(image=data, wcs=wcs, zero_point=30.0,
                             weight=np.ones_like(data))
    # The grid covers x in [0, 170] only: the right-hand column is off its hull.
    nodes_x, nodes_y = np.linspace(0, 170, 4), np.linspace(0, n, 4)
    gx, gy = (a.ravel() for a in np.meshgrid(nodes_x, nodes_y))
    pre = [psf_at(x, y).drawImage(nx=61, ny=61, scale=SCALE / 3, method="no_pixel").array
           for x, y in zip(gx, gy)]
    cube = fits.ImageHDU(np.array(pre))
    cube.header["OVERSAMP"] = 3
    table = fits.BinTableHDU.from_columns([fits.Column("X", "D", array=gx),
                                           fits.Column("Y", "D", array=gy)])
    fits.HDUList([fits.PrimaryHDU(), cube, table]).writeto(tmp_path / "g.fits")
    model = load_psf_model(tmp_path / "g.fits")
    ra, dec = wcs.pixel_to_world_values(xs, ys)
    catalogue = {"id": np.arange(1, 7), "ra": np.asarray(ra), "dec": np.asarray(dec),
                 "size": np.full(6, 2.0)}
    config = MeasureConfig()
    config.map_only = True
    varying = measure_catalogue([exposure], [model], catalogue, measure_config=config,
                                progress=False)
    # The model travels to worker processes pickled, without its loaded state (rebuilt
    # there from the file's content): the same rows.
    assert "_loaded" not in pickle.loads(pickle.dumps(model)).__dict__
    parallel = measure_catalogue([exposure], [pickle.loads(pickle.dumps(model))], catalogue,
                                 measure_config=config, progress=False)
    for column in ("G1", "G2", "FIT_FLAGS", "FLUX"):
        np.testing.assert_array_equal(parallel[column], varying[column])
    fixed = measure_catalogue([exposure], [PSFInput(image=pre[0], oversampling=3)],
                              catalogue, measure_config=config, progress=False)
    flag = PIPELINE_FLAGS["PSF_INVALID"]
    assert len(varying) == 6
    off = xs > 170
    assert np.all(varying["FIT_FLAGS"][off] & flag)
    assert not np.any(varying["FIT_FLAGS"][~off] & flag)
    assert np.all(np.isnan(varying["G1"][off]))
    middle = xs == 120.0  # PSF e1 ~ 0.03 there: leaked by the fixed round PSF
    assert np.all(np.abs(varying["G1"][middle]) < 0.015), varying["G1"][middle]
    assert np.all(fixed["G1"][middle] > np.abs(varying["G1"][middle]) + 0.01)


# ---------------------------------------------------------------- the command line


def test_cli_takes_a_psf_model_file_and_rejects_an_unreadable_one(field, tmp_path, capsys):
    """A grid of one PSF image at the corners beyond the field is that image everywhere: the
    catalogue equals the one measured with the image. A damaged file: exit 2, named."""
    from lensmc.cli import main
    from lensmc.pipeline import read_catalogue_file

    result, exposures, psfs, _ = field
    ny, nx = exposures[0].image.shape
    corners = [(-50.0, -50.0), (nx + 50.0, -50.0), (-50.0, ny + 50.0), (nx + 50.0, ny + 50.0)]
    cube = fits.ImageHDU(np.array([psfs[0].image] * 4))
    cube.header["OVERSAMP"] = psfs[0].oversampling
    table = fits.BinTableHDU.from_columns(
        [fits.Column("X", "D", array=[c[0] for c in corners]),
         fits.Column("Y", "D", array=[c[1] for c in corners])])
    grid = tmp_path / "grid.fits"
    fits.HDUList([fits.PrimaryHDU(), cube, table]).writeto(grid)
    images = [a for f in result.exposures for a in ("--image", str(f.image))]
    common = ["--catalog", str(result.truth_path), "--fast", "--no-progress", "--seed", "4"]
    tables = []
    for k, psf in enumerate([str(result.psfs[0]), str(grid)]):
        output = tmp_path / f"shear{k}.fits"
        assert main(["measure", *images, "--psf", psf, "--output", str(output), *common]) == 0
        tables.append(read_catalogue_file(output))
    assert len(tables[1]) == len(tables[0]) == len(result.truth)
    np.testing.assert_array_equal(tables[1]["FIT_FLAGS"], tables[0]["FIT_FLAGS"])
    # The interpolated image differs from the image by rounding (7e-18), which moves one
    # MAP estimate here by 2e-4; the others agree to 1e-6.
    difference = np.abs(np.asarray(tables[1]["G1"]) - np.asarray(tables[0]["G1"]))
    assert np.max(difference) < 1e-3 and np.sum(difference > 1e-6) <= 1
    capsys.readouterr()
    damaged = tmp_path / "damaged.psf"
    damaged.write_bytes(grid.read_bytes()[:4000])
    status = main(["measure", *images, "--psf", str(damaged), "--output",
                   str(tmp_path / "x.fits"), *common])
    assert status == 2 and "damaged.psf" in capsys.readouterr().err
