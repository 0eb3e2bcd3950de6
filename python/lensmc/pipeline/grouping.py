"""Friend-of-friend grouping of detections (paper Sect. 2.4): objects closer than r_friend,
directly or through a chain of such neighbours, are measured jointly.

Distances are chords between unit vectors on the sphere, so the grouping is exact anywhere
on the sky (across RA = 0 and at the poles) and for catalogues of any extent; a k-d tree
makes it O(n log n).
"""

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

__all__ = ["friends_of_friends"]

ARCSEC = np.pi / 180.0 / 3600.0


def friends_of_friends(ra, dec, r_friend=1.0):
    """Group labels 0..n_groups-1, numbered in order of each group's first member.

    Parameters
    ----------
    ra, dec : array_like
        Positions in degrees; objects with non-finite positions are groups of their own.
    r_friend : float
        Linking length, arcsec; 0 makes every object its own group.
    """
    ra = np.atleast_1d(np.asarray(ra, dtype=float))
    dec = np.atleast_1d(np.asarray(dec, dtype=float))
    n = len(ra)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    if not r_friend > 0:
        return np.arange(n, dtype=np.int64)
    good = np.flatnonzero(np.isfinite(ra) & np.isfinite(dec))
    a, d = np.radians(ra[good]), np.radians(dec[good])
    xyz = np.column_stack([np.cos(d) * np.cos(a), np.cos(d) * np.sin(a), np.sin(d)])
    chord = 2.0 * np.sin(0.5 * r_friend * ARCSEC)
    pairs = cKDTree(xyz).query_pairs(chord, output_type="ndarray") if len(good) \
        else np.zeros((0, 2), dtype=np.int64)
    pairs = good[pairs] if len(pairs) else np.zeros((0, 2), dtype=np.int64)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    # Renumber by first appearance so labels do not depend on scipy's internal order.
    _, first = np.unique(labels, return_index=True)
    order = np.argsort(first)
    renumber = np.empty_like(order)
    renumber[order] = np.arange(len(order))
    return renumber[labels].astype(np.int64)
