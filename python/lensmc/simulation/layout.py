"""Where a patch's objects go, in reference pixel coordinates (0-based, undithered).

Two layouts:

* ``grid``: each object alone in a cell of a square grid (objects assigned to cells in a
  random order, so stars are spread among galaxies), offset from the cell centre by a
  uniform random sub-pixel amount so that pixel phases are sampled evenly. The default cell
  is wider than twice the largest object's light radius: truncation radius plus the PSF
  image's half-size plus half a pixel of pixel response, so no two objects' light overlaps.
* ``random``: uniform positions over a square field of area n_galaxies / galaxy_density,
  keeping `border` from the edges; close neighbours and blends occur as they would.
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
    return (side, side), x, y
