"""A WCS with the latitude axis first (CTYPE1 = 'DEC--TAN', CTYPE2 = 'RA---TAN') describes
the same sky as the usual order: the pipeline must give the same catalogue from it, through
the Python API, SEP detection and the command line."""

import numpy as np
import pytest
from astropy.io import fits
from astropy.wcs import WCS

from lensmc import MeasureConfig
from lensmc.cli import main
from lensmc.errors import InvalidArgumentError
from lensmc.pipeline import (PIPELINE_FLAGS, detect, load_exposure, load_psf,
                             measure_catalogue, read_catalogue_file)
from lensmc.pipeline.inputs import LatitudeFirstWCS, as_wcs
from lensmc.simulation import SimulationConfig, simulate_field

# Both headers map every pixel to the same sky position (checked below to 1e-12 deg, i.e.
# 4e-5 pixel), so the two runs differ at most by rounding: these tolerances are a thousand
# times that and far below what swapped axes do (positions wrong by degrees, |Δe| ~ 0.45).
POSITION_TOLERANCE_DEG = 1e-10
SHAPE_TOLERANCE = 1e-6
SHAPE_COLUMNS = ["G1", "G2", "RE", "G1_MAP", "G2_MAP", "RE_MAP", "FLUX", "SNR"]


def latitude_first(header):
    """The same header with the world axes swapped: CTYPE/CRVAL/CUNIT exchanged and the rows
    of the CD matrix exchanged, so that (Dec, RA) = CD' (p - CRPIX) is the same mapping."""
    wcs = WCS(header)
    cd = wcs.wcs.get_pc() * wcs.wcs.cdelt[:, None]
    swapped = WCS(naxis=2)
    swapped.wcs.ctype = [wcs.wcs.ctype[1], wcs.wcs.ctype[0]]
    swapped.wcs.cunit = [wcs.wcs.cunit[1], wcs.wcs.cunit[0]]
    swapped.wcs.crval = wcs.wcs.crval[::-1]
    swapped.wcs.crpix = wcs.wcs.crpix
    swapped.wcs.cd = cd[::-1]
    swapped.wcs.lonpole, swapped.wcs.latpole = wcs.wcs.lonpole, wcs.wcs.latpole
    out = header.copy()
    for key in wcs.to_header():
        out.remove(key, ignore_missing=True, remove_all=True)
    out.update(swapped.to_header())
    return out


def rotated(header, angle_deg=30.0):
    """A plain (RA, Dec) header whose pixel grid is rotated by `angle_deg` and slightly
    sheared, so that the test does not rest on a diagonal CD matrix."""
    wcs = WCS(header)
    cd = wcs.wcs.get_pc() * wcs.wcs.cdelt[:, None]
    a = np.radians(angle_deg)
    turn = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]) @ [[1.0, 0.03], [0, 0.98]]
    new = WCS(naxis=2)
    new.wcs.ctype, new.wcs.cunit = list(wcs.wcs.ctype), list(wcs.wcs.cunit)
    new.wcs.crval, new.wcs.crpix = wcs.wcs.crval, wcs.wcs.crpix
    new.wcs.cd = cd @ turn
    out = header.copy()
    for key in wcs.to_header():
        out.remove(key, ignore_missing=True, remove_all=True)
    out.update(new.to_header())
    return out


@pytest.fixture(scope="module")
def field(tmp_path_factory):
    """Four bright galaxies on one exposure, the image written three ways: as simulated,
    with the latitude axis first, and rotated (plain and latitude first)."""
    config = SimulationConfig()
    config.layout.kind = "grid"
    config.layout.n_galaxies = 4
    config.layout.n_stars = 0
    config.instrument.n_exposures = 1
    config.instrument.dither = "none"
    config.shear.n_clones = 1
    config.population.galaxy_magnitudes = (20.5, 21.5)
    directory = tmp_path_factory.mktemp("axis_order")
    result = simulate_field(config, directory, seed=3)
    plain = result.exposures[0].image
    data, header = fits.getdata(plain), fits.getheader(plain)
    paths = {"plain": plain}
    for name, new in (("swapped", latitude_first(header)), ("rotated", rotated(header)),
                      ("rotated_swapped", latitude_first(rotated(header)))):
        paths[name] = directory / f"{name}.fits"
        fits.writeto(paths[name], data, new)
    return result, paths


def fast():
    config = MeasureConfig()
    config.map_only = True
    return config


def test_latitude_first_wcs_is_read_in_ra_dec_order(field):
    _, paths = field
    for plain, swapped in (("plain", "swapped"), ("rotated", "rotated_swapped")):
        reference = load_exposure(paths[plain]).wcs
        wcs = load_exposure(paths[swapped]).wcs
        assert isinstance(wcs, LatitudeFirstWCS) and isinstance(reference, WCS)
        x, y = np.random.default_rng(2).uniform(-20, 150, (2, 40))
        ra, dec = wcs.pixel_to_world_values(x, y)
        ra0, dec0 = reference.pixel_to_world_values(x, y)
        np.testing.assert_allclose(ra, ra0, rtol=0, atol=1e-12)
        np.testing.assert_allclose(dec, dec0, rtol=0, atol=1e-12)
        # The header really is latitude first: astropy's own order is (Dec, RA).
        native = WCS(fits.getheader(paths[swapped])).pixel_to_world_values(x, y)
        np.testing.assert_allclose(native[0], dec0, rtol=0, atol=1e-12)
        back = wcs.world_to_pixel_values(ra0, dec0)
        np.testing.assert_allclose(back, (x, y), rtol=0, atol=1e-7)
    assert as_wcs(wcs) is wcs  # wrapping is idempotent


def assert_same_catalogue(a, b):
    np.testing.assert_array_equal(a["OBJECT_ID"], b["OBJECT_ID"])
    np.testing.assert_array_equal(a["FIT_FLAGS"], b["FIT_FLAGS"])
    assert not np.any(np.asarray(a["FIT_FLAGS"]) & PIPELINE_FLAGS["OFF_IMAGE"])
    for name in ("RA", "DEC"):
        np.testing.assert_allclose(b[name], a[name], rtol=0, atol=POSITION_TOLERANCE_DEG,
                                   err_msg=name)
    for name in SHAPE_COLUMNS:
        np.testing.assert_allclose(b[name], a[name], rtol=SHAPE_TOLERANCE,
                                   atol=SHAPE_TOLERANCE, err_msg=name)


@pytest.mark.parametrize("columns", [("OBJECT_ID", "RA", "DEC"), ("OBJECT_ID", "X", "Y")])
def test_latitude_first_header_gives_the_plain_header_catalogue(field, columns):
    """An RA/DEC catalogue (once all OFF_IMAGE) and an X/Y one (once RA and DEC swapped and
    the shapes wrong) give the plain header's fitted positions and shapes."""
    result, paths = field
    psfs = [load_psf(result.exposures[0].psf)]
    catalogue = result.truth[list(columns)]
    tables = {name: measure_catalogue([load_exposure(paths[name])], psfs, catalogue,
                                      measure_config=fast(), progress=False)
              for name in ("plain", "swapped")}
    assert_same_catalogue(tables["plain"], tables["swapped"])
    # And both are right: the fitted positions are the true ones to a tenth of a pixel.
    truth = result.truth
    np.testing.assert_allclose(tables["swapped"]["DEC"], truth["DEC"], atol=0.01 / 3600)
    np.testing.assert_allclose(tables["swapped"]["RA"], truth["RA"],
                               atol=0.01 / 3600 / np.cos(np.radians(truth["DEC"][0])))


def test_latitude_first_rotated_header_gives_the_plain_rotated_catalogue(field):
    """The same with a rotated, sheared CD matrix (positions from X/Y through each WCS)."""
    result, paths = field
    psfs = [load_psf(result.exposures[0].psf)]
    catalogue = result.truth["OBJECT_ID", "X", "Y"]
    a, b = (measure_catalogue([load_exposure(paths[name])], psfs, catalogue,
                              measure_config=fast(), progress=False)
            for name in ("rotated", "rotated_swapped"))
    assert_same_catalogue(a, b)


def test_detection_on_a_latitude_first_header_reports_ra_dec(field):
    _, paths = field
    a, b = (detect([load_exposure(paths[name])]).catalogue for name in ("plain", "swapped"))
    assert len(a) == len(b) == 4
    for name in ("X", "Y", "RA", "DEC"):
        np.testing.assert_allclose(b[name], a[name], rtol=0, atol=1e-10, err_msg=name)


def test_cli_measure_on_a_latitude_first_header(field, tmp_path):
    result, paths = field
    catalogue = tmp_path / "catalogue.fits"
    result.truth["OBJECT_ID", "RA", "DEC"].write(catalogue)
    tables = []
    for name in ("plain", "swapped"):
        output = tmp_path / f"{name}_out.fits"
        status = main(["measure", "--image", str(paths[name]), "--psf",
                       str(result.exposures[0].psf), "--catalog", str(catalogue), "--fast",
                       "--no-progress", "--output", str(output)])
        assert status == 0
        tables.append(read_catalogue_file(output))
    assert_same_catalogue(*tables)


def test_a_non_equatorial_wcs_is_refused(field, tmp_path):
    """Galactic axes are celestial, but the catalogues and the output are RA/Dec."""
    _, paths = field
    header = fits.getheader(paths["plain"])
    header["CTYPE1"], header["CTYPE2"] = "GLON-TAN", "GLAT-TAN"
    path = tmp_path / "galactic.fits"
    fits.writeto(path, fits.getdata(paths["plain"]), header)
    with pytest.raises(InvalidArgumentError, match="galactic.fits.wcs: .*not equatorial"):
        load_exposure(path)
