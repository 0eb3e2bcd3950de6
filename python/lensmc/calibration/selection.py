"""Star/galaxy separation by measured size, scored against the true object type.

The paper (Sect. 4.1) classifies an object as a galaxy when its measured r_e exceeds
r_s/g = 0.15", and quantifies the classification over the measured catalogue with
N_g (true positives: galaxies called galaxies), N_s (true negatives: stars called stars),
N_¬g (false positives: stars called galaxies) and N_¬s (false negatives: galaxies called
stars).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np
import numpy.typing as npt

from .._arrays import FloatArray, to_array
from ..errors import InvalidArgumentError
from .inputs import as_vector

__all__ = ["STAR_GALAXY_THRESHOLD", "ROCCurve", "StarGalaxyMetrics", "roc_curve",
           "star_galaxy_metrics"]

#: Default size threshold r_s/g in arcsec (paper Sect. 4.1).
STAR_GALAXY_THRESHOLD = 0.15


def _ratio(numerator: float, denominator: float) -> float:
    # An empty class leaves the rate undefined: NaN rather than a misleading 0 or 1.
    return numerator / denominator if denominator > 0 else float("nan")


@dataclass(frozen=True)
class StarGalaxyMetrics:
    """Confusion counts of a size-based star/galaxy classification, and the paper's rates.

    Attributes
    ----------
    n_g : int
        True positives: true galaxies classified as galaxies.
    n_s : int
        True negatives: true stars classified as stars.
    n_not_g : int
        False positives: true stars classified as galaxies.
    n_not_s : int
        False negatives: true galaxies classified as stars.
    threshold : float
        The size threshold used (arcsec).
    """

    n_g: int
    n_s: int
    n_not_g: int
    n_not_s: int
    threshold: float

    @property
    def tpr(self) -> float:
        """True positive rate (completeness), N_g / (N_g + N_¬s)."""
        return _ratio(self.n_g, self.n_g + self.n_not_s)

    @property
    def fpr(self) -> float:
        """False positive rate, N_¬g / (N_¬g + N_s)."""
        return _ratio(self.n_not_g, self.n_not_g + self.n_s)

    @property
    def purity(self) -> float:
        """Fraction of the galaxy sample that are galaxies, N_g / (N_g + N_¬g)."""
        return _ratio(self.n_g, self.n_g + self.n_not_g)

    @property
    def star_fraction(self) -> float:
        """N_s / (N_g + N_s), as the paper defines it (Sect. 4.1, footnote)."""
        return _ratio(self.n_s, self.n_g + self.n_s)

    @property
    def p_galaxy_given_positive(self) -> float:
        """Bayes' p(g|+) = TPR p(g) / (TPR p(g) + FPR p(s)), with p(s) the star fraction."""
        p_s = self.star_fraction
        p_g = 1.0 - p_s
        return _ratio(self.tpr * p_g, self.tpr * p_g + self.fpr * p_s)

    @property
    def p_star_given_positive(self) -> float:
        """1 - p(g|+): probability that an object classified as a galaxy is a star."""
        return 1.0 - self.p_galaxy_given_positive


@dataclass(frozen=True)
class ROCCurve:
    """Receiver operating characteristic of the size classification.

    Attributes
    ----------
    thresholds : numpy.ndarray
        Increasing size thresholds (arcsec).
    tpr, fpr : numpy.ndarray
        True and false positive rates at each threshold; both are non-increasing.
    """

    thresholds: FloatArray
    tpr: FloatArray
    fpr: FloatArray

    @property
    def auc(self) -> float:
        """Area under the curve (TPR against FPR), by the trapezoidal rule."""
        # Rates fall with the threshold, so reverse to integrate over increasing FPR.
        fpr, tpr = self.fpr[::-1], self.tpr[::-1]
        return float(np.sum(np.diff(fpr) * 0.5 * (tpr[1:] + tpr[:-1])))


def _inputs(size: npt.ArrayLike, is_star: npt.ArrayLike,
            ) -> Tuple[FloatArray, npt.NDArray[np.bool_]]:
    size = as_vector(size, "size")
    flag = to_array(is_star, "is_star")
    if flag.ndim != 1 or len(flag) != len(size):
        raise InvalidArgumentError(f"is_star: expected a 1-D array of {len(size)} flags")
    if flag.dtype.kind not in "biu" or not np.all((flag == 0) | (flag == 1)):
        raise InvalidArgumentError("is_star: expected booleans (or 0/1)")
    if len(size) == 0:
        raise InvalidArgumentError("size: the catalogue is empty")
    if not np.all(np.isfinite(size)):
        raise InvalidArgumentError("size: must be finite (drop failed measurements first)")
    return size, flag.astype(bool)


def star_galaxy_metrics(size: npt.ArrayLike, is_star: npt.ArrayLike,
                        threshold: float = STAR_GALAXY_THRESHOLD) -> StarGalaxyMetrics:
    """Score the classification 'galaxy if size > threshold' against the true type.

    Parameters
    ----------
    size : array_like, shape (N,)
        Measured size r_e (arcsec) of each object of the measured (matched) catalogue.
    is_star : array_like of bool, shape (N,)
        True type from the input catalogue.
    threshold : float, optional
        r_s/g in arcsec (default 0.15).

    Returns
    -------
    StarGalaxyMetrics
    """
    size, star = _inputs(size, is_star)
    galaxy_like = size > float(threshold)
    return StarGalaxyMetrics(
        n_g=int(np.count_nonzero(galaxy_like & ~star)),
        n_s=int(np.count_nonzero(~galaxy_like & star)),
        n_not_g=int(np.count_nonzero(galaxy_like & star)),
        n_not_s=int(np.count_nonzero(~galaxy_like & ~star)),
        threshold=float(threshold),
    )


def roc_curve(size: npt.ArrayLike, is_star: npt.ArrayLike,
              thresholds: Optional[npt.ArrayLike] = None) -> ROCCurve:
    """TPR and FPR of the size classification as the threshold varies.

    Parameters
    ----------
    size, is_star
        As in :func:`star_galaxy_metrics`.
    thresholds : array_like, optional
        Thresholds to evaluate (sorted on output). Default: every distinct measured size,
        plus one just below the smallest, so the curve runs from (1, 1) to (0, 0).

    Returns
    -------
    ROCCurve
    """
    size, star = _inputs(size, is_star)
    if thresholds is None:
        distinct = np.unique(size)
        thresholds = np.concatenate([np.nextafter(distinct[:1], -np.inf), distinct])
    else:
        thresholds = np.sort(as_vector(thresholds, "thresholds"))
    galaxy_sizes = np.sort(size[~star])
    star_sizes = np.sort(size[star])
    # Objects strictly above t are called galaxies: count them with a right-sided search.
    n_gal_above = len(galaxy_sizes) - np.searchsorted(galaxy_sizes, thresholds, side="right")
    n_star_above = len(star_sizes) - np.searchsorted(star_sizes, thresholds, side="right")
    tpr = n_gal_above / len(galaxy_sizes) if len(galaxy_sizes) else np.full(len(thresholds),
                                                                              np.nan)
    fpr = n_star_above / len(star_sizes) if len(star_sizes) else np.full(len(thresholds),
                                                                         np.nan)
    return ROCCurve(thresholds, tpr, fpr)
