"""Simulated fields (:mod:`lensmc.simulation.field`): clones, the truth table, fluxes, positions
through each exposure's WCS, determinism, and invalid settings named in the error.
"""

import math

import numpy as np
import pytest
from astropy.io import fits
from astropy.wcs import WCS

from lensmc.errors import InvalidArgumentError
from lensmc.simulation import (
    SimulationConfig,
    flux_to_magnitude,
    shear_ellipticity,
    sheared_size,
    simulate_field,
)
from simulation_helpers import background_subtracted_electrons, small_config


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


def test_invalid_settings_name_the_field(tmp_path):
    config = SimulationConfig()
    config.shear.n_clones = 3
    with pytest.raises(InvalidArgumentError, match="shear.n_clones"):
        simulate_field(config, tmp_path, seed=0)
    with pytest.raises(InvalidArgumentError, match="seed"):
        simulate_field(SimulationConfig(), tmp_path, seed=-1)
    with pytest.raises(InvalidArgumentError, match="unknown"):
        SimulationConfig.from_dict({"layout": {"spacing": 3}})
