"""Friend-of-friend grouping against a brute-force O(n^2) reference, and its memory on dense
clumps (which once listed every pair)."""

import tracemalloc

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from lensmc.pipeline import friends_of_friends
from lensmc.pipeline import grouping

ARCSEC = np.pi / 180 / 3600


def unit_vectors(ra, dec):
    a, d = np.radians(ra), np.radians(dec)
    return np.column_stack([np.cos(d) * np.cos(a), np.cos(d) * np.sin(a), np.sin(d)])


def brute_force_groups(ra, dec, r_friend):
    """The definition, pair by pair: chord <= that of r_friend, transitively; NaN positions
    alone; labels by first appearance. Also returns the smallest relative distance of any
    pair to the linking chord, so that callers can skip ties decided by rounding."""
    n = len(ra)
    if r_friend == 0:
        return np.arange(n), np.inf
    good = np.isfinite(ra) & np.isfinite(dec)
    xyz = np.zeros((n, 3))
    xyz[good] = unit_vectors(ra[good], dec[good])
    chord = 2 * np.sin(0.5 * r_friend * ARCSEC)
    distance = np.sqrt(((xyz[:, None, :] - xyz[None, :, :]) ** 2).sum(axis=2))
    both = good[:, None] & good[None, :] & ~np.eye(n, dtype=bool)
    friends = both & (distance <= chord)
    margin = np.min(np.abs(distance[both] / chord - 1), initial=np.inf)
    labels = np.full(n, -1)
    next_label = 0
    for start in range(n):
        if labels[start] >= 0:
            continue
        labels[start] = next_label
        stack = [start]
        while stack:
            k = stack.pop()
            for m in np.flatnonzero(friends[k] & (labels < 0)):
                labels[m] = next_label
                stack.append(m)
        next_label += 1
    return labels, margin


def sky_positions(ra0, dec0, xi, eta):
    """Inverse gnomonic projection of tangent-plane offsets (arcsec) about (ra0, dec0)."""
    x, y = np.asarray(xi) * ARCSEC, np.asarray(eta) * ARCSEC
    a0, d0 = np.radians(ra0), np.radians(dec0)
    rho = np.hypot(x, y)
    c = np.arctan(rho)
    with np.errstate(invalid="ignore", divide="ignore"):
        dec = np.arcsin(np.cos(c) * np.sin(d0) + np.where(rho > 0, y * np.sin(c) * np.cos(d0)
                                                           / np.where(rho > 0, rho, 1), 0))
    ra = a0 + np.arctan2(x * np.sin(c), rho * np.cos(d0) * np.cos(c) - y * np.sin(d0) * np.sin(c))
    return np.degrees(ra) % 360.0, np.degrees(dec)


offsets = st.floats(-4.0, 4.0, allow_nan=False, allow_infinity=False)


@st.composite
def catalogues(draw):
    """Small clustered catalogues about a centre that may sit on RA = 0 or near a pole,
    with repeated positions and missing ones."""
    ra0 = draw(st.sampled_from([0.0, 359.99995, 0.00005, 123.4]) | st.floats(0, 360))
    dec0 = draw(st.sampled_from([0.0, 89.9999, -89.99995, 90.0, 45.0]) | st.floats(-90, 90))
    points = draw(st.lists(st.tuples(offsets, offsets), min_size=1, max_size=40))
    xi, eta = (np.array(v) for v in zip(*points))
    ra, dec = sky_positions(ra0, dec0, xi, eta)
    repeats = draw(st.lists(st.integers(0, len(ra) - 1), max_size=6))
    ra, dec = np.append(ra, ra[repeats]), np.append(dec, dec[repeats])
    missing = draw(st.lists(st.integers(0, len(ra) - 1), max_size=3))
    ra[missing] = np.nan
    order = draw(st.permutations(range(len(ra))))
    return ra[list(order)], dec[list(order)]


# Default chunking, and tiny limits that send every cell pair through the chunk boundaries
# and the k-d tree path.
LIMITS = [(grouping._PAIR_CHUNK, grouping._LARGE_CELL_PAIR), (7, 1), (1, 0), (3, 4)]


@pytest.mark.parametrize("chunk, large", LIMITS)
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(catalogue=catalogues(),
       r_friend=st.sampled_from([0.0, 0.4, 1.0, 2.5]) | st.floats(0.05, 3.0))
def test_friends_of_friends_matches_brute_force(chunk, large, catalogue, r_friend):
    ra, dec = catalogue
    expected, margin = brute_force_groups(ra, dec, r_friend)
    assume(margin > 1e-9)  # a pair at the linking length to rounding decides nothing
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(grouping, "_PAIR_CHUNK", chunk)
        patch.setattr(grouping, "_LARGE_CELL_PAIR", large)
        labels = friends_of_friends(ra, dec, r_friend)
    assert labels.dtype == np.int64
    np.testing.assert_array_equal(labels, expected)


def test_friends_of_friends_links_across_ra_zero_and_the_pole():
    ra = np.array([359.99999, 0.00001, 0.0, 180.0, 90.0])
    dec = np.array([0.0, 0.0, 89.99995, 89.99995, -89.99995])
    # 0.072" across RA = 0; 0.36" across the north pole; the south one is far from both.
    np.testing.assert_array_equal(friends_of_friends(ra, dec, 0.1), [0, 0, 1, 2, 3])
    np.testing.assert_array_equal(friends_of_friends(ra, dec, 0.4), [0, 0, 1, 1, 2])


def test_friends_of_friends_on_a_coincident_clump_needs_no_pair_list():
    """10^4 objects at one position and 10^4 in a 0.2" clump: one group each, in linear
    memory (a list of their 10^8 pairs would take gigabytes)."""
    rng = np.random.default_rng(5)
    n = 10_000
    ra = np.concatenate([np.full(n, 150.0), 10 + rng.uniform(0, 0.2 / 3600, n)])
    dec = np.concatenate([np.full(n, 2.0), -5 + rng.uniform(0, 0.2 / 3600, n)])
    tracemalloc.start()
    try:
        labels = friends_of_friends(ra, dec, 1.0)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    np.testing.assert_array_equal(labels, np.repeat([0, 1], n))
    assert peak < 60e6, f"peak traced memory {peak / 1e6:.0f} MB"


def test_friends_of_friends_edge_cases():
    assert friends_of_friends([], [], 1.0).tolist() == []
    np.testing.assert_array_equal(friends_of_friends([1.0, 1.0], [2.0, 2.0], 0.0), [0, 1])
    np.testing.assert_array_equal(friends_of_friends([np.nan, 1.0, 1.0], [0.0, 2.0, 2.0], 1.0),
                                  [0, 1, 1])
    np.testing.assert_array_equal(friends_of_friends([np.nan, np.inf], [0.0, 1.0], 1.0), [0, 1])
    # A linking length of a milliarcsecond over a whole hemisphere: too many cells for one
    # integer key, so the rows are sorted instead.
    np.testing.assert_array_equal(
        friends_of_friends([0.0, 90.0, 0.0, 1e-10], [0.0, 0.0, 90.0, 0.0], 1e-3), [0, 1, 2, 0])
