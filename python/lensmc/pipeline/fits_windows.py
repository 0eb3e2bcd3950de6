"""Pixel maps read window by window from a FITS file, never whole.

A :class:`FitsWindow` stands for one 2-D image HDU of a file: it has a ``shape`` and a
``dtype`` and answers ``array[y0:y1, x0:x1]`` (and single pixels) by reading that window
only: one read per row of the window from a plain file (astropy's section reads, for
compressed files and other keys, do the same row by row with more overhead per row; see
:data:`MEMMAP`). It pickles as its path,
HDU and shape, so a run's inputs sent to a worker are a few hundred bytes per detector
whatever the size of the exposure, and the worker touches only the pixels its stamps need.
:func:`release_windows` closes the files (after each tile), so the memory a worker holds
follows its tile, not the exposures.

Each map kind turns the stored values into what the pipeline uses, window by window, in
the same way :class:`~.inputs.ExposureInput` does for whole arrays: ``image`` as float64;
``weight`` with non-finite or negative values as 0 (unusable); ``rms`` as the weight
1/rms^2 (0 where rms <= 0 or non-finite); ``mask`` non-zero = bad; ``good`` zero = bad;
``segmentation`` as int64.

The run fingerprint of a file map (:func:`file_digest`) hashes the path's file
size, the HDU's header and a sample of the data: 64 blocks of 64 KiB spread evenly over
the file (the whole file when it is smaller than that), so a changed file is refused on
resume without reading a 500 MB exposure. The modification time is left out on purpose:
a copied file resumes.
"""

from __future__ import annotations

import hashlib
import os
import threading
import warnings
from typing import Any, Dict, Optional, Tuple

import numpy as np
from astropy.io import fits

from ..errors import InvalidArgumentError

__all__ = ["FitsWindow", "MaskUnion", "release_windows", "file_digest", "fingerprint_view",
           "KINDS"]

#: Map kinds and the dtype of the windows they return.
KINDS = {"image": np.float64, "weight": np.float64, "rms": np.float64, "mask": np.bool_,
         "good": np.bool_, "segmentation": np.int64}

#: Whether files are memory-mapped. Not by default: astropy's section reads then seek and
#: read just the window's rows, while a mapped file keeps every page a window touched
#: resident until the whole map goes (500 objects on a 12k x 12k exposure: a 238 MB peak
#: mapped, 113 MB not; 2k x 2k: the same either way).
MEMMAP = False
_SAMPLE_BLOCKS = 64
_SAMPLE_BYTES = 1 << 16


class FitsWindow:
    """One image HDU of a FITS file, read by windows.

    Parameters
    ----------
    path : str
    hdu : int
        Index of the HDU in the file.
    shape : (int, int)
        (ny, nx) of the HDU's data, from its header.
    kind : str
        One of :data:`KINDS`.
    """

    def __init__(self, path: str, hdu: int, shape: Tuple[int, int], kind: str) -> None:
        if kind not in KINDS:
            raise InvalidArgumentError(f"kind: one of {sorted(KINDS)}, got {kind!r}")
        self.path, self.hdu, self.shape, self.kind = str(path), int(hdu), tuple(shape), kind
        self.dtype = np.dtype(KINDS[kind])
        self._file: Optional[fits.HDUList] = None
        self._fd: Optional[int] = None
        self._direct: Optional[tuple] = None
        self._lock = threading.Lock()

    ndim = 2

    def __getstate__(self) -> Dict[str, Any]:
        return {"path": self.path, "hdu": self.hdu, "shape": self.shape, "kind": self.kind}

    def __setstate__(self, state: Dict[str, Any]) -> None:
        self.__init__(state["path"], state["hdu"], state["shape"], state["kind"])

    def __repr__(self) -> str:
        return f"FitsWindow({self.path!r}, hdu={self.hdu}, shape={self.shape}, {self.kind})"

    def _open(self) -> None:
        """Open the file; for a plain (uncompressed) file also note where the HDU's data
        start and how they are stored, for direct row reads."""
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            self._file = fits.open(self.path, memmap=MEMMAP, lazy_load_hdus=True)
        hdu = self._file[self.hdu]
        header = hdu.header
        self._direct = None
        compressed = self._file._file.compression is not None
        if not compressed and not isinstance(hdu, fits.CompImageHDU):
            bitpix = int(header["BITPIX"])
            dtype = {8: ">u1", 16: ">i2", 32: ">i4", 64: ">i8", -32: ">f4", -64: ">f8"}[bitpix]
            self._direct = (int(self._file.fileinfo(self.hdu)["datLoc"]), np.dtype(dtype),
                            float(header.get("BSCALE", 1.0)), float(header.get("BZERO", 0.0)),
                            header.get("BLANK") if bitpix > 0 else None)
            self._fd = os.open(self.path, os.O_RDONLY)

    def _rows(self, ys: int, ye: int, xs: int, xe: int) -> np.ndarray:
        """Rows ys..ye-1, columns xs..xe-1 of a plain file: one read per row."""
        start, dtype, bscale, bzero, blank = self._direct
        ny, nx = self.shape
        width = xe - xs
        out = np.empty((max(ye - ys, 0), max(width, 0)), dtype=dtype)
        for k, y in enumerate(range(ys, ye)):
            offset = start + (y * nx + xs) * dtype.itemsize
            out[k] = np.frombuffer(os.pread(self._fd, width * dtype.itemsize, offset), dtype)
        if bscale == 1.0 and bzero == 0.0 and blank is None:
            return out
        # Scaled integers as astropy returns them (float), blanks as NaN.
        values = out.astype(np.float64) * bscale + bzero
        if blank is not None:
            values[out == int(blank)] = np.nan
        return values

    def _section(self, key):
        with self._lock:
            if self._file is None:
                self._open()
            if self._direct is not None:
                window = _window_key(key, self.shape)
                if window is not None:
                    ys, ye, xs, xe, squeeze = window
                    data = self._rows(ys, ye, xs, xe)
                    return data[0, 0] if squeeze else data
            # Anything else: astropy's section read.
            return np.asarray(self._file[self.hdu].section[key])

    def __getitem__(self, key):
        return self._convert(self._section(key))

    def __array__(self, dtype=None, copy=None):
        """The whole map (reads everything: for whole-image steps such as detection)."""
        whole = self[0:self.shape[0], 0:self.shape[1]]
        return whole if dtype is None else whole.astype(dtype)

    def _convert(self, raw: np.ndarray) -> np.ndarray:
        kind = self.kind
        if kind == "image":
            return raw.astype(np.float64)
        if kind == "weight":
            values = raw.astype(np.float64)
            return np.where(np.isfinite(values) & (values > 0), values, 0.0)
        if kind == "rms":
            values = raw.astype(np.float64)
            with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                return np.where(np.isfinite(values) & (values > 0), 1.0 / values**2, 0.0)
        if kind == "mask":
            return raw != 0
        if kind == "good":
            return raw == 0
        return raw.astype(np.int64)

    def release(self) -> None:
        """Close the file; the next read opens it again."""
        with self._lock:
            self._close()

    def _close(self) -> None:
        if getattr(self, "_file", None) is not None:
            self._file.close()
            self._file = None
        if getattr(self, "_fd", None) is not None:
            os.close(self._fd)
            self._fd = None

    def __del__(self) -> None:
        self._close()


def _window_key(key, shape):
    """(ys, ye, xs, xe, single pixel) of a key of two unit-step slices within `shape` or
    two integers; None for anything else."""
    if not (isinstance(key, tuple) and len(key) == 2):
        return None
    bounds, single = [], True
    for k, n in zip(key, shape):
        if isinstance(k, (int, np.integer)):
            k = int(k) + n if k < 0 else int(k)
            if not 0 <= k < n:
                return None
            bounds += [k, k + 1]
        elif isinstance(k, slice) and k.step in (None, 1):
            single = False
            start, stop, _ = k.indices(n)
            bounds += [start, max(stop, start)]
        else:
            return None
    if single is False and any(isinstance(k, (int, np.integer)) for k in key):
        return None  # a row or column: let astropy shape it
    return (*bounds, single)


class MaskUnion:
    """The union of two bad-pixel maps (a mask and a good-pixel mask), read by windows."""

    def __init__(self, a: Any, b: Any) -> None:
        self.a, self.b = a, b
        self.shape, self.dtype, self.ndim = tuple(a.shape), np.dtype(np.bool_), 2

    def __getitem__(self, key):
        return np.asarray(self.a[key]) | np.asarray(self.b[key])

    def __array__(self, dtype=None, copy=None):
        whole = np.asarray(self.a) | np.asarray(self.b)
        return whole if dtype is None else whole.astype(dtype)

    def release(self) -> None:
        for m in (self.a, self.b):
            if hasattr(m, "release"):
                m.release()


def release_windows(exposures) -> None:
    """Unmap every windowed map of `exposures` (a list of ExposureInput)."""
    for e in exposures:
        for name in ("image", "weight", "mask", "segmentation"):
            m = getattr(e, name, None)
            if hasattr(m, "release"):
                m.release()


def file_digest(m: Any) -> str:
    """A cheap digest of a windowed map's file (see the module notes); '' for MaskUnion
    parts it recurses into."""
    if isinstance(m, MaskUnion):
        return file_digest(m.a) + file_digest(m.b)
    digest = hashlib.sha256()
    size = os.path.getsize(m.path)
    digest.update(f"{m.kind}:{m.hdu}:{m.shape}:{size}".encode())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with fits.open(m.path, memmap=True, lazy_load_hdus=True) as hdus:
            digest.update(hdus[m.hdu].header.tostring().encode())
    with open(m.path, "rb") as f:
        if size <= _SAMPLE_BLOCKS * _SAMPLE_BYTES:
            digest.update(f.read())
        else:
            step = (size - _SAMPLE_BYTES) // (_SAMPLE_BLOCKS - 1)
            for k in range(_SAMPLE_BLOCKS):
                f.seek(k * step)
                digest.update(f.read(_SAMPLE_BYTES))
    return digest.hexdigest()


def _is_windowed(m: Any) -> bool:
    return isinstance(m, (FitsWindow, MaskUnion))


def fingerprint_view(exposure: Any) -> Any:
    """What the run fingerprint hashes of an exposure: the exposure itself when
    its maps are in memory; for maps read by windows, a stand-in whose maps are the
    digests of their files (:func:`file_digest`) and whose name carries the shape."""
    if not _is_windowed(exposure.image):
        return exposure
    from types import SimpleNamespace

    def digest(m):
        if m is None:
            return None
        return np.frombuffer(file_digest(m).encode(), dtype=np.uint8)

    return SimpleNamespace(
        name=f"{exposure.name} {exposure.image.shape} frame={exposure.frame}",
        image=digest(exposure.image), weight=digest(exposure.weight),
        mask=digest(exposure.mask), segmentation=digest(exposure.segmentation),
        zero_point=exposure.zero_point, gain=exposure.gain,
        exposure_time=exposure.exposure_time, bias=exposure.bias)
