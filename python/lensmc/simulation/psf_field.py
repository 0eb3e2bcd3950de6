"""A PSF that varies smoothly across the detector: the built-in model with field-dependent
optical aberrations.

The wavefront error of each exposure is a sum of Noll-normalised Zernike terms (in waves
rms at the band's central wavelength) whose coefficients are low-order polynomials of the
field position (u, v), u = (x - (n_x - 1)/2) / (n_x / 2) and likewise v, so that u and v run
from -1 to 1 across the detector::

    Z4 (defocus)      = d0 + d2 (u² + v²)          field curvature
    Z6, Z5 (astig.)   = a6 + a2 (u² - v²),  a5 + 2 a2 u v
    Z8, Z7 (coma)     = c8 + c1 u,          c7 + c1 v

the Seidel field dependences (coma linear and astigmatism and curvature quadratic in the
field radius, both oriented along the field direction) plus constant offsets, as a
slightly misaligned telescope has. An exposure may add its own random offset to each term
(``exposure_jitter``). The PSF at a position is the obscured, strutted, band-averaged
diffraction pattern of :mod:`.psf_models` with that wavefront (and the patch's isophote
distortion): with the defaults, ε runs from 0 at the centre to 0.05 in the corners
(0.013 at the middle of the edges) and the size (det Q)^(1/4) grows by about 5 % from the
centre to the corners.

Computing the diffraction pattern is the costly part (about a second per position), so it
is done on a ``field_nodes`` x ``field_nodes`` grid of field positions spanning the detector,
and the PSF at any position is the tensor-product Lagrange interpolant of those images: a
polynomial of degree ``field_nodes - 1`` in u and in v, smooth, of unit sum, and exact at
the nodes. Its difference from the optical model computed directly is measured in the
tests: with the default 5 nodes, the ellipticity differs by at most 1.6e-4 and the size
by 7e-5 (4 nodes: 1.2e-3 and
2.7e-3, mixing images of different shapes widens them).

The truth of each exposure is written as a FITS PSF grid
(:class:`~lensmc.pipeline.psf_models.GridPSFModel`'s layout) sampled at most every
``grid_spacing`` pixels. Objects are drawn with the field itself, so the grid is an
approximation of the truth: the reader's cubic interpolation differs from the field by
7.6e-6 rms in ε between nodes 32 pixels apart on a 400-pixel detector (linear
interpolation: 1e-4).
"""

from __future__ import annotations

import math
import os
from typing import Any, Dict, Optional, Tuple, Union

import numpy as np
import numpy.typing as npt
from astropy.io import fits

from .._arrays import FloatArray
from .config import InstrumentConfig, PSFConfig
from .psf_models import PSFImage, Pupil, adaptive_ellipticity

__all__ = ["PSFField", "field_zernikes", "write_psf_grid"]


def field_zernikes(config: PSFConfig, u: npt.ArrayLike, v: npt.ArrayLike,
                   offsets: npt.ArrayLike = (0.0,) * 5) -> FloatArray:
    """Wavefront coefficients (Z4, Z5, Z6, Z7, Z8), waves rms, at field positions (u, v).

    Parameters
    ----------
    config : PSFConfig
        Its ``defocus``, ``astigmatism`` and ``coma`` polynomials.
    u, v : array_like
        Field positions, -1 to 1 across the detector.
    offsets : sequence of 5 float
        Added to (Z4, ..., Z8): an exposure's own offsets.

    Returns
    -------
    numpy.ndarray, shape (..., 5)
    """
    u, v = np.broadcast_arrays(np.asarray(u, dtype=np.float64), np.asarray(v, dtype=np.float64))
    d0, d2 = config.defocus
    a6, a5, a2 = config.astigmatism
    c8, c7, c1 = config.coma
    z = np.stack([d0 + d2 * (u * u + v * v), a5 + 2.0 * a2 * u * v, a6 + a2 * (u * u - v * v),
                  c7 + c1 * v, c8 + c1 * u], axis=-1)
    result: FloatArray = z + np.asarray(offsets, dtype=np.float64)
    return result


def _lagrange(nodes: FloatArray, t: float) -> FloatArray:
    """Weights of the Lagrange interpolant through `nodes` at `t` (they sum to 1)."""
    weights = np.ones(len(nodes))
    for i in range(len(nodes)):
        for k in range(len(nodes)):
            if k != i:
                weights[i] *= (t - nodes[k]) / (nodes[i] - nodes[k])
    return weights


class PSFField:
    """The PSF of one exposure as a smooth function of detector position.

    Parameters
    ----------
    config : PSFConfig
        The model (aperture, band, image size, oversampling) and its field variation.
    shape : (int, int)
        The exposure's (rows, columns).
    pixel_scale : float
        Native pixel scale, arcsec.
    e1, e2 : float
        Isophote distortion of the patch's PSF (as for :func:`.diffraction_psf`).
    offsets : sequence of 5 float
        The exposure's offsets of (Z4, ..., Z8), waves rms.

    Attributes
    ----------
    oversampling : int
    nodes : numpy.ndarray
        Node positions along u (and v).
    images : numpy.ndarray, shape (k, k, size, size)
        The optical model at node (v_j, u_i) as ``images[j, i]``.
    """

    def __init__(self, config: PSFConfig, shape: Tuple[int, int], pixel_scale: float,
                 e1: float = 0.0, e2: float = 0.0,
                 offsets: npt.ArrayLike = (0.0,) * 5) -> None:
        self.config, self.shape, self.pixel_scale = config, tuple(shape), float(pixel_scale)
        self.e1, self.e2 = float(e1), float(e2)
        self.offsets = tuple(float(o) for o in np.asarray(offsets, dtype=np.float64))
        self.oversampling = int(config.oversampling)
        self.nodes = np.linspace(-1.0, 1.0, int(config.field_nodes))
        pupil = Pupil(config, e1, e2)
        k = len(self.nodes)
        self.images = np.empty((k, k, config.size, config.size))
        for j, v in enumerate(self.nodes):
            for i, u in enumerate(self.nodes):
                self.images[j, i] = pupil.broadband_image(
                    config, pixel_scale, field_zernikes(config, u, v, self.offsets))

    def field_position(self, x: float, y: float) -> Tuple[float, float]:
        """(u, v) of the 0-based pixel (x, y)."""
        rows, columns = self.shape
        return (x - (columns - 1) / 2.0) / (columns / 2.0), (y - (rows - 1) / 2.0) / (rows / 2.0)

    def at(self, x: float, y: float) -> FloatArray:
        """The oversampled PSF image (unit sum, no pixel response) at 0-based pixel (x, y)."""
        u, v = self.field_position(x, y)
        wu, wv = _lagrange(self.nodes, u), _lagrange(self.nodes, v)
        image: FloatArray = np.tensordot(np.outer(wv, wu), self.images, axes=([0, 1], [0, 1]))
        return image

    def direct(self, x: float, y: float) -> FloatArray:
        """The optical model computed at (x, y) itself, without the node interpolation
        (about a second; for checking the interpolation)."""
        u, v = self.field_position(x, y)
        pupil = Pupil(self.config, self.e1, self.e2)
        return pupil.broadband_image(self.config, self.pixel_scale,
                                     field_zernikes(self.config, u, v, self.offsets))

    def ellipticity(self, x: float, y: float) -> Tuple[float, float]:
        """Adaptive-moment ε of the PSF at (x, y), as PSF_E1/PSF_E2 of the truth."""
        return adaptive_ellipticity(self.at(x, y))

    def psf_image(self) -> PSFImage:
        """The PSF at the detector centre, as a :class:`.PSFImage` (the per-patch file)."""
        rows, columns = self.shape
        image = self.at((columns - 1) / 2.0, (rows - 1) / 2.0)
        image = image / image.sum()
        return PSFImage(image, self.oversampling, *adaptive_ellipticity(image),
                        model="optical", model_e1=self.e1, model_e2=self.e2)

    def grid_positions(self, spacing: int) -> Tuple[FloatArray, FloatArray]:
        """The truth grid's node positions (0-based pixels), covering every pixel."""
        rows, columns = self.shape
        kx = math.ceil(columns / spacing) + 1
        ky = math.ceil(rows / spacing) + 1
        xs = np.linspace(-0.5, columns - 0.5, kx)
        ys = np.linspace(-0.5, rows - 0.5, ky)
        gx, gy = np.meshgrid(xs, ys)
        return gx.ravel(), gy.ravel()


def write_psf_grid(path: Union[str, "os.PathLike[str]"], psf_field: PSFField,
                   instrument: InstrumentConfig, spacing: int,
                   info: Optional[Dict[str, Any]] = None) -> None:
    """Write the truth PSF of an exposure as a FITS PSF grid.

    Layout (what :class:`~lensmc.pipeline.psf_models.GridPSFModel` and ``lensmc measure
    --psf`` read): an empty primary HDU; HDU 1, a float32 cube (N, n, n) of the PSF images
    (unit sum, no pixel response) with OVERSAMP; HDU 2, a table of their 0-based pixel
    positions X and Y on a regular grid of `spacing` pixels over the whole detector.

    Parameters
    ----------
    path : path-like
    psf_field : PSFField
    instrument : InstrumentConfig
    spacing : int
        Grid step, native pixels.
    info : dict, optional
        Further keys for the cube's header (PATCH, EXPNUM, ...).
    """
    xs, ys = psf_field.grid_positions(spacing)
    cube = np.array([psf_field.at(x, y) for x, y in zip(xs, ys)])
    cube /= cube.sum(axis=(1, 2), keepdims=True)
    hdu = fits.ImageHDU(cube.astype(np.float32), name="PSF")
    header = hdu.header
    header["OVERSAMP"] = (psf_field.oversampling, "oversampling factor")
    header["PSFCENTR"] = ("CENTRAL PIXEL", "odd-sized, centred on the central pixel")
    header["PSFSCALE"] = (instrument.pixel_scale / psf_field.oversampling,
                          "arcsec/oversampled pixel")
    header["PIXSCALE"] = (instrument.pixel_scale, "arcsec/pixel")
    header["PSFMODEL"] = ("OPTICAL", "built-in model with field-dependent aberrations")
    header["GRIDSTEP"] = (int(spacing), "node spacing, pixels")
    header["MODEL_E1"] = (psf_field.e1, "applied isophote ellipticity")
    header["MODEL_E2"] = (psf_field.e2, "applied isophote ellipticity")
    for name, value in zip(("Z4OFF", "Z5OFF", "Z6OFF", "Z7OFF", "Z8OFF"), psf_field.offsets):
        header[name] = (value, "exposure's wavefront offset, waves rms")
    header["NODES"] = (len(psf_field.nodes), "optical model nodes per axis")
    header.add_comment("Images exclude the pixel response: the measurement applies it.")
    for key, value in (info or {}).items():
        header[key] = value
    table = fits.BinTableHDU.from_columns([fits.Column("X", "D", array=xs),
                                           fits.Column("Y", "D", array=ys)], name="POSITIONS")
    fits.HDUList([fits.PrimaryHDU(), hdu, table]).writeto(path, overwrite=True)
