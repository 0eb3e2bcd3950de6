"""The parametric galaxy and star population: magnitudes, sizes, bulge fractions, shapes.

No external catalogue is needed; every distribution is a documented formula whose
parameters live in :class:`~.config.PopulationConfig`:

* Counts. Galaxy and star magnitudes follow power-law counts dN/dm ∝ 10^{s m} on
  [m_min, m_max], drawn by inverting the cumulative distribution,
  m = m_max + log10(r + u (1 - r)) / s with r = 10^{s (m_min - m_max)} and u ~ U(0, 1)
  (uniform in m for s = 0). The default galaxy slope s = 0.3 is close to the observed
  faint-galaxy counts in the I band.
* Fluxes. F = 10^{-0.4 (m - ZP)} in e-/s, so that m = -2.5 log10 F + ZP.
* Sizes. The disc scale length r_e (arcsec, semi-major axis) is log-normal about a
  size-magnitude relation, ln r_e = ln r_ref + s_r ln(10) (m - m_ref) + σ_r z, z ~ N(0, 1):
  the median is r_ref 10^{s_r (m - m_ref)} (0.3" at m = 22 by default, about 0.5" at 20
  and 0.15" at 24.5), values outside `size_range` are redrawn.
* Bulge fraction. The bulge-to-total flux ratio B/T ~ Beta(a, b); the default (1, 3) has
  mean 0.25 and P(B/T < 0.5) = 7/8, i.e. mostly disc-dominated galaxies.
* Intrinsic ellipticity. Each component ε1, ε2 ~ N(0, σ_ε²), redrawn until |ε| < ε_max:
  an isotropic distribution with uniform orientation (σ_ε = 0.25, ε_max = 0.9).
* Stars have r_e = 0, no bulge and zero ellipticity: point sources.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Tuple

import numpy as np
import numpy.typing as npt

from .._arrays import ComplexArray, FloatArray
from ..errors import InvalidArgumentError
from .config import PopulationConfig

__all__ = ["Sources", "draw_sources", "power_law_magnitudes", "magnitude_to_flux",
           "flux_to_magnitude"]

#: Rounds of redrawing after which a truncation is taken to exclude (nearly) everything.
MAX_REDRAWS = 1000


@dataclass
class Sources:
    """Intrinsic properties of the objects of a patch; galaxies first, then stars.

    Attributes
    ----------
    magnitude, flux : numpy.ndarray
        AB magnitude and flux in e-/s.
    re : numpy.ndarray
        Intrinsic disc scale length, arcsec (0 for stars).
    bulge_fraction : numpy.ndarray
        Bulge-to-total flux ratio.
    e1, e2 : numpy.ndarray
        Intrinsic ellipticity (a-b)/(a+b) e^{2iφ} on the tangent plane.
    is_star : numpy.ndarray of bool
    """

    magnitude: FloatArray
    flux: FloatArray
    re: FloatArray
    bulge_fraction: FloatArray
    e1: FloatArray
    e2: FloatArray
    is_star: npt.NDArray[np.bool_]

    def __len__(self) -> int:
        return len(self.magnitude)


def magnitude_to_flux(magnitude: npt.ArrayLike, zero_point: float) -> FloatArray:
    """Flux in e-/s of an AB magnitude: 10^{-0.4 (m - ZP)}."""
    flux: FloatArray = 10.0 ** (-0.4 * (np.asarray(magnitude, dtype=np.float64) - zero_point))
    return flux


def flux_to_magnitude(flux: npt.ArrayLike, zero_point: float) -> FloatArray:
    """AB magnitude of a flux in e-/s: -2.5 log10 F + ZP."""
    return -2.5 * np.log10(np.asarray(flux, dtype=np.float64)) + zero_point


def power_law_magnitudes(n: int, magnitude_range: Tuple[float, float], slope: float,
                         rng: np.random.Generator) -> FloatArray:
    """Draw `n` magnitudes from dN/dm ∝ 10^{slope m} on `magnitude_range` (see module notes).

    Written relative to m_max so that 10^{s m} does not overflow for any realistic m.
    """
    low, high = magnitude_range
    u = rng.random(n)
    if slope == 0.0 or low == high:
        return low + u * (high - low)
    ratio = float(10.0 ** (slope * (low - high)))
    return high + np.log10(ratio + u * (1.0 - ratio)) / slope


def draw_sources(n_galaxies: int, n_stars: int, config: PopulationConfig, zero_point: float,
                 rng: np.random.Generator) -> Sources:
    """Draw a patch's galaxies and stars.

    Parameters
    ----------
    n_galaxies, n_stars : int
    config : PopulationConfig
    zero_point : float
        Magnitude zero point (e-/s).
    rng : numpy.random.Generator

    Returns
    -------
    Sources
    """
    galaxy_mag = power_law_magnitudes(n_galaxies, config.galaxy_magnitudes,
                                      config.galaxy_count_slope, rng)
    re = _sizes(galaxy_mag, config, rng)
    bulge_fraction = rng.beta(*config.bulge_fraction_beta, size=n_galaxies)
    e = _ellipticities(n_galaxies, config.ellipticity_sigma, config.ellipticity_max, rng)
    star_mag = power_law_magnitudes(n_stars, config.star_magnitudes, config.star_count_slope,
                                    rng)
    zeros = np.zeros(n_stars)
    magnitude = np.concatenate([galaxy_mag, star_mag])
    return Sources(
        magnitude=magnitude,
        flux=magnitude_to_flux(magnitude, zero_point),
        re=np.concatenate([re, zeros]),
        bulge_fraction=np.concatenate([bulge_fraction, zeros]),
        e1=np.concatenate([e.real, zeros]),
        e2=np.concatenate([e.imag, zeros]),
        is_star=np.concatenate([np.zeros(n_galaxies, bool), np.ones(n_stars, bool)]),
    )


def _sizes(magnitude: FloatArray, config: PopulationConfig, rng: np.random.Generator,
           ) -> FloatArray:
    """Log-normal r_e about the size-magnitude relation, truncated to `size_range`."""
    offset = magnitude - config.size_reference_magnitude
    log_median = np.log(config.size_at_reference) + config.size_slope * np.log(10.0) * offset
    low, high = config.size_range
    re = np.empty(len(magnitude))
    todo = np.arange(len(magnitude))
    # Redraw, rather than clip, so that no spike of galaxies sits at the range's edges.
    for _ in range(MAX_REDRAWS):
        re[todo] = np.exp(log_median[todo] + config.size_scatter * rng.standard_normal(todo.size))
        todo = todo[(re[todo] < low) | (re[todo] > high)]
        if not todo.size:
            return re
    raise InvalidArgumentError("population.size_range: excludes (nearly) all sizes the "
                               "size-magnitude relation gives")


def _ellipticities(n: int, sigma: float, e_max: float, rng: np.random.Generator,
                   ) -> ComplexArray:
    """Complex intrinsic ellipticities: Gaussian components, redrawn until |ε| < e_max."""
    e = np.empty(n, dtype=np.complex128)
    todo = np.arange(n)
    while todo.size:
        draws = rng.normal(0.0, sigma, size=(todo.size, 2))
        e[todo] = draws[:, 0] + 1j * draws[:, 1]
        todo = todo[np.abs(e[todo]) >= e_max]
    return e
