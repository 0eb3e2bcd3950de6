"""Friend-of-friend grouping of detections (paper Sect. 2.4): objects closer than r_friend,
directly or through a chain of such neighbours, are measured jointly."""

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .local_wcs import tangent_plane

__all__ = ["friends_of_friends"]


def friends_of_friends(ra, dec, r_friend=1.0):
    """Group labels 0..n_groups-1, numbered in order of each group's first member.

    Parameters
    ----------
    ra, dec : array_like
        Positions in degrees.
    r_friend : float
        Linking length, arcsec; 0 makes every object its own group.
    """
    ra = np.asarray(ra, dtype=float)
    dec = np.asarray(dec, dtype=float)
    n = len(ra)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    if r_friend <= 0:
        return np.arange(n)
    # A tangent plane at the field centre is accurate enough for arcsecond linking lengths
    # over a survey tile; the k-d tree makes this O(n log n).
    centre_ra = np.degrees(np.angle(np.mean(np.exp(1j * np.radians(ra)))))
    u, v = tangent_plane(ra, dec, centre_ra, np.mean(dec))
    pairs = cKDTree(np.column_stack([u, v])).query_pairs(r_friend, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    # Renumber by first appearance so labels do not depend on scipy's internal order.
    _, first = np.unique(labels, return_index=True)
    order = np.argsort(first)
    renumber = np.empty_like(order)
    renumber[order] = np.arange(len(order))
    return renumber[labels]
