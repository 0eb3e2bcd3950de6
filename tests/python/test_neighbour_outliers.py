"""Joint fits of close pairs must not keep a member in the bulge mimic of its disc.

Found on simulated pairs (benchmarks/pull_calibration.py's pair members, 0.5-1" apart,
measured by MAP): a bright compact disc (SNR ~500, r_e 0.11") fitted jointly with a
neighbour 0.5" away ends as a large bulge-dominated model (r_e ~0.57", B/T ~0.7), the
degenerate mode that single-object fits already swap back (BULGE_MODE_SWAPPED). Its
wrong wings are taken up by the neighbour, whose ellipticity is then off by 0.25, and the
joint ln L sits ~1000 below the truth's: a wrong local optimum, not noise. The group
version of the swap (measure_stages swap_member_bulge_modes) must find the disc again.
The scene is GalSim's (the trap does not appear with our own renderer and a Gaussian PSF),
drawn as in that benchmark: truncated n = 1 disc + bulge, obscured Airy PSF, 0.1" pixels,
unit Gaussian noise.
"""

import math

import numpy as np
import pytest

import lensmc
from lensmc.measure import Exposure, measure_group

galsim = pytest.importorskip("galsim")

PIXEL = 0.1
N = 64
OVERSAMPLING = 3
#: (r_e arcsec, B/T, optimal SNR, intrinsic e, shear g) of the two members.
MEMBERS = ((0.112, 0.27, 488.0, complex(-0.115, 0.024), complex(0.011, -0.017)),
           (0.202, 0.32, 131.0, complex(-0.081, -0.184), complex(0.003, -0.020)))
SEPARATION, ANGLE = 0.50, 0.39  # arcsec, radians


def _profile(re, bt, e, g):
    bulge_re = 0.15 * re
    disc = galsim.Sersic(n=1, scale_radius=re, trunc=4.5 * re)
    bulge = galsim.Sersic(n=1, scale_radius=bulge_re / (2.0 - 0.331), trunc=4.5 * bulge_re)
    a = abs(e)
    return galsim.Add([(1 - bt) * disc, bt * bulge]).shear(g1=e.real, g2=e.imag).dilate(
        math.sqrt((1 - a) / (1 + a))).shear(g1=g.real, g2=g.imag)


@pytest.fixture(scope="module")
def pair():
    """The noiseless pair image, its convolver, the positions and the true ellipticities."""
    psf = galsim.Airy(lam=800.0, diam=1.2, obscuration=0.3, scale_unit=galsim.arcsec)
    side = OVERSAMPLING * N + 1
    image = psf.drawImage(nx=side, ny=side, scale=PIXEL / OVERSAMPLING, method="no_pixel").array
    convolver = lensmc.PSFConvolver(image / image.sum(), N, oversampling=OVERSAMPLING)
    half = 0.5 * SEPARATION * np.array([math.cos(ANGLE), math.sin(ANGLE)])
    model, positions, truth = np.zeros((N, N)), [], []
    for (re, bt, snr, e, g), offset in zip(MEMBERS, (half, -half)):
        one = galsim.ImageD(N, N, scale=PIXEL)
        galsim.Convolve(_profile(re, bt, e, g), psf).drawImage(
            one, method="auto", offset=tuple(offset / PIXEL))
        model += snr / math.sqrt(float(np.sum(one.array**2))) * one.array
        positions.append((N / 2 - 0.5 + offset[0] / PIXEL, N / 2 - 0.5 + offset[1] / PIXEL))
        truth.append((e + g) / (1 + g.conjugate() * e))
    return model, convolver, positions, truth


def _measure(pair, bank, seed, resolve_bulge_mode=True):
    model, convolver, positions, _ = pair
    noise = np.random.default_rng(seed).standard_normal((N, N))
    stamp = Exposure(model + noise, np.ones((N, N)), convolver, np.diag([PIXEL, PIXEL]),
                     positions)
    config = lensmc.MeasureConfig()
    config.map_only = True
    config.resolve_bulge_mode = resolve_bulge_mode
    return measure_group([stamp], [1, 2], bank, config)


def _errors(results, truth):
    return [abs(complex(r["e1"], r["e2"]) - t) for r, t in zip(results, truth)]


def test_the_scene_traps_a_joint_fit_without_the_bulge_check(pair, bank):
    # Guards the test itself: without the check the bright member stays a large bulge
    # and its neighbour is off (0.25 on this noise field).
    results = _measure(pair, bank, seed=1, resolve_bulge_mode=False)
    assert results[0]["bulge_fraction"] > 0.5 and results[0]["re"] > 0.3
    assert _errors(results, pair[3])[1] > 0.15


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_joint_fit_swaps_a_members_bulge_mode(pair, bank, seed):
    results = _measure(pair, bank, seed)
    bright, faint = results
    assert bright["re"] == pytest.approx(MEMBERS[0][0], rel=0.15)
    assert bright["bulge_fraction"] < 0.5
    flag = lensmc.MEASUREMENT_FLAGS["BULGE_MODE_SWAPPED"]
    assert bright["flags"] & flag and faint["flags"] & flag
    # Both ellipticities within a few sigma (sigma ~0.01 and ~0.03 here).
    assert max(_errors(results, pair[3])) < 0.08
    assert not any(r["flags"] & lensmc.MEASUREMENT_FLAGS["BAD_FIT"] for r in results)
