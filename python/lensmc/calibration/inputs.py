"""Conversion and validation of catalogue columns handed to the calibration functions.

Catalogue columns arrive as astropy columns (often big-endian), lists, or complex arrays;
they are converted here once to native float64, with errors that name the argument.
"""

from __future__ import annotations

from typing import Optional

import numpy as np
import numpy.typing as npt

from .._arrays import FloatArray, to_array
from ..errors import InvalidArgumentError


def as_vector(value: npt.ArrayLike, name: str, length: Optional[int] = None) -> FloatArray:
    """Return `value` as a 1-D float64 array, optionally of a given length."""
    array = to_array(value, name)
    if array.dtype.kind not in "iuf":
        raise InvalidArgumentError(f"{name}: expected real numbers, got dtype {array.dtype}")
    if array.ndim != 1:
        raise InvalidArgumentError(f"{name}: expected a 1-D array, got shape {array.shape}")
    if length is not None and len(array) != length:
        raise InvalidArgumentError(f"{name}: expected {length} entries, got {len(array)}")
    return np.ascontiguousarray(array, dtype=np.float64)


def as_components(value: npt.ArrayLike, name: str, length: Optional[int] = None,
                  ) -> FloatArray:
    """Return a spin-2 quantity as an (N, 2) float64 array of its two components.

    Accepts either a complex 1-D array (ε1 + iε2, the paper's notation) or a real
    (N, 2) array.
    """
    array = to_array(value, name)
    if array.dtype.kind == "c":
        if array.ndim != 1:
            raise InvalidArgumentError(f"{name}: a complex array must be 1-D, got {array.shape}")
        array = np.stack([array.real, array.imag], axis=1)
    elif array.dtype.kind not in "iuf":
        raise InvalidArgumentError(f"{name}: expected real or complex numbers, got {array.dtype}")
    if array.ndim != 2 or array.shape[1] != 2:
        raise InvalidArgumentError(
            f"{name}: expected an (N, 2) array or a complex (N,) array, got shape {array.shape}"
        )
    if length is not None and len(array) != length:
        raise InvalidArgumentError(f"{name}: expected {length} rows, got {len(array)}")
    return np.ascontiguousarray(array, dtype=np.float64)


def as_weights(value: npt.ArrayLike, length: Optional[int]) -> FloatArray:
    """Return shear weights as a 1-D float64 array; they must be finite and non-negative."""
    weight = as_vector(value, "weight", length)
    if not np.all(np.isfinite(weight)):
        raise InvalidArgumentError("weight: must be finite")
    if np.any(weight < 0):
        raise InvalidArgumentError("weight: must be non-negative")
    return weight


def require_finite(array: FloatArray, name: str) -> None:
    """Raise unless every entry of `array` is finite."""
    if not np.all(np.isfinite(array)):
        raise InvalidArgumentError(f"{name}: must be finite where the weight is positive")
