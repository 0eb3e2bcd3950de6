"""Conversion of user scalars at the boundary: integers that are integers, reals that are
finite numbers, and an InvalidArgumentError naming the argument for anything else.

``int(value)`` would truncate 1.7 to 1, read "64" as 64 and overflow later in the bindings
as a TypeError; these helpers take only what converts faithfully.
"""

import math
import numbers
from typing import Any, List, Optional

import numpy as np

from .errors import InvalidArgumentError

__all__ = ["as_integer", "as_real", "as_integers"]


def _described(value: Any) -> str:
    text = repr(value)
    if len(text) > 60:
        text = text[:57] + "..."
    return f"{text} ({type(value).__name__})"


def as_integer(value: Any, name: str, minimum: Optional[int] = None,
               maximum: Optional[int] = None) -> int:
    """`value` as a Python int: an integer, or a float with an integral value.

    Parameters
    ----------
    value : Any
    name : str
        The argument's name, used in error messages.
    minimum, maximum : int, optional
        Inclusive bounds.

    Raises
    ------
    InvalidArgumentError
        For booleans, strings, non-integral or non-finite floats, other types and values
        out of the bounds.
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise InvalidArgumentError(f"{name}: must be an integer, got {_described(value)}")
    if isinstance(value, numbers.Integral):
        result = int(value)
    else:
        real = float(value)
        if not (math.isfinite(real) and real.is_integer()):
            raise InvalidArgumentError(f"{name}: must be an integer, got {_described(value)}")
        result = int(real)
    if minimum is not None and result < minimum:
        raise InvalidArgumentError(f"{name}: must be at least {minimum}, got {result}")
    if maximum is not None and result > maximum:
        raise InvalidArgumentError(f"{name}: must be at most {maximum}, got {result}")
    return result


def as_real(value: Any, name: str) -> float:
    """`value` as a finite float (integers accepted; booleans, strings, NaN and infinities
    are an InvalidArgumentError naming `name`)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise InvalidArgumentError(f"{name}: must be a real number, got {_described(value)}")
    real = float(value)
    if not math.isfinite(real):
        raise InvalidArgumentError(f"{name}: must be finite, got {real}")
    return real


def as_integers(values: Any, name: str, minimum: Optional[int] = None,
                maximum: Optional[int] = None) -> List[int]:
    """A sequence (or 1-d array) of integers, each through :func:`as_integer` as
    ``name[k]``."""
    if isinstance(values, (str, bytes)) or not hasattr(values, "__len__"):
        raise InvalidArgumentError(f"{name}: must be a sequence of integers, got "
                                   f"{_described(values)}")
    if isinstance(values, np.ndarray) and values.ndim != 1:
        raise InvalidArgumentError(f"{name}: must be one-dimensional, got shape {values.shape}")
    return [as_integer(v, f"{name}[{k}]", minimum, maximum) for k, v in enumerate(values)]
