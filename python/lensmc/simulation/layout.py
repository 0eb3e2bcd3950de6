"""Where a patch's objects go, in reference pixel coordinates (0-based, undithered).

Two layouts:

* ``grid``: each object alone in a cell of a square grid (objects assigned to cells in a
  random order, so stars are spread among galaxies), offset from the cell centre by a
  uniform random sub-pixel amount so that pixel phases are sampled evenly. The default cell
  is wider than twice the largest object's light radius: truncation radius plus the PSF
  image's half-size plus half a pixel of pixel response, so no two objects' light overlaps.
* ``random``: uniform positions over a square field of area n_galaxies / galaxy_density,
  keeping `border` from the edges; close neighbours and blends occur as they would.
  Optionally (``pair_fraction`` > 0) a fraction of the galaxies is then moved next to a
  partner galaxy, at a separation uniform in ``pair_separation``: close pairs on demand,
  for tests of neighbour handling. The extra random draws happen only then, so fields
  without pairs are unchanged.
"""

from __future__ import annotations

import math

from typing import Tuple

import numpy as np
import numpy.typing as npt

from .._arrays import FloatArray
from .config import GalaxyModelConfig, LayoutConfig

__all__ = ["light_radius", "place_objects"]


def light_radius(re: npt.ArrayLike, galaxy_model: GalaxyModelConfig, psf_size: int,
                 oversampling: int, pixel_scale: float) -> FloatArray:
    """Radius (pixels) beyond which an object adds no light: the larger of the disc's and
    the bulge's truncation radius, plus the PSF image's half-size and half a pixel."""
    truncation = np.maximum(galaxy_model.disc_truncation,
                            galaxy_model.bulge_truncation * galaxy_model.bulge_size_ratio)
    radius: FloatArray = (truncation * np.asarray(re, dtype=np.float64) / pixel_scale
                          + (psf_size // 2) / oversampling + 0.5)
    return radius


def place_objects(layout: LayoutConfig, re: FloatArray, galaxy_model: GalaxyModelConfig,
                  psf_size: int, oversampling: int, pixel_scale: float,
                  rng: np.random.Generator) -> Tuple[Tuple[int, int], FloatArray, FloatArray]:
    """Image shape and reference positions of a patch's objects.

    Parameters
    ----------
    layout : LayoutConfig
    re : array_like
        Disc scale length of every object (0 for stars), arcsec; sets the grid cells.
    galaxy_model : GalaxyModelConfig
    psf_size, oversampling : int
        Side of the oversampled PSF image and its oversampling.
    pixel_scale : float
    rng : numpy.random.Generator

    Returns
    -------
    shape : (int, int)
    x, y : numpy.ndarray
        0-based pixel positions in the undithered frame.
    """
    n = len(re)
    if layout.kind == "grid":
        spacing = layout.grid_spacing
        if spacing is None:
            radius = light_radius(re, galaxy_model, psf_size, oversampling, pixel_scale)
            spacing = math.ceil(2.0 * (radius.max() if n else 1.0)) + 2
        columns = max(1, math.ceil(math.sqrt(n)))
        side = layout.image_size or columns * spacing
        cell = rng.permutation(n)
        offsets = rng.uniform(-0.5, 0.5, size=(2, n))
        x = (cell % columns + 0.5) * spacing - 0.5 + offsets[0]
        y = (cell // columns + 0.5) * spacing - 0.5 + offsets[1]
    else:
        area = layout.n_galaxies / layout.galaxy_density * 3600.0  # arcsec^2
        side = layout.image_size or max(8, math.ceil(math.sqrt(area) / pixel_scale))
        # A border wider than the field would invert the interval.
        border = min(layout.border / pixel_scale, (side - 1) / 2.0)
        x, y = rng.uniform(border, side - 1 - border, size=(2, n))
        if layout.pair_fraction > 0:
            _place_partners(x, y, min(layout.n_galaxies, n), layout, pixel_scale,
                            (border, side - 1 - border), rng)
    return (side, side), x, y


#: Random angles tried for a moved galaxy before it is placed towards the field's centre.
_PARTNER_TRIES = 32


def _place_partners(x: FloatArray, y: FloatArray, n_galaxies: int, layout: LayoutConfig,
                    pixel_scale: float, bounds: Tuple[float, float],
                    rng: np.random.Generator) -> None:
    """Move round(pair_fraction n_galaxies) galaxies (in place) next to as many distinct
    partner galaxies, at a separation uniform in ``pair_separation`` and a random angle
    (redrawn while the position would leave `bounds`)."""
    n_moved = min(int(round(layout.pair_fraction * n_galaxies)), n_galaxies // 2)
    if n_moved == 0:
        return
    order = rng.permutation(n_galaxies)
    moved, partner = order[:n_moved], order[n_moved:2 * n_moved]
    low, high = (s / pixel_scale for s in layout.pair_separation)
    distance = rng.uniform(low, high, size=n_moved)
    angle = rng.uniform(0.0, 2.0 * np.pi, size=(_PARTNER_TRIES, n_moved))
    centre = 0.5 * (bounds[0] + bounds[1])
    for k in range(n_moved):
        px, py = x[partner[k]], y[partner[k]]
        for theta in angle[:, k]:
            nx, ny = px + distance[k] * np.cos(theta), py + distance[k] * np.sin(theta)
            if bounds[0] <= nx <= bounds[1] and bounds[0] <= ny <= bounds[1]:
                break
        else:  # a partner in a corner: towards the centre, which stays inside
            theta = np.arctan2(centre - py, centre - px)
            nx, ny = px + distance[k] * np.cos(theta), py + distance[k] * np.sin(theta)
        x[moved[k]], y[moved[k]] = nx, ny
