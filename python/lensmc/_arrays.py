"""Conversion of user arrays at the boundary to what the C++ core expects.

astropy returns big-endian arrays, slicing returns non-contiguous views and users pass
integer or float32 images: all of these are converted here, once, to native-endian,
C-contiguous float64 copies. Complex, boolean, object and string arrays are rejected with an
error that names the argument, never silently reinterpreted.
"""

from typing import Any, Optional

import numpy as np
import numpy.typing as npt

from .errors import InvalidArgumentError

#: A float64 array, as handed to and returned by the C++ core.
FloatArray = npt.NDArray[np.float64]
#: A complex array (ellipticities and shears as e1 + i e2).
ComplexArray = npt.NDArray[np.complex128]


def to_array(value: Any, name: str, dtype: Optional[npt.DTypeLike] = None) -> npt.NDArray[Any]:
    """``np.asarray(value, dtype)``, with numpy's errors for ragged or non-numeric input
    re-raised as InvalidArgumentError naming the argument."""
    try:
        return np.asarray(value, dtype=dtype)
    except (ValueError, TypeError) as error:
        raise InvalidArgumentError(f"{name}: cannot be read as a numeric array ({error})") from None


def as_image(value: npt.ArrayLike, name: str, ndim: int = 2) -> FloatArray:
    """Return `value` as a native-endian, C-contiguous float64 array of `ndim` dimensions.

    Parameters
    ----------
    value : array_like
        The user's array.
    name : str
        The argument's name, used in error messages.
    ndim : int, optional
        Required number of dimensions.

    Returns
    -------
    numpy.ndarray
        A float64 array safe to hand to the C++ core (a copy when conversion was needed).

    Raises
    ------
    InvalidArgumentError
        If the array has the wrong number of dimensions, is empty, or is not real-valued.
    """
    array = to_array(value, name)
    if array.dtype.kind not in "iuf":
        raise InvalidArgumentError(
            f"{name}: expected a real-valued numeric array, got dtype {array.dtype}"
        )
    if array.ndim != ndim:
        raise InvalidArgumentError(f"{name}: expected a {ndim}-D array, got shape {array.shape}")
    if array.size == 0:
        raise InvalidArgumentError(f"{name}: array is empty")
    return np.ascontiguousarray(array, dtype=np.float64)


def as_jacobian(value: npt.ArrayLike, name: str = "jacobian") -> FloatArray:
    """Return a 2x2 local Jacobian [[du/dx, du/dy], [dv/dx, dv/dy]] (arcsec/pixel) as floats.

    Raises
    ------
    InvalidArgumentError
        If `value` is not a finite 2x2 real array.
    """
    array = as_image(value, name)
    if array.shape != (2, 2):
        raise InvalidArgumentError(f"{name}: expected a 2x2 matrix, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise InvalidArgumentError(f"{name}: entries must be finite")
    return array
