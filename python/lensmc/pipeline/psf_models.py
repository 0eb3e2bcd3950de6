"""PSF models that vary across the field: PSFEx files, PIFF files and FITS PSF grids.

Every model answers ``model.at(x, y, detector=None)`` with an oversampled PSF image at a
0-based pixel position of its exposure, in the conventions of
:class:`~lensmc.pipeline.inputs.PSFInput` (odd-sized, centred on the central pixel, unit sum,
oversampled by the integer ``model.oversampling``), and says where it is valid
(``model.valid(x, y)``). The single image and the callable of position
(:class:`~lensmc.pipeline.inputs.PSFInput`) are models too.

Pixel response. PSFEx fits, and PIFF's pixel-grid models, describe the *effective* PSF (the
optical PSF already convolved with the native pixel); lensmc's convolver would otherwise
apply the pixel a second time. Such a model says ``pixel_response = False`` and the
measurement then skips the convolver's pixel top-hat. PIFF's parametric models (Moffat,
Kolmogorov, optical) describe the PSF before the pixel and keep ``pixel_response = True``.

Resampling. A model whose native sampling is not a whole fraction of a pixel (PSFEx's
PSF_SAMP, e.g. 0.7 pixel) is resampled explicitly onto the requested integer oversampling
by :func:`resample_psf` (a Lanczos-5 interpolant, flux preserving).

Readers. PSFEx and PIFF files are read with the packages that define them (GalSim's
``galsim.des.DES_PSFEx`` and ``piff``): their formats evolve with those packages, and a
second reader of them would be a second place for the format to drift. Both are optional
dependencies (``pip install lensmc[psf]``): the measurement itself needs neither, and a
model that needs one says so with an :class:`~lensmc.errors.InvalidArgumentError` naming the
file when it is missing. The FITS grid needs only astropy and SciPy.

Files are read lazily and dropped when a model is pickled, so a model sent to worker
processes carries its path, not the loaded object.
"""

from __future__ import annotations

import math
import warnings
from typing import Optional, Tuple

import numpy as np
from astropy.io import fits

from ..errors import InvalidArgumentError

__all__ = ["PSFModel", "PSFExModel", "PIFFModel", "GridPSFModel", "PSFInvalidError",
           "resample_psf", "psf_moments", "load_psf_model", "DEFAULT_QUANTUM_TOLERANCE"]

#: The largest change of the PSF's ellipticity ε over a position quantum (see
#: :meth:`PSFModel.position_quantum`).
DEFAULT_QUANTUM_TOLERANCE = 1e-4

#: Bounds of a model's position quantum, in native pixels.
QUANTUM_RANGE = (0.5, 64.0)


class PSFInvalidError(Exception):
    """The PSF model is not usable at one position (outside its valid region, non-finite or
    of non-positive sum there): a per-object problem, flagged PSF_INVALID."""


class PSFModel:
    """A PSF that may vary with position on the exposure (and detector).

    Subclasses set ``oversampling`` (int), ``name`` (str) and ``pixel_response`` (bool:
    whether the measurement applies the native-pixel top-hat, i.e. the images are the PSF
    before the pixel) and implement :meth:`_evaluate` and, when the model has a valid region,
    :meth:`valid`.

    Attributes
    ----------
    image : None
        Only a fixed :class:`~lensmc.pipeline.inputs.PSFInput` has one.
    centre : None
        Images are centred on their central pixel.
    function : None
    varies : bool
        True: the measurement evaluates the model at each group's position.
    """

    image = None
    centre = None
    function = None
    varies = True
    pixel_response = True
    oversampling = 3
    name = "psf"

    @property
    def native_oversampling(self) -> Optional[float]:
        """Model pixels per native pixel as stored (None for a continuous profile); the
        images from :meth:`at` are at ``oversampling``."""
        return float(self.oversampling)

    def valid(self, x: float, y: float, detector: Optional[int] = None) -> bool:
        """Whether (x, y) (0-based pixels) is inside the region the model was fitted on."""
        return True

    def _evaluate(self, x: float, y: float, detector: Optional[int]) -> np.ndarray:
        raise NotImplementedError

    def at(self, x: float, y: float, detector: Optional[int] = None) -> np.ndarray:
        """The oversampled PSF image at 0-based pixel (x, y), normalised to unit sum.

        Raises
        ------
        PSFInvalidError
            Outside the valid region, or where the model gives non-finite values or a
            non-positive sum.
        """
        if not (math.isfinite(x) and math.isfinite(y)) or not self.valid(x, y, detector):
            raise PSFInvalidError(f"{self.name}: ({x:.1f}, {y:.1f}) is outside the model's "
                                  f"valid region")
        return checked_psf(self._evaluate(x, y, detector), self.name, x, y)

    def reference_image(self) -> Optional[np.ndarray]:
        """The PSF at the centre of the valid region (for stamp sizing), or None."""
        x, y = self.reference_position()
        try:
            return self.at(x, y)
        except PSFInvalidError:
            return None

    def reference_position(self) -> Tuple[float, float]:
        """A representative position (the centre of the valid region)."""
        return 0.0, 0.0

    def position_quantum(self, tolerance: float = DEFAULT_QUANTUM_TOLERANCE) -> float:
        """The step (native pixels) of the position grid the measurement evaluates this
        model on, so that moving by up to half a step in x and y changes the PSF's
        ellipticity ε by less than `tolerance`.

        Measured on the model: the gradient of ε (weighted moments, :func:`psf_moments`) by
        central differences over 64 pixels at 9 positions across the valid region; the
        quantum is ``tolerance / (max |∇ε|_1 / 2)``, i.e. the largest step whose half-step
        in x and y moves ε by less than `tolerance` at the steepest place, clipped to
        :data:`QUANTUM_RANGE` and rounded down to a multiple of 0.5 pixel. Cached.
        """
        cache = self.__dict__.setdefault("_quanta", {})
        if tolerance not in cache:
            cache[tolerance] = _measure_quantum(self, tolerance)
        return cache[tolerance]

    def sample_positions(self) -> np.ndarray:
        """A 3x3 grid of positions across the valid region (for the quantum)."""
        x, y = self.reference_position()
        return np.array([(x, y)])

    def __getstate__(self):
        state = dict(self.__dict__)
        state.pop("_loaded", None)  # reloaded from the file in the worker
        state.pop("_axes", None)  # a grid's reordered cube: rebuilt where it is used
        return state


def checked_psf(image, name: str, x: float, y: float) -> np.ndarray:
    """`image` as a float64 array of unit sum, or PSFInvalidError naming `name` and (x, y)."""
    image = np.asarray(image, dtype=np.float64)
    where = f"{name} at ({x:.1f}, {y:.1f})"
    if image.ndim != 2 or image.shape[0] % 2 == 0 or image.shape[1] % 2 == 0:
        raise PSFInvalidError(f"{where}: expected an odd-sized 2-D image, got {image.shape}")
    if not np.all(np.isfinite(image)):
        raise PSFInvalidError(f"{where}: non-finite PSF values")
    total = float(image.sum())
    if not total > 0.0:
        raise PSFInvalidError(f"{where}: PSF sums to {total:.3g}")
    return image / total


def _odd(n: float) -> int:
    k = int(math.ceil(n))
    return k if k % 2 else k + 1


def _periodic_sinc(t: np.ndarray, n: int) -> np.ndarray:
    """The Dirichlet kernel of an odd period n: exact interpolation of band-limited samples."""
    denominator = n * np.sin(np.pi * t / n)
    small = np.abs(denominator) < 1e-12
    out = np.sin(np.pi * t) / np.where(small, 1.0, denominator)
    return np.where(small, 1.0, out)


def resample_psf(image: np.ndarray, scale: float, oversampling: int,
                 size: Optional[int] = None) -> np.ndarray:
    """Resample a centred PSF image sampled every `scale` native pixels onto a grid of
    1/`oversampling` native pixels.

    Parameters
    ----------
    image : numpy.ndarray
        Odd-sized and square, centred on its central pixel; samples of the profile (PSFEx's
        convention), not pixel integrals.
    scale : float
        Native pixels per input pixel (PSFEx's PSF_SAMP, i.e. 1 / its oversampling).
    oversampling : int
        Output pixels per native pixel.
    size : int, optional
        Output side (odd); default: the largest odd side within the input's extent.

    Returns
    -------
    numpy.ndarray
        The resampled image, centred on its central pixel, scaled by ``1 / (scale *
        oversampling)^2`` so that it keeps the input's sum.

    Notes
    -----
    Band-limited (trigonometric) interpolation, separable in x and y: a PSF sampled above
    its Nyquist rate, as PSFEx samples it, is reproduced exactly up to its truncation at the
    image's edge, with no interpolant's smoothing. The input is zero-padded when the output
    reaches beyond it, so that the periodic interpolant does not wrap. When ``scale *
    oversampling == 1`` and the size is unchanged, the image is returned as is.
    """
    image = np.asarray(image, dtype=np.float64)
    if image.ndim != 2 or image.shape[0] != image.shape[1] or image.shape[0] % 2 == 0:
        raise InvalidArgumentError(f"image: must be square and odd-sized, got {image.shape}")
    if not (isinstance(scale, (int, float)) and scale > 0 and math.isfinite(scale)):
        raise InvalidArgumentError(f"scale: must be a positive number, got {scale!r}")
    oversampling = _check_oversampling(oversampling, "oversampling")
    ratio = scale * oversampling  # output pixels per input pixel
    if size is None:
        size = int(math.floor(image.shape[0] * ratio))
        size -= 1 - size % 2
    elif size % 2 == 0 or size < 1:
        raise InvalidArgumentError(f"size: must be a positive odd integer, got {size}")
    if abs(ratio - 1.0) < 1e-12 and size == image.shape[0]:
        return image.copy()
    n = image.shape[0]
    needed = int(math.ceil(size / ratio)) + 4  # input pixels spanned by the output, and some
    if needed > n:
        pad = (needed - n + 1) // 2
        image, n = np.pad(image, pad), n + 2 * pad
    x_out = (np.arange(size) - size // 2) / ratio  # output positions in input pixels
    weights = _periodic_sinc(x_out[:, None] - (np.arange(n) - n // 2)[None, :], n)
    return weights @ image @ weights.T / ratio ** 2


def psf_moments(image: np.ndarray, oversampling: int = 1,
                iterations: int = 30) -> Tuple[float, float, float]:
    """Adaptive (elliptical Gaussian-weighted) moments of a PSF image.

    Returns
    -------
    (e1, e2, size)
        The ε ellipticity ``(Q11 - Q22 + 2i Q12) / (Q11 + Q22 + 2 sqrt(det Q))`` of the
        weighted second moments Q, and ``det(Q)^(1/4)`` in native pixels. Non-finite for an
        image whose moments do not converge.
    """
    image = np.asarray(image, dtype=np.float64)
    ny, nx = image.shape
    y, x = np.mgrid[0:ny, 0:nx].astype(np.float64)
    flux = image.sum()
    cx, cy = (image * x).sum() / flux, (image * y).sum() / flux
    q = np.array([[4.0, 0.0], [0.0, 4.0]]) * oversampling ** 2
    for _ in range(iterations):
        dx, dy = x - cx, y - cy
        inv = np.linalg.inv(q)
        w = image * np.exp(-0.5 * (inv[0, 0] * dx * dx + 2 * inv[0, 1] * dx * dy
                                   + inv[1, 1] * dy * dy))
        s = w.sum()
        if not s > 0:
            return math.nan, math.nan, math.nan
        cx, cy = cx + (w * dx).sum() / s, cy + (w * dy).sum() / s
        dx, dy = x - cx, y - cy
        # The weighted moments of a Gaussian with a matched weight are half its own: x2.
        new = 2.0 * np.array([[(w * dx * dx).sum(), (w * dx * dy).sum()],
                              [(w * dx * dy).sum(), (w * dy * dy).sum()]]) / s
        if np.allclose(new, q, rtol=1e-10, atol=0):
            q = new
            break
        q = new
    det = np.linalg.det(q)
    if not det > 0:
        return math.nan, math.nan, math.nan
    denominator = q[0, 0] + q[1, 1] + 2.0 * math.sqrt(det)
    return ((q[0, 0] - q[1, 1]) / denominator, 2.0 * q[0, 1] / denominator,
            det ** 0.25 / oversampling)


def _measure_quantum(model: PSFModel, tolerance: float) -> float:
    step = 32.0  # half the central-difference baseline, native pixels
    steepest = 0.0
    for x, y in model.sample_positions():
        try:
            grads = []
            for dx, dy in ((step, 0.0), (0.0, step)):
                a = psf_moments(model.at(x + dx, y + dy), model.oversampling)[:2]
                b = psf_moments(model.at(x - dx, y - dy), model.oversampling)[:2]
                grads.append(np.subtract(a, b) / (2.0 * step))
        except PSFInvalidError:
            continue
        g = np.array(grads)  # rows d/dx, d/dy; columns e1, e2
        # Moving (q/2, q/2): |Δε| <= q/2 (|dε/dx| + |dε/dy|) per component.
        steepest = max(steepest, float(np.max(np.abs(g).sum(axis=0))))
    if not np.isfinite(steepest):
        return QUANTUM_RANGE[0]
    quantum = QUANTUM_RANGE[1] if steepest == 0.0 else 2.0 * tolerance / steepest
    quantum = min(max(quantum, QUANTUM_RANGE[0]), QUANTUM_RANGE[1])
    return math.floor(quantum * 2.0) / 2.0


def _require(module: str, what: str):
    try:
        return __import__(module)
    except ImportError:
        raise InvalidArgumentError(f"{what} needs the optional package {module!r}: "
                                   f"pip install 'lensmc[psf]'") from None


def _check_oversampling(value, name):
    try:
        ok = int(value) == value and value >= 1
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise InvalidArgumentError(f"{name}: oversampling must be a positive integer, got "
                                   f"{value!r}")
    return int(value)


class _BoxModel(PSFModel):
    """A model valid on a box of positions (0-based pixels)."""

    bounds: Tuple[float, float, float, float] = (-math.inf, math.inf, -math.inf, math.inf)

    def valid(self, x, y, detector=None):
        x0, x1, y0, y1 = self.bounds
        return x0 <= x <= x1 and y0 <= y <= y1

    def reference_position(self):
        x0, x1, y0, y1 = self.bounds
        return (0.5 * (x0 + x1), 0.5 * (y0 + y1)) if math.isfinite(x1 - x0 + y1 - y0) \
            else (0.0, 0.0)

    def sample_positions(self):
        x0, x1, y0, y1 = self.bounds
        if not math.isfinite(x1 - x0 + y1 - y0):
            return np.array([self.reference_position()])
        # Inside by the central-difference baseline so that every sample is valid.
        xs = np.linspace(x0 + 32.0, x1 - 32.0, 3) if x1 - x0 > 64 else [0.5 * (x0 + x1)]
        ys = np.linspace(y0 + 32.0, y1 - 32.0, 3) if y1 - y0 > 64 else [0.5 * (y0 + y1)]
        return np.array([(a, b) for b in ys for a in xs])


def _margin_box(xs, ys, margin):
    xs, ys = np.asarray(xs, dtype=np.float64), np.asarray(ys, dtype=np.float64)
    wx, wy = xs.max() - xs.min(), ys.max() - ys.min()
    return (float(xs.min() - margin * wx), float(xs.max() + margin * wx),
            float(ys.min() - margin * wy), float(ys.max() + margin * wy))


class PSFExModel(_BoxModel):
    """A PSFEx ``.psf`` file, evaluated with ``galsim.des.DES_PSFEx``.

    Parameters
    ----------
    path : str
    oversampling : int
        Output pixels per native pixel (default 3). The file's PSF_SAMP (native pixels per
        model pixel) is honoured by :func:`resample_psf` unless ``PSF_SAMP * oversampling``
        is 1.
    margin : float
        The valid region is the box of the fitted stars' positions (PSFEx's POLZERO ±
        POLSCAL/2) widened by `margin` times its width on each side (default 0.05): the
        polynomial is not trusted further out.

    Notes
    -----
    Only PSFEx's default context (one group, X_IMAGE and Y_IMAGE or their windowed forms) is
    supported, as GalSim reads it. PSFEx positions are 1-based; this model's are 0-based.
    PSFEx models the effective (pixel-convolved) PSF: ``pixel_response`` is False.
    """

    pixel_response = False

    def __init__(self, path, oversampling: int = 3, margin: float = 0.05):
        self.path, self.name = str(path), str(path)
        self.oversampling = _check_oversampling(oversampling, f"{path}")
        self.margin = float(margin)
        header = _psfex_header(self.path)
        try:
            self.sample = float(header["PSF_SAMP"])
            zero = (float(header["POLZERO1"]), float(header["POLZERO2"]))
            scale = (float(header["POLSCAL1"]), float(header["POLSCAL2"]))
            size = (int(header["PSFAXIS1"]), int(header["PSFAXIS2"]))
        except (KeyError, ValueError) as error:
            raise InvalidArgumentError(f"{path}: not a PSFEx file ({error})") from None
        if not (self.sample > 0 and size[0] == size[1]):
            raise InvalidArgumentError(f"{path}: PSF_SAMP {self.sample} or PSF size {size} "
                                       f"not supported (positive, square)")
        self.native_size = size[0]
        half = [0.5 * s * (1.0 + 2.0 * self.margin) for s in scale]
        # 1-based PSFEx positions to 0-based.
        self.bounds = (zero[0] - 1.0 - half[0], zero[0] - 1.0 + half[0],
                       zero[1] - 1.0 - half[1], zero[1] - 1.0 + half[1])
        self._loaded = None

    @property
    def native_oversampling(self) -> float:
        """Model pixels per native pixel in the file (1 / PSF_SAMP)."""
        return 1.0 / self.sample

    def _psfex(self):
        if self.__dict__.get("_loaded") is None:
            galsim = _require("galsim", f"{self.path}: reading a PSFEx file")
            import galsim.des  # noqa: F401  (the submodule is not imported by galsim)
            try:
                self._loaded = galsim.des.DES_PSFEx(self.path)
            except Exception as error:
                raise InvalidArgumentError(f"{self.path}: cannot be read as a PSFEx file "
                                           f"({error})") from None
        return self._loaded

    def _evaluate(self, x, y, detector):
        import galsim

        array = self._psfex().getPSFArray(galsim.PositionD(x + 1.0, y + 1.0))
        array = np.asarray(array, dtype=np.float64)
        if array.shape[0] % 2 == 0:  # PSFEx centres even sizes on pixel n/2: make it odd
            array = array[1:, 1:]
        return resample_psf(array, self.sample, self.oversampling)


def _psfex_header(path):
    try:
        with fits.open(path) as hdus:
            if len(hdus) < 2 or "POLNAXIS" not in hdus[1].header:
                raise InvalidArgumentError(f"{path}: not a PSFEx file (no POLNAXIS in HDU 1)")
            return hdus[1].header.copy()
    except (OSError, ValueError) as error:
        raise InvalidArgumentError(f"{path}: cannot be read as FITS ({error})") from None


class PIFFModel(_BoxModel):
    """A PIFF model file, evaluated with ``piff`` at each position and detector (chipnum).

    Parameters
    ----------
    path : str
    oversampling : int
        Output pixels per native pixel (default 3): the profile is drawn on the local WCS
        of the position divided by `oversampling`, in image coordinates.
    margin : float
        The valid region is the box of the stars PIFF kept in the file, widened by `margin`
        of its width on each side (default 0.05); with no stars in the file, everywhere.
    size : int
        Native-pixel side covered by the output image (default 25).

    Notes
    -----
    PIFF positions are GalSim's 1-based image positions; this model's are 0-based. A PIFF
    pixel-grid model describes the effective PSF (``pixel_response`` False); parametric
    models describe the PSF before the pixel.
    """

    def __init__(self, path, oversampling: int = 3, margin: float = 0.05, size: int = 25):
        self.path, self.name = str(path), str(path)
        self.oversampling = _check_oversampling(oversampling, f"{path}")
        self.margin, self.size = float(margin), int(size)
        self._loaded = None
        psf = self._piff()
        stars = getattr(psf, "stars", None) or []
        if stars:
            self.bounds = _margin_box([s.image_pos.x - 1.0 for s in stars],
                                      [s.image_pos.y - 1.0 for s in stars], self.margin)
        # The method of the profile: 'no_pixel' means it already includes the pixel.
        x, y = self.reference_position()
        _, method = psf.get_profile(x + 1.0, y + 1.0, **self._chip(None, psf))
        self.pixel_response = method != "no_pixel"

    @property
    def native_oversampling(self) -> Optional[float]:
        """None: PIFF gives a profile, drawn at ``oversampling`` directly."""
        return None

    def _piff(self):
        if self.__dict__.get("_loaded") is None:
            piff = _require("piff", f"{self.path}: reading a PIFF file")
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    self._loaded = piff.read(self.path)
            except Exception as error:
                raise InvalidArgumentError(f"{self.path}: cannot be read as a PIFF file "
                                           f"({error})") from None
        return self._loaded

    def chips(self) -> list:
        """The model's chip numbers (detectors), sorted."""
        return sorted(getattr(self._piff(), "wcs", {}) or {})

    @staticmethod
    def _chip(detector, psf):
        chips = list(getattr(psf, "wcs", {}) or {})
        if detector is None:
            return {"chipnum": chips[0]} if len(chips) == 1 else {}
        return {"chipnum": detector}

    def _evaluate(self, x, y, detector):
        import galsim

        psf = self._piff()
        chip = self._chip(detector, psf)
        profile, _ = psf.get_profile(x + 1.0, y + 1.0, **chip)
        chipnum = chip.get("chipnum", next(iter(psf.wcs)))
        local = psf.wcs[chipnum].jacobian(image_pos=galsim.PositionD(x + 1.0, y + 1.0))
        k = self.oversampling
        fine = galsim.JacobianWCS(local.dudx / k, local.dudy / k, local.dvdx / k,
                                  local.dvdy / k)
        n = _odd(self.size * k)
        # Drawn without a pixel either way: a 'no_pixel' profile already includes it.
        image = profile.drawImage(nx=n, ny=n, wcs=fine, method="no_pixel")
        return image.array


def _cubic_weights(nodes: np.ndarray, t: float) -> np.ndarray:
    """Weights of the nodes (increasing, evenly spaced) for Keys' cubic convolution at `t`.

    Catmull-Rom (a = -1/2) over the 4 nodes around `t`; beyond the first and last nodes a
    ghost node 3 f0 - 3 f1 + f2 keeps the third-order accuracy (Keys 1981). The weights
    are linear in the data and sum to 1, so unit-sum images interpolate to unit sum.
    """
    n = len(nodes)
    u = (t - nodes[0]) / (nodes[1] - nodes[0])
    i = int(min(max(np.floor(u), 0), n - 2))
    f = u - i
    local = np.array([(-f ** 3 + 2 * f ** 2 - f) / 2, (3 * f ** 3 - 5 * f ** 2 + 2) / 2,
                      (-3 * f ** 3 + 4 * f ** 2 + f) / 2, (f ** 3 - f ** 2) / 2])
    weights = np.zeros(n)
    for k, w in zip(range(i - 1, i + 3), local):
        if k < 0:
            weights[:3] += w * np.array([3.0, -3.0, 1.0])
        elif k >= n:
            weights[n - 3:] += w * np.array([1.0, -3.0, 3.0])
        else:
            weights[k] += w
    return weights


def _regular_axes(positions: np.ndarray) -> Optional[Tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(x nodes, y nodes, order) when the positions form a full, evenly spaced grid of at
    least 4 x 4 nodes (``order`` sorts the images row by row, y then x); else None."""
    xs, ys = np.unique(positions[:, 0]), np.unique(positions[:, 1])
    if len(xs) < 4 or len(ys) < 4 or len(xs) * len(ys) != len(positions):
        return None
    for nodes in (xs, ys):
        steps = np.diff(nodes)
        if np.ptp(steps) > 1e-9 * steps.mean():
            return None
    order = np.lexsort((positions[:, 0], positions[:, 1]))
    grid = positions[order].reshape(len(ys), len(xs), 2)
    if not (np.array_equal(grid[:, :, 0], np.tile(xs, (len(ys), 1)))
            and np.array_equal(grid[:, :, 1], np.tile(ys[:, None], (1, len(xs))))):
        return None
    return xs, ys, order


class GridPSFModel(PSFModel):
    """A FITS grid of PSF images at known positions, interpolated in position.

    File layout: a 3-D image HDU (N, n, n) of oversampled PSF images (odd n, centred,
    without the pixel response unless header PIXRESP = T, as the simulator's PSF files
    mark it) with header OVERSAMP, and a table HDU with
    columns X and Y, the 0-based pixel positions of the N images. On a full, evenly spaced
    grid of at least 4 x 4 nodes the interpolation is Keys' cubic convolution in x and y,
    whose error falls as the node spacing cubed: linear interpolation between nodes 32
    pixels apart over-corrected a varying PSF's anisotropy enough to leak -3e-3 to -6e-3
    of it into galaxy shapes (benchmarks/README.md, "PSF leakage"). Otherwise it is
    barycentric on the Delaunay triangulation of the positions. The valid region is the
    positions' convex hull (a regular grid's rectangle).

    Parameters
    ----------
    path : str
    oversampling : int, optional
        Overrides OVERSAMP.
    """

    def __init__(self, path, oversampling: Optional[int] = None):
        self.path, self.name = str(path), str(path)
        try:
            with fits.open(path) as hdus:
                cube = next((h for h in hdus if h.is_image and h.data is not None
                             and h.data.ndim == 3), None)
                table = next((h for h in hdus if isinstance(h, fits.BinTableHDU)), None)
                if cube is None or table is None:
                    raise InvalidArgumentError(f"{path}: a PSF grid needs a 3-D image HDU and "
                                               f"a table of X, Y positions")
                images = np.array(cube.data, dtype=np.float64)
                header = cube.header.copy()
                xs = np.array(table.data["X"], dtype=np.float64)
                ys = np.array(table.data["Y"], dtype=np.float64)
        except (OSError, ValueError, KeyError) as error:
            raise InvalidArgumentError(f"{path}: cannot be read as a PSF grid ({error})") \
                from None
        if oversampling is None:
            if "OVERSAMP" not in header:
                raise InvalidArgumentError(f"{path}: no OVERSAMP in the PSF cube's header; "
                                           f"give the oversampling")
            oversampling = header["OVERSAMP"]
        self.oversampling = _check_oversampling(oversampling, f"{path}")
        # PIXRESP says whether the images already include the pixel (T): then the
        # convolver must not apply it again.
        self.pixel_response = not bool(header.get("PIXRESP", False))
        if len(xs) != images.shape[0] or len(xs) < 3:
            raise InvalidArgumentError(f"{path}: {images.shape[0]} PSF images but {len(xs)} "
                                       f"positions (at least 3 needed)")
        if images.shape[1] % 2 == 0 or images.shape[1] != images.shape[2]:
            raise InvalidArgumentError(f"{path}: PSF images must be square and odd-sized, got "
                                       f"{images.shape[1:]}")
        if not (np.all(np.isfinite(xs)) and np.all(np.isfinite(ys))):
            raise InvalidArgumentError(f"{path}: non-finite PSF positions")
        self.images, self.positions = images, np.column_stack([xs, ys])
        self._loaded = None

    def _regular(self):
        """(x nodes, y nodes, images as a (ny, nx, n, n) cube) of a regular grid, else None;
        the cube is reordered once, not per evaluation."""
        if "_axes" not in self.__dict__:
            axes = _regular_axes(self.positions)
            if axes is not None:
                xs, ys, order = axes
                n = self.images.shape[1]
                axes = (xs, ys, self.images[order].reshape(len(ys), len(xs), n, n))
            self._axes = axes
        return self._axes

    def _interpolator(self):
        if self.__dict__.get("_loaded") is None:
            from scipy.interpolate import LinearNDInterpolator

            flat = self.images.reshape(len(self.images), -1)
            self._loaded = LinearNDInterpolator(self.positions, flat, fill_value=np.nan)
        return self._loaded

    def valid(self, x, y, detector=None):
        axes = self._regular()
        if axes is not None:
            xs, ys, _ = axes
            return bool(xs[0] <= x <= xs[-1] and ys[0] <= y <= ys[-1])
        interpolator = self._interpolator()
        return bool(interpolator.tri.find_simplex(np.array([[x, y]]))[0] >= 0)

    def reference_position(self):
        return tuple(float(v) for v in self.positions.mean(axis=0))

    def sample_positions(self):
        lo, hi = self.positions.min(axis=0), self.positions.max(axis=0)
        pad = np.minimum(32.0, 0.25 * (hi - lo))
        xs = np.linspace(lo[0] + pad[0], hi[0] - pad[0], 3)
        ys = np.linspace(lo[1] + pad[1], hi[1] - pad[1], 3)
        return np.array([(a, b) for b in ys for a in xs])

    def _evaluate(self, x, y, detector):
        n = self.images.shape[1]
        axes = self._regular()
        if axes is None:
            return self._interpolator()(np.array([[x, y]]))[0].reshape(n, n)
        xs, ys, cube = axes
        if not (xs[0] <= x <= xs[-1] and ys[0] <= y <= ys[-1]):
            return np.full((n, n), np.nan)  # outside: at() reports it
        wx, wy = _cubic_weights(xs, float(x)), _cubic_weights(ys, float(y))
        jy, ix = np.flatnonzero(wy), np.flatnonzero(wx)
        return np.einsum("j,i,jiab->ab", wy[jy], wx[ix], cube[np.ix_(jy, ix)])


def _kind(path) -> str:
    from .fits_files import open_fits

    try:
        with warnings.catch_warnings():
            # A damaged file opens with a warning and fewer HDUs: it then matches no kind.
            warnings.simplefilter("ignore")
            # Every header checked against the file's length: a truncated file is named so.
            with open_fits(path) as hdus:
                headers = [h.header for h in hdus]
                kinds = [(h.is_image, h.data.ndim if h.is_image and h.data is not None else 0)
                         for h in hdus]
    except (OSError, ValueError, TypeError) as error:
        raise InvalidArgumentError(f"{path}: cannot be read as FITS ({error})") from None
    if len(headers) > 1 and "POLNAXIS" in headers[1]:
        return "psfex"
    if any("PIFF_VERSION" in h for h in headers):  # PIFF stamps every HDU with it
        return "piff"
    if any(d == 3 for _, d in kinds):
        return "grid"
    if any(d == 2 for _, d in kinds):
        return "image"
    raise InvalidArgumentError(f"{path}: neither a PSF image, a PSF grid, a PSFEx nor a PIFF "
                               f"file")


def load_psf_model(path, oversampling: Optional[int] = None):
    """Read any PSF file lensmc knows, choosing the reader from its content.

    Parameters
    ----------
    path : str
        A FITS PSF image (:func:`~lensmc.pipeline.inputs.load_psf`), a FITS PSF grid
        (:class:`GridPSFModel`), a PSFEx ``.psf`` file (:class:`PSFExModel`) or a PIFF file
        (:class:`PIFFModel`).
    oversampling : int, optional
        For images and grids, overrides the header's OVERSAMP; for PSFEx and PIFF, the
        output oversampling (default 3).

    Returns
    -------
    PSFInput or PSFModel

    Raises
    ------
    InvalidArgumentError
        Naming the file, when it cannot be read or is none of these.
    """
    from .inputs import load_psf

    kind = _kind(path)
    if kind == "psfex":
        return PSFExModel(path, oversampling=3 if oversampling is None else oversampling)
    if kind == "piff":
        return PIFFModel(path, oversampling=3 if oversampling is None else oversampling)
    if kind == "grid":
        return GridPSFModel(path, oversampling=oversampling)
    return load_psf(path, oversampling=oversampling)
