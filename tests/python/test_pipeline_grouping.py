"""Friends-of-friends groups on the sphere (:mod:`lensmc.pipeline.grouping`).
"""

import numpy as np

from lensmc.pipeline import friends_of_friends


def test_friends_of_friends_on_the_sphere():
    """Chords on the sphere: pairs across RA = 0 and near the pole link at the right
    distance, chains link transitively, far objects and NaN positions stay alone."""
    arcsec = 1 / 3600
    ra = np.array([359.9999, 0.0001, 10.0, 10.0 + 0.9 * arcsec, 10.0 + 1.8 * arcsec, 45.0,
                   225.0, np.nan, 50.0])
    dec = np.array([0.0, 0.0, 20.0, 20.0, 20.0, 89.99999, 89.99999, 0.0, -30.0])
    # 0.0002 deg apart across RA = 0 is 0.72": linked; the chain 2-3-4 in RA at dec 20
    # is 0.85" per step: linked; the two points across the pole are 0.072" apart.
    labels = friends_of_friends(ra, dec, r_friend=1.0)
    assert labels[0] == labels[1]
    assert labels[2] == labels[3] == labels[4]
    assert labels[5] == labels[6]
    assert len(set(labels[[0, 2, 5, 7, 8]])) == 5
    assert list(labels[:3]) == [0, 0, 1]  # numbered by first member
    np.testing.assert_array_equal(friends_of_friends(ra, dec, 0.0), np.arange(9))
    assert len(friends_of_friends([], [], 1.0)) == 0
    # Against brute force on a random field.
    rng = np.random.default_rng(1)
    ra, dec = 150 + rng.uniform(0, 20 * arcsec, 300), 2 + rng.uniform(0, 20 * arcsec, 300)
    labels = friends_of_friends(ra, dec, 1.0)
    d = np.hypot((ra[:, None] - ra[None]) * np.cos(np.radians(2)), dec[:, None] - dec[None]) * 3600
    close = (d < 1.0) & ~np.eye(300, dtype=bool)
    i, j = np.nonzero(close)
    assert np.all(labels[i] == labels[j])
    for g in np.unique(labels):  # each group is connected
        members = np.flatnonzero(labels == g)
        reached = {members[0]}
        frontier = [members[0]]
        while frontier:
            k = frontier.pop()
            for m in np.flatnonzero(close[k]):
                if m not in reached:
                    reached.add(m)
                    frontier.append(m)
        assert reached == set(members)
