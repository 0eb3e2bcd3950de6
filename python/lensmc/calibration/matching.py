"""One-to-one matching of a measured catalogue to the true (input) catalogue on the sky.

The paper (Sect. 4.1) matches each measured object to the input catalogue within 0.3",
the LensMC search region around a detection, and drops measured objects without a match.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from astropy import units as u
from astropy.coordinates import SkyCoord, search_around_sky

from .._arrays import FloatArray
from ..errors import InvalidArgumentError
from .inputs import as_vector

__all__ = ["MATCH_RADIUS", "CatalogueMatch", "match_catalogues"]

#: Default maximum match distance in arcsec (paper Sect. 4.1).
MATCH_RADIUS = 0.3


@dataclass(frozen=True)
class CatalogueMatch:
    """The result of :func:`match_catalogues`.

    Attributes
    ----------
    index : numpy.ndarray of int, shape (n_measured,)
        Row of the true catalogue matched to each measured object, -1 if none.
    separation : numpy.ndarray of float, shape (n_measured,)
        Angular separation of the match in arcsec, NaN if none.
    """

    index: npt.NDArray[np.int64]
    separation: FloatArray

    @property
    def matched(self) -> npt.NDArray[np.bool_]:
        """Boolean mask of the measured objects that have a match."""
        return self.index >= 0

    @property
    def measured_index(self) -> npt.NDArray[np.intp]:
        """Rows of the measured catalogue that have a match."""
        return np.flatnonzero(self.index >= 0)

    @property
    def true_index(self) -> npt.NDArray[np.int64]:
        """Rows of the true catalogue matched to :attr:`measured_index`, in the same order."""
        return self.index[self.index >= 0]


def match_catalogues(ra: npt.ArrayLike, dec: npt.ArrayLike, ra_true: npt.ArrayLike,
                     dec_true: npt.ArrayLike, max_separation: float = MATCH_RADIUS,
                     ) -> CatalogueMatch:
    """Match measured positions to true positions, one to one, within `max_separation`.

    All pairs closer than `max_separation` are found with a KD-tree (astropy
    ``search_around_sky``) and accepted closest first, each object on either side being used
    at most once. A measured object whose nearest true object went to a closer detection
    therefore takes its next-nearest candidate inside the radius, if there is one, and no
    true object is ever counted twice (which would double its weight in the bias fit).

    Parameters
    ----------
    ra, dec : array_like, shape (n_measured,)
        Measured positions in degrees.
    ra_true, dec_true : array_like, shape (n_true,)
        True positions in degrees.
    max_separation : float, optional
        Maximum match distance in arcsec (default 0.3).

    Returns
    -------
    CatalogueMatch
    """
    ra = as_vector(ra, "ra")
    dec = as_vector(dec, "dec", len(ra))
    ra_true = as_vector(ra_true, "ra_true")
    dec_true = as_vector(dec_true, "dec_true", len(ra_true))
    for array, name in ((ra, "ra"), (dec, "dec"), (ra_true, "ra_true"), (dec_true, "dec_true")):
        if not np.all(np.isfinite(array)):
            raise InvalidArgumentError(f"{name}: must be finite")
    for array, name in ((dec, "dec"), (dec_true, "dec_true")):
        if np.any(np.abs(array) > 90):
            raise InvalidArgumentError(f"{name}: declination must be within [-90, 90] degrees")
    max_separation = float(max_separation)
    if not max_separation > 0 or not np.isfinite(max_separation):
        raise InvalidArgumentError("max_separation: must be a positive number of arcsec")

    index = np.full(len(ra), -1, dtype=np.int64)
    separation = np.full(len(ra), np.nan)
    if len(ra) == 0 or len(ra_true) == 0:
        return CatalogueMatch(index, separation)

    measured = SkyCoord(ra * u.deg, dec * u.deg)
    true = SkyCoord(ra_true * u.deg, dec_true * u.deg)
    i_meas, i_true, sep, _ = search_around_sky(measured, true, max_separation * u.arcsec)
    sep = sep.to_value(u.arcsec)
    # Pairs whose two members have no other candidate cannot conflict: accept them at once,
    # so the greedy loop below only visits the (few) contested pairs of crowded regions.
    alone = (np.bincount(i_meas, minlength=len(ra))[i_meas] == 1) & (
        np.bincount(i_true, minlength=len(ra_true))[i_true] == 1)
    index[i_meas[alone]] = i_true[alone]
    separation[i_meas[alone]] = sep[alone]
    i_meas, i_true, sep = i_meas[~alone], i_true[~alone], sep[~alone]
    # Closest pairs first; ties broken by row numbers so the result is deterministic.
    order = np.lexsort((i_true, i_meas, sep))
    true_taken = np.zeros(len(ra_true), dtype=bool)
    for k in order:
        a, b = i_meas[k], i_true[k]
        if index[a] < 0 and not true_taken[b]:
            index[a] = b
            separation[a] = sep[k]
            true_taken[b] = True
    return CatalogueMatch(index, separation)
