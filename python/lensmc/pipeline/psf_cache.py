"""PSF convolvers for the measurement, cached per exposure, stamp size and PSF position.

A fixed PSF image has one convolver per (exposure, stamp side). A PSF model that varies
across the field is evaluated on a grid of positions with the model's own step
(:meth:`~lensmc.pipeline.psf_models.PSFModel.position_quantum`: the largest step over which
the PSF's ellipticity moves by less than 1e-4), and one convolver is kept per (exposure,
stamp side, grid node): a group uses the PSF of the node nearest its centre. A callable of
position (quantum 0) is evaluated at each exact position and never cached.

The grid nodes depend only on the model and the position, so a cached convolver is the one
any task would build: caching never changes a result.

The trade-off, measured: a galaxy's ε moves with its PSF's ε about one for one at most (the
leakage of a small galaxy), so the quantum bounds the PSF's ε change, and hence the error on
ε, to 1e-4. On the tests' fields (PSF ε changing by 1.7e-4 per pixel) the quantum comes out
at 1-2 pixels, i.e. one PSF per object; on a Euclid-like detector (|ε| from 0 to 0.05 over
4000 pixels) at about 16 pixels. A varying PSF costs per object and exposure one model
evaluation (0.05 ms for a grid, 0.2-0.5 ms PSFEx, 1 ms PIFF) and one convolver (0.5 ms for
32-pixel stamps, 1.6-3 ms for 64), against about 18 ms (MAP) to 50 ms (MCMC) for the fit
itself: 5-20 % more with MAP, 2-8 % with MCMC.
"""

from __future__ import annotations

import threading
from typing import Dict, Hashable, Optional

import numpy as np

from ..errors import InvalidArgumentError
from ..rendering import PSFConvolver
from .psf_models import PSFInvalidError

__all__ = ["ConvolverCache"]


def _check_values(image, name, x, y):
    """A callable's image: finite with a positive sum (its shape is the convolver's check)."""
    values = np.asarray(image)
    if not np.all(np.isfinite(values)):
        raise PSFInvalidError(f"{name} at ({x:.1f}, {y:.1f}): non-finite PSF values")
    if not values.sum() > 0:
        raise PSFInvalidError(f"{name} at ({x:.1f}, {y:.1f}): PSF sums to {values.sum():.3g}")


def _convolver(psf, image, n: int, x: float, y: float) -> PSFConvolver:
    try:
        return PSFConvolver(image, stamp_size=n, oversampling=psf.oversampling,
                            centre=psf.centre,
                            pixel_response=getattr(psf, "pixel_response", True))
    except InvalidArgumentError as error:  # e.g. a centroid far off the centre
        raise PSFInvalidError(f"{psf.name} at ({x:.1f}, {y:.1f}): {error}") from None


class ConvolverCache:
    """Thread-safe cache of PSF convolvers (see the module's notes).

    Attributes
    ----------
    max_entries : int
        Entries kept before the cache is cleared (a convolver holds the PSF on the model's
        Fourier grid, up to a few MB for large stamps: this bounds memory on big fields;
        a cleared entry is rebuilt identically).
    """

    def __init__(self, max_entries: int = 256):
        self.max_entries = int(max_entries)
        self._entries: Dict[Hashable, PSFConvolver] = {}
        self._lock = threading.Lock()
        self.built = 0  # convolvers built (for cost reports)

    def __len__(self) -> int:
        return len(self._entries)

    def _cached(self, key, build):
        with self._lock:
            found = self._entries.get(key)
        if found is None:
            found = build()
            with self._lock:
                if len(self._entries) >= self.max_entries:
                    self._entries.clear()
                found = self._entries.setdefault(key, found)
                self.built += 1
        return found

    def get(self, e: int, psf, n: int, x: float, y: float,
            detector: Optional[int] = None) -> PSFConvolver:
        """The convolver of exposure `e`'s PSF for stamps of side `n` at pixel (x, y).

        Raises
        ------
        PSFInvalidError
            When the PSF is not usable at (x, y).
        """
        if not psf.varies:
            return self._cached((e, n), lambda: _convolver(psf, psf.image, n, x, y))
        quantum = psf.position_quantum()
        if not quantum:
            image = psf.at(x, y) if detector is None else psf.at(x, y, detector)
            _check_values(image, psf.name, x, y)
            self.built += 1
            return _convolver(psf, image, n, x, y)
        if not psf.valid(x, y, detector):
            raise PSFInvalidError(f"{psf.name}: ({x:.1f}, {y:.1f}) is outside the model's "
                                  f"valid region")
        ix, iy = int(np.floor(x / quantum + 0.5)), int(np.floor(y / quantum + 0.5))
        node = (ix * quantum, iy * quantum)
        if not psf.valid(node[0], node[1], detector):  # near the edge: the exact position
            return _convolver(psf, psf.at(x, y, detector), n, x, y)
        return self._cached((e, n, detector, ix, iy),
                            lambda: _convolver(psf, psf.at(*node, detector), n, *node))
