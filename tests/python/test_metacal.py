"""Metacalibration (lensmc.metacal): images against analytic ones, the stability flags, the
response on the matched model, and the ensemble estimator."""

import math

import numpy as np
import pytest

import lensmc
from lensmc.calibration import metacal_shear
from lensmc.errors import InvalidArgumentError
from lensmc.metacal import (MetacalConfig, MetacalStamp, StampGeometry, choose_reconvolution,
                            metacal_group, metacal_images, psf_profile, response_matrix)

galsim = pytest.importorskip("galsim")

SCALE = 0.1
JACOBIAN = np.diag([SCALE, SCALE])
N = 48


def _psf_image(profile, size=91):
    image = galsim.ImageD(size, size, wcs=galsim.JacobianWCS(SCALE / 3, 0, 0, SCALE / 3))
    profile.drawImage(image, method="no_pixel")
    return image.array / image.array.sum()


def _draw(profile, offset):
    image = galsim.ImageD(N, N, wcs=galsim.JacobianWCS(SCALE, 0, 0, SCALE))
    profile.drawImage(image, method="auto", offset=offset)
    return image.array.copy()


def test_images_equal_the_directly_drawn_sheared_and_reconvolved_gaussian():
    # Gaussian galaxy, Gaussian PSF: shear(G) ⊗ Γ ⊗ pixel is known exactly, and the
    # difference of the ±δ images (what R is made of) must match too.
    galaxy = galsim.Gaussian(sigma=0.25).shear(g1=0.2, g2=-0.1)
    psf = galsim.Gaussian(fwhm=0.25).shear(g1=0.03, g2=0.01)
    gamma = galsim.Gaussian(fwhm=0.4)
    centre = ((N - 1) / 2 + 0.2, (N - 1) / 2 - 0.3)
    offset = (0.2, -0.3)
    data = _draw(galsim.Convolve(galaxy, psf), offset)
    images = metacal_images(data, psf_profile(_psf_image(psf), 3, JACOBIAN), gamma,
                            StampGeometry(JACOBIAN, centre), delta=0.01)
    peak = data.max()
    expected = {}
    for name, (s1, s2) in (("noshear", (0, 0)), ("1p", (1, 0)), ("1m", (-1, 0)),
                           ("2p", (0, 1)), ("2m", (0, -1))):
        expected[name] = _draw(galsim.Convolve(galaxy.shear(g1=0.01 * s1, g2=0.01 * s2),
                                               gamma), offset)
        assert np.max(np.abs(images[name] - expected[name])) < 1e-4 * peak, name
    for j in "12":
        diff = images[f"{j}p"] - images[f"{j}m"]
        truth = expected[f"{j}p"] - expected[f"{j}m"]
        assert np.max(np.abs(diff - truth)) < 2e-3 * np.max(np.abs(truth))
    # A shear about the centre: the unsheared flux is conserved and stays centred.
    assert images["noshear"].sum() == pytest.approx(data.sum(), rel=1e-4)


def test_fix_noise_adds_rotated_noise_of_the_right_variance():
    psf = galsim.Gaussian(fwhm=0.2)
    gamma = galsim.Gaussian(fwhm=0.35)
    geometry = StampGeometry(JACOBIAN, ((N - 1) / 2, (N - 1) / 2))
    noise = np.random.default_rng(3).standard_normal((N, N))
    zero = np.zeros((N, N))
    images = metacal_images(zero, psf_profile(_psf_image(psf), 3, JACOBIAN), gamma, geometry,
                            noise=noise, types=("noshear", "1p"))
    plain = metacal_images(np.rot90(noise), psf_profile(_psf_image(psf), 3, JACOBIAN), gamma,
                           StampGeometry(JACOBIAN, geometry.centre), types=("noshear",))
    # Zero data: each version is exactly the processed noise, rotated back.
    np.testing.assert_allclose(images["noshear"], np.rot90(plain["noshear"], -1), atol=1e-10)
    assert 0.05 < np.std(images["noshear"]) < 1.0  # smoothed by Γ, far from zero


def test_reconvolution_of_a_euclid_like_psf_is_chosen_and_a_tiny_psf_is_refused():
    airy = galsim.Airy(lam_over_diam=0.1375, obscuration=0.3)
    choice = choose_reconvolution(_psf_image(airy), 3, SCALE, MetacalConfig())
    assert choice.ok and 0.2 < choice.fwhm < 0.45
    # A PSF much sharper than the pixel: its band reaches twice the Nyquist frequency.
    tiny = galsim.Airy(lam_over_diam=0.03)
    refused = choose_reconvolution(_psf_image(tiny), 3, SCALE, MetacalConfig())
    assert not refused.ok and "aliasing" in refused.reason
    # A reconvolution PSF not larger than the PSF: refused for its gain.
    wide = galsim.Gaussian(fwhm=0.45)
    small_gamma = choose_reconvolution(_psf_image(wide), 3, SCALE,
                                       MetacalConfig(reconvolution_fwhm=0.3))
    assert not small_gamma.ok and "gain" in small_gamma.reason


def test_bad_settings_are_refused_by_name():
    with pytest.raises(InvalidArgumentError, match="delta"):
        MetacalConfig(delta=0.5).validate()
    with pytest.raises(InvalidArgumentError, match="reconvolution_fwhm"):
        MetacalConfig(reconvolution_fwhm=-1.0).validate()


def _matched_stamp(bank, psf, e, g, offset=(0.2, -0.1), flux=1e4):
    """A stamp drawn by our own renderer at the sheared ellipticity (noiseless)."""
    convolver = lensmc.PSFConvolver(psf, stamp_size=N)
    renderer = lensmc.GalaxyRenderer(bank, convolver, jacobian=JACOBIAN)
    eps = complex(*e)
    shear = complex(*g)
    sheared = (eps + shear) / (1 + np.conj(shear) * eps)
    a, b = abs(eps), abs(sheared)
    re = 0.3 * math.sqrt((1 - a) * (1 + b) / ((1 + a) * (1 - b)))
    du, dv = offset[0] * SCALE, offset[1] * SCALE
    disc, bulge = renderer.render(e1=sheared.real, e2=sheared.imag, re=re, du=du, dv=dv)
    return flux * (0.8 * disc + 0.2 * bulge)


def test_matched_model_response_is_one_and_the_ring_shear_is_recovered(bank):
    # A ring of 4 orientations under ±g: the calibrated shear is g to 1e-3 and R is 1 to
    # 1.5e-3; a bug in the sign or size of the shear step or in R's layout fails it.
    psf = _psf_image(galsim.Airy(lam_over_diam=0.1375, obscuration=0.3).shear(g1=0.02,
                                                                              g2=-0.01))
    config = lensmc.MeasureConfig()
    config.map_only = True
    metacal = MetacalConfig(fix_noise=False)
    centre = (N // 2 + 0.2, N // 2 - 0.1)
    g = 0.01
    es, Rs = {}, {}
    for sign in (1, -1):
        es[sign], Rs[sign] = [], []
        for k in range(4):
            eps = 0.3 * np.exp(1j * (0.4 + k * np.pi / 2))
            data = _matched_stamp(bank, psf, (eps.real, eps.imag), (sign * g, 0.0))
            stamp = MetacalStamp(data, np.ones((N, N)), psf, JACOBIAN, [centre])  # SNR ~ 1000
            result = metacal_group([stamp], [k], bank, config, metacal)[0]
            assert result.ok, result.reason
            es[sign].append(result.e_map)
            Rs[sign].append(result.R_map)
    # Terms linear in g cancel between ±g: the pooled mean response is the identity, up to
    # the (1 ∓ g²) of composing GalSim's shears along and across g (1e-4 here).
    R_all = np.array(Rs[1] + Rs[-1])
    np.testing.assert_allclose(R_all.mean(axis=0), np.eye(2), atol=1.5e-3)
    shear = {sign: np.linalg.solve(R_all.mean(axis=0), np.mean(es[sign], axis=0))
             for sign in (1, -1)}
    m = (shear[1][0] - shear[-1][0]) / (2 * g) - 1
    assert abs(m) < 1e-3
    assert abs(shear[1][1] + shear[-1][1]) / 2 < 1e-5


def test_a_tiny_psf_gives_nan_responses_with_the_reason(bank):
    psf = _psf_image(galsim.Airy(lam_over_diam=0.03))
    data = np.zeros((N, N))
    data[N // 2, N // 2] = 1.0
    stamp = MetacalStamp(data, np.ones((N, N)), psf, JACOBIAN, [(N // 2, N // 2)])
    (result,) = metacal_group([stamp], [1], bank)
    assert not result.ok and "aliasing" in result.reason
    assert np.all(np.isnan(result.R)) and np.all(np.isnan(result.e))


def test_response_matrix_layout():
    versions = {"1p": (0.02, 0.001), "1m": (-0.02, -0.001), "2p": (0.003, 0.018),
                "2m": (-0.003, -0.018)}
    R = response_matrix(versions, 0.01)
    np.testing.assert_allclose(R, [[2.0, 0.3], [0.1, 1.8]])


def test_metacal_shear_inverts_the_mean_response_and_skips_nan():
    R = np.array([[[0.9, 0.0], [0.0, 0.8]], [[1.1, 0.0], [0.0, 1.2]], [[np.nan] * 2] * 2])
    e = np.array([[0.01, 0.02], [0.03, 0.0], [5.0, 5.0]])
    result = metacal_shear(e, R)
    assert result.used == 2
    np.testing.assert_allclose(result.g, [0.02 / 1.0, 0.01 / 1.0])
    with pytest.raises(InvalidArgumentError, match="R"):
        metacal_shear(e, R[:2])


def test_selection_response_of_a_cut_on_the_sheared_ellipticity():
    # Candidates with Gaussian e1 (σ = 0.2); the cut keeps e1 > 0, evaluated on each
    # version's e1 = e1 ± δ. Analytically d<e1 | e1 > t>/dt at t = 0 is 4 φ(0)² σ/σ = 2/π,
    # and the version +δ lowers the threshold by δ: R_S11 = -2/π. e2 is untouched.
    from lensmc.calibration import selection_response

    rng = np.random.default_rng(5)
    n, delta = 400_000, 0.01
    e = rng.normal(0.0, 0.2, (n, 2))
    selected = {"1p": e[:, 0] + delta > 0, "1m": e[:, 0] - delta > 0,
                "2p": e[:, 0] > 0, "2m": e[:, 0] > 0}
    R_S = selection_response(e, selected, delta)
    assert R_S[0, 0] == pytest.approx(-2 / np.pi, abs=0.02)
    assert abs(R_S[1, 0]) < 0.02 and np.all(R_S[:, 1] == 0)
    # The selected sample's mean response includes the selection term.
    keep = e[:, 0] > 0
    R = np.broadcast_to(np.eye(2), (n, 2, 2))
    corrected = metacal_shear(e[keep], R[keep], selection=R_S)
    np.testing.assert_allclose(corrected.R_mean, np.eye(2) + R_S)
    with pytest.raises(InvalidArgumentError, match="2m"):
        selection_response(e, {k: v for k, v in selected.items() if k != "2m"}, delta)
