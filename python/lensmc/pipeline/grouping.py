"""Friend-of-friend grouping of detections (paper Sect. 2.4): objects closer than r_friend,
directly or through a chain of such neighbours, are measured jointly.

Distances are chords between unit vectors on the sphere, so the grouping is exact anywhere
on the sky (across RA = 0 and at the poles) and for catalogues of any extent.

Memory and time are linear in the number of objects, whatever their clustering: the unit
vectors are binned in cubic cells whose diagonal is the linking chord, so every object in a
cell is a friend of every other one there and a cell is linked as a whole; only pairs of
neighbouring cells are then tested, in bounded chunks of point pairs (small cells) or by a
nearest-neighbour query between the two cells (large ones). No list of all object pairs is
ever built: 10^4 objects at one position are one cell and cost no pair test at all.
"""

import numpy as np
import numpy.typing as npt
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

__all__ = ["friends_of_friends", "footprint_radii", "footprint_groups"]

ARCSEC = np.pi / 180.0 / 3600.0

#: Point pairs tested at once between small neighbouring cells (bounds the working memory
#: to about 20 MB).
_PAIR_CHUNK = 1 << 17
#: Cell pairs with more point pairs than this are tested one at a time, skipped when the
#: two cells are already connected and otherwise by a nearest-neighbour query of the
#: smaller cell against a k-d tree of the larger, O(n log n) instead of O(n^2). (In a
#: dense clump most are skipped: 10^5 objects within 10" take 2 s this way, 80 s by pairs.)
_LARGE_CELL_PAIR = 1 << 8
#: Cells are shrunk by this relative margin so that rounding in the binning can never put
#: two objects farther apart than the linking chord into one cell.
_CELL_MARGIN = 1e-9


def friends_of_friends(ra, dec, r_friend=1.0):
    """Group labels 0..n_groups-1, numbered in order of each group's first member.

    Parameters
    ----------
    ra, dec : array_like
        Positions in degrees; objects with non-finite positions are groups of their own.
    r_friend : float
        Linking length, arcsec: two objects are friends when the chord between their unit
        vectors is at most that of an arc of `r_friend`. 0 makes every object its own group.

    Returns
    -------
    numpy.ndarray of int64
        One label per object.
    """
    ra = np.atleast_1d(np.asarray(ra, dtype=float))
    dec = np.atleast_1d(np.asarray(dec, dtype=float))
    n = len(ra)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    if not r_friend > 0:
        return np.arange(n, dtype=np.int64)
    good = np.isfinite(ra) & np.isfinite(dec)
    a, d = np.radians(ra[good]), np.radians(dec[good])
    xyz = np.column_stack([np.cos(d) * np.cos(a), np.cos(d) * np.sin(a), np.sin(d)])
    chord = 2.0 * np.sin(0.5 * r_friend * ARCSEC)
    labels = np.empty(n, dtype=np.int64)
    # Objects without a position are singletons: labels above every component's.
    labels[~good] = n + np.arange(np.count_nonzero(~good))
    labels[good] = _components(xyz, chord) if len(xyz) else []
    # Renumber by first appearance so labels do not depend on the internal order.
    _, first, inverse = np.unique(labels, return_index=True, return_inverse=True)
    rank = np.empty(len(first), dtype=np.int64)
    rank[np.argsort(first, kind="stable")] = np.arange(len(first))
    return rank[inverse.reshape(-1)]


#: An exponential disc's half-light radius in scale lengths.
_HALF_LIGHT_IN_SCALE = 1.678


def footprint_radii(flux: npt.ArrayLike, half_light: npt.ArrayLike, noise: float,
                    threshold: float, max_radius: float) -> np.ndarray:
    """Radius within which each object's light is above `threshold` times `noise`.

    The object is taken as an exponential profile of total flux F and scale length
    h = r_50 / 1.678 (r_50 its observed, PSF-convolved half-light radius), whose surface
    brightness F / (2 pi h^2) exp(-r / h) falls to `threshold` x `noise` at
    R = h ln(F / (2 pi h^2 threshold noise)). Objects whose flux or size is unknown
    (non-finite or not positive) get 0.

    Parameters
    ----------
    flux : array_like
        Fluxes, in the units of `noise` times pixels (e.g. e-/s).
    half_light : array_like
        Half-light radii, pixels.
    noise : float
        Noise per pixel (the same units as the surface brightness, e.g. e-/s per pixel).
    threshold : float
        The footprint's edge, in units of `noise`.
    max_radius : float
        Radii are capped here, pixels.

    Returns
    -------
    numpy.ndarray
        Footprint radii, pixels.
    """
    flux = np.asarray(flux, dtype=np.float64)
    h = np.asarray(half_light, dtype=np.float64) / _HALF_LIGHT_IN_SCALE
    good = np.isfinite(flux) & (flux > 0) & np.isfinite(h) & (h > 0)
    radius = np.zeros(np.broadcast(flux, h).shape)
    if not (noise > 0 and threshold > 0):
        return radius
    with np.errstate(divide="ignore", invalid="ignore"):
        peak = flux / (2.0 * np.pi * h * h)
        value = h * np.log(peak / (threshold * noise))
    radius[good] = np.clip(value[good], 0.0, max_radius)
    return radius


def footprint_groups(ra: npt.ArrayLike, dec: npt.ArrayLike, radius: npt.ArrayLike,
                     r_friend: float, max_group_size: int) -> np.ndarray:
    """Friend-of-friend groups at `r_friend`, merged further where footprints overlap.

    Two objects whose footprints (discs of the given radii) overlap, i.e. whose distance
    is below the sum of their radii, are merged into one group, the most overlapping
    pairs (smallest distance over summed radii) first, unless the merged group would have
    more than `max_group_size` members: the footprint links never make a group too large
    to fit jointly, and never split a friend-of-friend group (which may exceed the limit
    on its own, as before).

    Parameters
    ----------
    ra, dec : array_like
        Positions, degrees.
    radius : array_like
        Footprint radii, arcsec (:func:`footprint_radii`); 0 adds no links.
    r_friend : float
        The friend-of-friend linking length, arcsec.
    max_group_size : int
        Largest group the footprint links may build.

    Returns
    -------
    numpy.ndarray of int64
        Labels numbered by each group's first member, as :func:`friends_of_friends`.
    """
    ra = np.atleast_1d(np.asarray(ra, dtype=float))
    dec = np.atleast_1d(np.asarray(dec, dtype=float))
    radius = np.atleast_1d(np.asarray(radius, dtype=float))
    labels = friends_of_friends(ra, dec, r_friend)
    n = len(labels)
    good = np.flatnonzero(np.isfinite(ra) & np.isfinite(dec) & np.isfinite(radius)
                          & (radius > 0))
    if n == 0 or len(good) < 2:
        return labels
    a, d = np.radians(ra[good]), np.radians(dec[good])
    xyz = np.column_stack([np.cos(d) * np.cos(a), np.cos(d) * np.sin(a), np.sin(d)])
    reach = 2.0 * float(np.max(radius[good])) * ARCSEC
    pairs = cKDTree(xyz).query_pairs(2.0 * np.sin(0.5 * reach), output_type="ndarray")
    if not len(pairs):
        return labels
    i, j = good[pairs[:, 0]], good[pairs[:, 1]]
    chord = np.linalg.norm(xyz[pairs[:, 0]] - xyz[pairs[:, 1]], axis=1)
    distance = 2.0 * np.arcsin(np.clip(0.5 * chord, 0.0, 1.0)) / ARCSEC
    overlap = distance / (radius[i] + radius[j])
    keep = (overlap < 1.0) & (labels[i] != labels[j])
    i, j, overlap = i[keep], j[keep], overlap[keep]
    # Most overlapping first; ties by catalogue rows, so the result is deterministic.
    order = np.lexsort((np.maximum(i, j), np.minimum(i, j), overlap))
    parent = np.arange(int(labels.max()) + 1)
    size = np.bincount(labels, minlength=len(parent))

    def root(k):
        while parent[k] != k:
            parent[k] = parent[parent[k]]
            k = parent[k]
        return k

    for k in order:
        ri, rj = root(labels[i[k]]), root(labels[j[k]])
        if ri != rj and size[ri] + size[rj] <= max_group_size:
            low, high = min(ri, rj), max(ri, rj)
            parent[high] = low
            size[low] += size[high]
    merged = np.array([root(k) for k in labels], dtype=np.int64)
    _, first, inverse = np.unique(merged, return_index=True, return_inverse=True)
    rank = np.empty(len(first), dtype=np.int64)
    rank[np.argsort(first, kind="stable")] = np.arange(len(first))
    return rank[inverse.reshape(-1)]


def _components(xyz, chord):
    """Connected-component label of each point (any numbering) for linking chord `chord`."""
    side = chord / (np.sqrt(3.0) * (1.0 + _CELL_MARGIN))
    cells, cell_of, order = _cells(np.floor(xyz / side).astype(np.int64))
    n_cells = len(cells)
    counts = np.bincount(cell_of, minlength=n_cells)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    # A friend is less than two cell sides away along each axis (chord < 2 sides), so only
    # cells within Chebyshev distance 2 can hold friends (Euclidean distance at most 2√3,
    # a cheaper query; the few farther cells it returns are dropped). The cells lie on the
    # sphere's surface: each has a bounded number of such neighbours, and this list is
    # linear in the number of cells. Sliding-midpoint splits (balanced_tree=False) build
    # this tree twice as fast as median ones and query it as fast.
    cell_pairs = cKDTree(cells.astype(np.float64), balanced_tree=False).query_pairs(
        2.0 * np.sqrt(3.0) + 1e-6, output_type="ndarray")
    near = np.max(np.abs(cells[cell_pairs[:, 0]] - cells[cell_pairs[:, 1]]), axis=1) <= 2
    first, second = cell_pairs[near, 0], cell_pairs[near, 1]
    del cells, cell_pairs
    small = counts[first] * counts[second] <= _LARGE_CELL_PAIR
    edges = _linked_small(xyz, chord, order, starts, counts, first[small], second[small])
    _, cell_label = _connected(n_cells, first[small][edges], second[small][edges])
    large = np.flatnonzero(~small)
    if len(large):
        cell_label = _link_large(xyz, chord, order, starts, counts, first[large],
                                 second[large], cell_label)
    return cell_label[cell_of]


def _cells(index):
    """Distinct cells of the (n, 3) integer cell indices: their indices (n_cells, 3), each
    point's cell (0..n_cells-1, in the cells' sorted order) and the points sorted by cell
    (stable)."""
    low = index.min(axis=0)
    span = index.max(axis=0) - low + 1
    if float(span[0]) * float(span[1]) * float(span[2]) < 2.0**62:
        # One int64 key per cell: a 1-D sort, much faster than sorting rows.
        shifted = index - low
        key = (shifted[:, 0] * span[1] + shifted[:, 1]) * span[2] + shifted[:, 2]
        order = np.argsort(key, kind="stable")
        key = key[order]
        new_cell = np.concatenate([[True], key[1:] != key[:-1]])
    else:  # a linking length far below a milliarcsecond: sort the rows themselves
        order = np.lexsort(index.T[::-1])
        ordered = index[order]
        new_cell = np.concatenate([[True], np.any(ordered[1:] != ordered[:-1], axis=1)])
    cell_of = np.empty(len(index), dtype=np.int64)
    cell_of[order] = np.cumsum(new_cell) - 1
    return index[order[new_cell]], cell_of, order


def _connected(n, i, j):
    """scipy connected components of the undirected graph with edges (i, j)."""
    graph = coo_matrix((np.ones(len(i), dtype=np.int8), (i, j)), shape=(n, n))
    return connected_components(graph, directed=False)


def _linked_small(xyz, chord, order, starts, counts, first, second):
    """Indices (into `first`/`second`) of the cell pairs that hold at least one pair of
    friends, testing every point pair, a bounded number at a time."""
    limit = chord * chord
    work = counts[first] * counts[second]
    ends = np.cumsum(work)
    found = []
    begin = 0
    while begin < len(first):
        # The largest run of cell pairs whose point pairs fit in one chunk (at least one).
        stop = int(np.searchsorted(ends, ends[begin] - work[begin] + _PAIR_CHUNK, "right"))
        stop = max(stop, begin + 1)
        block = np.arange(begin, stop)
        w = work[block]
        pair = np.repeat(block, w)
        offset = np.arange(len(pair)) - np.repeat(np.cumsum(w) - w, w)
        nb = counts[second[pair]]
        i = order[starts[first[pair]] + offset // nb]
        j = order[starts[second[pair]] + offset % nb]
        distance2 = np.sum((xyz[i] - xyz[j]) ** 2, axis=1)
        found.append(np.unique(pair[distance2 <= limit]))
        begin = stop
    return np.concatenate(found) if found else np.zeros(0, dtype=np.int64)


def _link_large(xyz, chord, order, starts, counts, first, second, cell_label):
    """Merge components through the cell pairs too large to test point pair by point pair:
    a nearest-neighbour query of the smaller cell against a k-d tree of the larger, skipped
    once the two cells are already connected (union-find over the components)."""
    parent = np.arange(cell_label.max() + 1)

    def root(k):
        while parent[k] != k:
            parent[k] = parent[parent[k]]
            k = parent[k]
        return k

    def members(cell):
        return xyz[order[starts[cell]:starts[cell] + counts[cell]]]

    for a, b in zip(first, second):
        ra, rb = root(cell_label[a]), root(cell_label[b])
        if ra == rb:
            continue
        if counts[a] > counts[b]:
            a, b = b, a
        distance, _ = cKDTree(members(b)).query(members(a), k=1)
        if np.any(distance * distance <= chord * chord):
            parent[max(ra, rb)] = min(ra, rb)
    # Every parent is a smaller index: pointer jumping reaches the roots in log steps.
    while True:
        jumped = parent[parent]
        if np.array_equal(jumped, parent):
            return parent[cell_label]
        parent = jumped
