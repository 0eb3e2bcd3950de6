"""PSF models and files (:mod:`lensmc.simulation.psf_models`): the written file's header and
conventions, the diffraction model's symmetry and size, a user's PSF file.
"""

import numpy as np
import pytest
from astropy.io import fits

from lensmc.errors import InvalidArgumentError
from lensmc.simulation import (
    SimulationConfig,
    adaptive_ellipticity,
    diffraction_psf,
    simulate_field,
)
from simulation_helpers import small_config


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
