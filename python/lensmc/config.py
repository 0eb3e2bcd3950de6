"""Measurement configurations as plain dicts, through the schema the C++ structs declare.

Every config class (:class:`~lensmc.MeasureConfig` and its parts ``prior``, ``optimiser`` and
``sampler``) lists its fields in ``FIELDS``, a tuple of ``(name, kind, docstring)`` taken from
the C++ ``for_each_field`` schema. :func:`config_to_dict` and :func:`config_from_dict` walk
that schema, so the CONFIG header of a catalogue, the run fingerprint and any saved
configuration cover every field, and a field added in C++ appears here without a change.
"""

from __future__ import annotations

from typing import Any, Dict, Mapping, Optional

import numpy as np

from .errors import InvalidArgumentError
from .measure import MeasureConfig

__all__ = ["config_to_dict", "config_from_dict", "config_fields", "map_only_config"]


def config_fields(config_class: type) -> Dict[str, str]:
    """The fields of a config class and their docstrings, in schema order.

    Parameters
    ----------
    config_class : type
        ``MeasureConfig`` or one of its parts (``type(MeasureConfig().sampler)``, ...).

    Returns
    -------
    dict
        ``{field name: docstring}``.
    """
    return {name: doc for name, _, doc in config_class.FIELDS}


def config_to_dict(config: Any) -> Dict[str, Any]:
    """A config as nested dicts of JSON-ready values, one entry per schema field.

    Parameters
    ----------
    config : MeasureConfig or one of its parts

    Returns
    -------
    dict
        Nested configs become dicts, enums their names, arrays (nested) lists.
    """
    out: Dict[str, Any] = {}
    for name, kind, _ in type(config).FIELDS:
        value = getattr(config, name)
        if hasattr(type(value), "FIELDS"):
            value = config_to_dict(value)
        elif kind in ("vector", "matrix"):
            value = np.asarray(value).tolist()
        elif hasattr(type(value), "__members__"):
            value = value.name
        out[name] = value
    return out


def config_from_dict(values: Mapping[str, Any], config: Optional[Any] = None) -> Any:
    """The inverse of :func:`config_to_dict`; also a way to copy a config.

    Parameters
    ----------
    values : mapping
        Field values by name, nested configs as mappings, enums by name or value. Fields not
        given keep their values in `config`.
    config : config object, optional
        The config to fill in (modified and returned); a new ``MeasureConfig()`` by default.

    Returns
    -------
    The filled-in config.

    Raises
    ------
    InvalidArgumentError
        For a name that is not a field (naming it, with its path) or a value of the wrong
        type (naming the field).
    """
    config = MeasureConfig() if config is None else config
    _fill(config, values, "")
    return config


def _fill(config: Any, values: Mapping[str, Any], path: str) -> None:
    if not isinstance(values, Mapping):
        raise InvalidArgumentError(f"{path.rstrip('.') or 'values'}: expected a mapping of "
                                   f"field names to values, got {type(values).__name__}")
    fields = {name for name, _, _ in type(config).FIELDS}
    for name, value in values.items():
        if name not in fields:
            raise InvalidArgumentError(f"{path}{name}: not a field of "
                                       f"{type(config).__name__}")
        current = getattr(config, name)
        if hasattr(type(current), "FIELDS") and isinstance(value, Mapping):
            _fill(current, value, f"{path}{name}.")  # nested configs are live references
        else:
            setattr(config, name, value)


def map_only_config(config: Any) -> Any:
    """A copy of a ``MeasureConfig`` that stops at the MAP and keeps no chain (for the
    background correction's first pass and the self-calibration's realisations)."""
    copy = config_from_dict(config_to_dict(config))
    copy.map_only = True
    copy.keep_chain = False
    return copy
