"""Matching measured to true positions (:mod:`lensmc.calibration.matching`).
"""

import numpy as np
import pytest

from lensmc.calibration import match_catalogues
from lensmc.errors import InvalidArgumentError


def true_positions(rng, n):
    """Positions on a 5" grid with 1" random offsets: no two closer than 3", one field
    straddling RA = 0 so the wrap-around is exercised."""
    side = int(np.ceil(np.sqrt(n)))
    iy, ix = np.divmod(np.arange(n), side)
    dec = -30.0 + (iy * 5.0 + rng.uniform(-1, 1, n)) / 3600
    ra = (-0.01 + (ix * 5.0 + rng.uniform(-1, 1, n)) / 3600 / np.cos(np.radians(dec))) % 360
    return ra, dec


def offset(ra, dec, distance_arcsec, angle):
    dec_new = dec + distance_arcsec * np.sin(angle) / 3600
    ra_new = ra + distance_arcsec * np.cos(angle) / 3600 / np.cos(np.radians(dec))
    return ra_new % 360, dec_new


def test_matching_recovers_a_shuffled_jittered_catalogue():
    rng = np.random.default_rng(41)
    ra_t, dec_t = true_positions(rng, 2000)
    order = rng.permutation(2000)
    jitter = rng.uniform(0, 0.25, 2000)
    ra, dec = offset(ra_t[order], dec_t[order], jitter, rng.uniform(0, 2 * np.pi, 2000))
    # Spurious detections 1" from a true object (a far-off false positive).
    far_ra, far_dec = offset(ra_t[:50], dec_t[:50], 1.0, rng.uniform(0, 2 * np.pi, 50))
    ra, dec = np.r_[ra, far_ra], np.r_[dec, far_dec]

    match = match_catalogues(ra, dec, ra_t, dec_t)
    assert np.array_equal(match.index[:2000], order)
    assert np.allclose(match.separation[:2000], jitter, atol=1e-4)
    assert np.all(match.index[2000:] == -1) and np.all(np.isnan(match.separation[2000:]))
    assert match.matched.sum() == 2000
    assert np.array_equal(match.true_index, order)
    assert np.array_equal(match.measured_index, np.arange(2000))


def test_matching_is_one_to_one_and_nearest_first():
    ra_t, dec_t = np.array([10.0, 10.0]), np.array([0.0, 0.5 / 3600])  # 0.5" apart
    # Detections at 0.19", 0.05" and 0.22" from the first true object; the last is also
    # 0.28" from the second, the first 0.31" from it (out of reach).
    ra = np.array([10.0, 10.0, 10.0])
    dec = np.array([0.19, 0.05, 0.22]) / 3600
    match = match_catalogues(ra, dec, ra_t, dec_t)
    # The 0.05" detection takes object 0, so the 0.19" one is left unmatched and the 0.22"
    # one falls back to its second-nearest candidate.
    assert list(match.index) == [-1, 0, 1]
    assert match.separation[1] == pytest.approx(0.05, abs=1e-6)
    assert match.separation[2] == pytest.approx(0.28, abs=1e-6)
    assert len(set(match.true_index)) == len(match.true_index)
    with pytest.raises(InvalidArgumentError, match="dec"):
        match_catalogues(ra, np.r_[dec[:2], 91.0], ra_t, dec_t)
