"""Painting objects into an exposure: stamp sizes, stamp rendering and placement.

Each object is drawn on its own stamp, centred on the pixel nearest to its position in the
exposure, with the remaining sub-pixel offset (dx, dy) passed to the renderer as the
tangent-plane offset (du, dv) = J (dx, dy), J the exposure's local Jacobian at the object:
the way the measurement will model it. The stamp, scaled to the object's electrons, is
added to the image, clipped at the edges.

Stamps are the smallest of :data:`~.config.STAMP_SIZES` that span 18 r_e and hold the PSF
image. Our renderer's stamps are periodic, so the rare light beyond an edge wraps round
and a stamp always holds the whole flux; GalSim's stamps lose that light instead.
"""

from __future__ import annotations

import math
import threading
from typing import Callable, Dict, Optional, Protocol, Sequence

import numpy as np
import numpy.typing as npt

from .._arrays import FloatArray
from ..rendering import GalaxyRenderer, PSFConvolver, TemplateBank
from ..constants import STAMP_SIZES
from .config import STAMP_SPAN_IN_RE
from .psf_models import PSFImage

__all__ = ["stamp_sizes", "StampRenderer", "LensMCStampRenderer", "paint_exposure"]


class StampRenderer(Protocol):
    """What :func:`paint_exposure` needs of a renderer (ours or GalSim's)."""

    def render(self, n: int, jacobian: FloatArray, e1: float, e2: float, re: float, du: float,
               dv: float, bulge_fraction: float, psf: Optional[FloatArray] = None,
               ) -> FloatArray:
        """An n x n unit-flux stamp of a galaxy (a point source if re = 0), centred on pixel
        (n//2, n//2) plus the tangent-plane offset (du, dv) arcsec; `psf`, when given, is
        the oversampled PSF image at the object's position, used instead of the
        renderer's own (same oversampling)."""
        ...


def stamp_sizes(re: npt.ArrayLike, psf_size: int, oversampling: int, pixel_scale: float,
                ) -> npt.NDArray[np.int_]:
    """Stamp side (pixels) for each object of disc scale length `re` (arcsec)."""
    need = np.maximum(STAMP_SPAN_IN_RE * np.asarray(re, dtype=np.float64) / pixel_scale,
                      psf_size / oversampling)
    sizes: npt.NDArray[np.int_] = np.asarray(STAMP_SIZES)[np.searchsorted(STAMP_SIZES, need)]
    return sizes


class LensMCStampRenderer:
    """Unit-flux stamps drawn with our GalaxyRenderer, for one PSF.

    Parameters
    ----------
    bank : TemplateBank
        Its bulge settings are the simulated galaxies'.
    psf : PSFImage
        The PSF of the exposures to draw.

    Notes
    -----
    One PSFConvolver per stamp size is built on first use and kept: it is the expensive
    part, shared by every object and exposure with this PSF. Safe to use from several
    threads.
    """

    def __init__(self, bank: TemplateBank, psf: PSFImage) -> None:
        self._bank = bank
        self._psf = psf
        self._convolvers: Dict[int, PSFConvolver] = {}
        self._lock = threading.Lock()

    def _convolver(self, n: int) -> PSFConvolver:
        with self._lock:
            if n not in self._convolvers:
                self._convolvers[n] = PSFConvolver(self._psf.image, stamp_size=n,
                                                   oversampling=self._psf.oversampling)
            return self._convolvers[n]

    def render(self, n: int, jacobian: FloatArray, e1: float, e2: float, re: float, du: float,
               dv: float, bulge_fraction: float, psf: Optional[FloatArray] = None,
               ) -> FloatArray:
        """An n x n unit-flux stamp of a galaxy (a point source if re = 0), centred on pixel
        (n//2, n//2) plus the tangent-plane offset (du, dv) arcsec; with `psf` (the PSF
        image at the object), through that PSF, whose convolver is built for this stamp
        alone."""
        convolver = (self._convolver(n) if psf is None else
                     PSFConvolver(psf, stamp_size=n, oversampling=self._psf.oversampling))
        renderer = GalaxyRenderer(self._bank, convolver, jacobian=jacobian)
        if re == 0.0 or bulge_fraction == 0.0:
            disc, _ = renderer.render(e1=e1, e2=e2, re=re, du=du, dv=dv, components="disc")
            assert disc is not None  # requested
            return disc
        if bulge_fraction == 1.0:
            _, bulge = renderer.render(e1=e1, e2=e2, re=re, du=du, dv=dv, components="bulge")
            assert bulge is not None  # requested
            return bulge
        disc, bulge = renderer.render(e1=e1, e2=e2, re=re, du=du, dv=dv)
        assert disc is not None and bulge is not None  # both requested
        mixed: FloatArray = (1.0 - bulge_fraction) * disc + bulge_fraction * bulge
        return mixed


def paint_exposure(shape: Sequence[int], renderer: StampRenderer, x: FloatArray, y: FloatArray,
                   jacobians: FloatArray, sizes: npt.NDArray[np.int_], electrons: FloatArray,
                   e1: FloatArray, e2: FloatArray, re: FloatArray, bulge_fraction: FloatArray,
                   psf_at: Optional[Callable[[float, float], FloatArray]] = None,
                   ) -> FloatArray:
    """The expected object electrons of one exposure.

    Parameters
    ----------
    shape : (int, int)
    renderer : LensMCStampRenderer or GalSimStampRenderer
    x, y : array_like
        Objects' 0-based pixel positions in this exposure.
    jacobians : array_like, shape (n, 2, 2)
        Local WCS Jacobians at the objects, arcsec/pixel.
    sizes : array_like of int
        Stamp sides.
    electrons : array_like
        Total expected electrons of each object.
    e1, e2, re, bulge_fraction : array_like
        Shapes as rendered (sheared ellipticity and size).
    psf_at : callable, optional
        ``psf_at(x, y)``: the PSF image at an object's position in this exposure, for a PSF
        that varies across the field; default: the renderer's own PSF everywhere.

    Returns
    -------
    numpy.ndarray
    """
    image = np.zeros(tuple(shape))
    for i in range(len(x)):
        n = int(sizes[i])
        ix, iy = math.floor(x[i] + 0.5), math.floor(y[i] + 0.5)
        x0, y0 = ix - n // 2, iy - n // 2
        if x0 >= shape[1] or y0 >= shape[0] or x0 + n <= 0 or y0 + n <= 0:
            continue
        du, dv = jacobians[i] @ np.array([x[i] - ix, y[i] - iy])
        psf = None if psf_at is None else psf_at(float(x[i]), float(y[i]))
        stamp = renderer.render(n, jacobians[i], e1[i], e2[i], re[i], du, dv, bulge_fraction[i],
                                psf)
        _add(image, stamp * electrons[i], x0, y0)
    return image


def _add(image: FloatArray, stamp: FloatArray, x0: int, y0: int) -> None:
    """Add `stamp` with its pixel (0, 0) at image pixel (x0, y0), clipped to the image."""
    n = stamp.shape[0]
    left, bottom = max(0, -x0), max(0, -y0)
    right, top = min(n, image.shape[1] - x0), min(n, image.shape[0] - y0)
    image[y0 + bottom:y0 + top, x0 + left:x0 + right] += stamp[bottom:top, left:right]
