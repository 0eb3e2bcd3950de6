"""A small model-bias ring test (the fast version of ``benchmarks/model_bias.py``): noiseless
GalSim galaxies at 4 orientations under ±g, MAP fits. The matched model (drawn from the
bank's own settings) gives m consistent with 0; an untruncated exponential disc fitted with
the paper's model, whose 4.5 r_e cut leaves out its outer 6 % of light, is measured rounder
(m < 0), and metacal removes that bias; the "long_disc" model (disc cut at 8 r_e) nearly
removes it by itself."""

import math

import numpy as np
import pytest

import lensmc
from lensmc.metacal import MetacalConfig, MetacalStamp, metacal_fit, metacal_versions

galsim = pytest.importorskip("galsim")

# |g| = 0.02: metacal's ±δ shears compose with g, so R along g is 1 - |g|² (and 1 + |g|²
# across it); with one shear direction that is m = +|g|² = 4e-4 (benchmarks/README.md).
SCALE, N, G = 0.1, 64, 0.02
JACOBIAN = np.diag([SCALE, SCALE])


@pytest.fixture(scope="module")
def psf():
    airy = galsim.Airy(lam_over_diam=0.1375, obscuration=0.3).shear(g1=0.02, g2=-0.01)
    image = galsim.ImageD(95, 95, wcs=galsim.JacobianWCS(SCALE / 3, 0, 0, SCALE / 3))
    airy.drawImage(image, method="no_pixel")
    return image.array / image.array.sum()


def _shaped(profile, e):
    a = abs(e)
    return profile.shear(g1=e.real, g2=e.imag).dilate(math.sqrt((1 - a) / (1 + a)))


def _ring(bank, psf, galaxy, metacal=False):
    """m1 of the pooled ring (and its metacal-calibrated value)."""
    psf_profile = galsim.InterpolatedImage(
        galsim.Image(psf, wcs=galsim.JacobianWCS(SCALE / 3, 0, 0, SCALE / 3)),
        x_interpolant="lanczos11")
    conv = lensmc.PSFConvolver(psf, stamp_size=N)
    config = lensmc.MeasureConfig()
    config.map_only = True
    config.optimiser.tolerance = 1e-6
    centre = (N - 1) / 2 + 0.15
    e, e_mc, R = {}, {}, []
    for sign in (1, -1):
        e[sign], e_mc[sign] = [], []
        for k in range(4):
            image = galsim.ImageD(N, N, wcs=galsim.JacobianWCS(SCALE, 0, 0, SCALE))
            galsim.Convolve(galaxy.rotate(45 * k * galsim.degrees).shear(g1=sign * G),
                            psf_profile).drawImage(image, method="auto", offset=(0.15, 0.15))
            data = 2e4 * image.array  # weight 1: SNR ~ 1000
            weight = np.ones((N, N))
            exposure = lensmc.Exposure(data, weight, conv, JACOBIAN, [(centre, centre)])
            fit = lensmc.measure_group([exposure], [k], bank, config)[0]
            e[sign].append(fit["map"][:2])
            if metacal:
                stamp = MetacalStamp(data, weight, psf, JACOBIAN, [(centre, centre)])
                versions = metacal_versions([stamp], [k], MetacalConfig(fix_noise=False))
                result = metacal_fit(versions, [k], bank, config)[0]
                e_mc[sign].append(result.e_map)
                R.append(result.R_map)
    m = (np.mean(e[1], axis=0)[0] - np.mean(e[-1], axis=0)[0]) / (2 * G) - 1
    if not metacal:
        return m, None
    R_mean = np.mean(R, axis=0)
    g = {s: np.linalg.solve(R_mean, np.mean(e_mc[s], axis=0)) for s in (1, -1)}
    return m, (g[1][0] - g[-1][0]) / (2 * G) - 1


def _model_galaxy(bank, re):
    """The bank's own model (truncated disc + bulge, B/T 0.3) drawn by GalSim."""
    c = bank.config
    disc = galsim.Sersic(n=1, scale_radius=re, trunc=c.disc_truncation * re)
    n, rh = c.bulge_sersic_index, c.bulge_size_ratio * re
    bulge = galsim.Sersic(n=n, scale_radius=rh / c.bulge_sersic_b**n,
                          trunc=c.bulge_truncation * rh)
    return galsim.Add([0.7 * disc, 0.3 * bulge])


@pytest.mark.parametrize("preset", ["default", "long_disc"])
def test_matched_model_has_no_model_bias(preset, psf):
    bank = lensmc.TemplateBank.preset(preset)
    m, _ = _ring(bank, psf, _shaped(_model_galaxy(bank, 0.3), 0.3 * np.exp(0.7j)))
    assert abs(m) < 5e-4


def test_untruncated_disc_is_biased_low_and_metacal_removes_it(psf):
    galaxy = _shaped(galsim.Exponential(scale_radius=0.3), 0.3 * np.exp(0.7j))
    m, m_calibrated = _ring(lensmc.TemplateBank.preset("paper"), psf, galaxy, metacal=True)
    assert -1e-2 < m < -1e-3
    assert abs(m_calibrated) < 1e-3


def test_long_disc_reduces_the_untruncated_disc_bias(psf):
    galaxy = _shaped(galsim.Exponential(scale_radius=0.3), 0.3 * np.exp(0.7j))
    m_long, _ = _ring(lensmc.TemplateBank.preset("long_disc"), psf, galaxy)
    m_paper, _ = _ring(lensmc.TemplateBank.preset("paper"), psf, galaxy)
    # benchmarks/README.md: -2.2e-3 with the paper's 4.5 r_e cut, -0.1e-3 with 8 r_e.
    assert abs(m_long) < 0.3 * abs(m_paper)
