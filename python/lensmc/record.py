"""The measurement record: every field of a measured object, every catalogue column and every
flag, as the library declares them once (``measurement_record.hpp`` and ``flags.hpp``).

:data:`FIELDS` is the whole table. Engine fields carry a ``key`` of the dict
:func:`lensmc.measure_group` returns; fields with a ``column`` are catalogue columns, in
catalogue order (:data:`COLUMNS`). Columns with source ``"pipeline"`` (ids, sky positions,
magnitude, stamp facts and the combined FIT_FLAGS) are filled by the catalogue pipeline,
through :func:`row_from_measurement`; the rest are copied from the engine's dict. Flags:
:data:`FLAGS`, with the engine's (bits 0-15) and the pipeline's (bits 16 and up) by name in
:data:`ENGINE_FLAGS`, :data:`PIPELINE_FLAGS` and :data:`ALL_FLAGS`.
"""

from typing import Dict, Mapping, NamedTuple, Optional, Tuple

import numpy as np

from .measure import (FLAG_TABLE, FLAGS_VERSION, MEASUREMENT_RECORD, PIPELINE_FLAGS_VERSION,
                      empty_measurement)

__all__ = ["Field", "Column", "Flag", "FIELDS", "COLUMNS", "RESULT_KEYS", "FLAGS",
           "ENGINE_FLAGS", "PIPELINE_FLAGS", "ALL_FLAGS", "FLAGS_VERSION", "METACAL_COLUMNS",
           "SELFCAL_COLUMNS",
           "PIPELINE_FLAGS_VERSION", "empty_row", "row_from_measurement"]


class Field(NamedTuple):
    """One entry of the record table.

    Attributes
    ----------
    key : str or None
        Key in the result dict of :func:`lensmc.measure_group` (None: pipeline column).
    column : str or None
        Catalogue column (None: only in the result dict).
    dtype : str
        numpy dtype code ("f8", "i8", "i4", "u8", "u4").
    unit : str
        astropy unit string ("" when dimensionless).
    description : str
    owner : {"engine", "pipeline"}
    kind : {"real", "integer", "structured"}
        Structured fields are arrays (or the unsigned engine id).
    """

    key: Optional[str]
    column: Optional[str]
    dtype: str
    unit: str
    description: str
    owner: str
    kind: str


class Column(NamedTuple):
    """A catalogue column: name, dtype, unit, description, who fills it and from which key."""

    name: str
    dtype: str
    unit: str
    description: str
    source: str
    key: Optional[str]


class Flag(NamedTuple):
    """A bit of FIT_FLAGS: name, bit value, who sets it ("engine" or "pipeline"), meaning."""

    name: str
    bit: int
    owner: str
    description: str


def _field(entry: Mapping) -> Field:
    values = dict(entry)
    values["key"] = values["key"] or None
    values["column"] = values["column"] or None
    return Field(**values)


#: The whole record table, in catalogue column order.
FIELDS: Tuple[Field, ...] = tuple(_field(entry) for entry in MEASUREMENT_RECORD)
#: The catalogue's columns, in order.
COLUMNS: Tuple[Column, ...] = tuple(
    Column(f.column, f.dtype, f.unit, f.description, f.owner, f.key)
    for f in FIELDS if f.column)
#: The keys of a :func:`lensmc.measure_group` result.
RESULT_KEYS: Tuple[str, ...] = tuple(f.key for f in FIELDS if f.key)
#: Every flag, engine flags first.
FLAGS: Tuple[Flag, ...] = tuple(Flag(**dict(entry)) for entry in FLAG_TABLE)
#: Bits of the engine's flags (0-15), by name.
ENGINE_FLAGS: Dict[str, int] = {f.name: f.bit for f in FLAGS if f.owner == "engine"}
#: Bits of the pipeline's flags (16 and up), by name.
PIPELINE_FLAGS: Dict[str, int] = {f.name: f.bit for f in FLAGS if f.owner == "pipeline"}
#: Every flag's bit, by name (the catalogue's FLAGS header card).
ALL_FLAGS: Dict[str, int] = {f.name: f.bit for f in FLAGS}

#: The metacalibration columns (pipeline-owned; NaN unless the run calibrates with metacal).
METACAL_COLUMNS: Tuple[str, ...] = tuple(c.name for c in COLUMNS
                                         if c.name.startswith("METACAL_"))
#: The self-calibration columns (pipeline-owned; NaN, SELFCAL_NREAL 0, unless the run
#: self-calibrates: :mod:`lensmc.self_calibration`).
SELFCAL_COLUMNS: Tuple[str, ...] = tuple(c.name for c in COLUMNS
                                         if c.name.startswith("SELFCAL_"))


def _unfilled(column: Column):
    return np.nan if column.dtype.startswith("f") else 0


def empty_row(object_id: int, group_id: int, group_size: int) -> dict:
    """A catalogue row for an object that could not be measured.

    Engine columns hold the values of an empty measurement (NaN estimates, zero weights and
    counts), pipeline columns NaN or 0, FIT_FLAGS 0 (the caller sets the reason).

    Parameters
    ----------
    object_id, group_id, group_size : int
        The object's catalogue id, its group and the group's size.

    Returns
    -------
    dict
        Every column of :data:`COLUMNS`, by name, in order.
    """
    empty = empty_measurement()
    row = {c.name: (empty[c.key] if c.source == "engine" else _unfilled(c)) for c in COLUMNS}
    row.update(OBJECT_ID=int(object_id), GROUP_ID=int(group_id), GROUP_SIZE=int(group_size))
    return row


def row_from_measurement(measurement: Mapping, *, object_id: int, group_id: int,
                         group_size: int, ra: float, dec: float, zero_point: float, nexp: int,
                         stamp_size: int, unmasked_fraction: float, flags: int = 0,
                         metacal: Optional[Mapping[str, float]] = None) -> dict:
    """The catalogue row of one measured object.

    Parameters
    ----------
    measurement : mapping
        One result dict of :func:`lensmc.measure_group`.
    object_id, group_id, group_size : int
        The object's catalogue id, its friend-of-friend group and the group's size.
    ra, dec : float
        The object's nominal position (degrees), from which the fitted offsets (du along -RA,
        dv along Dec, arcsec) are measured.
    zero_point : float
        Zero point of the fluxes (e-/s) for MAGNITUDE.
    nexp : int
        Exposures with a usable stamp.
    stamp_size : int
        Side of the stamps, pixels.
    unmasked_fraction : float
        Mean usable fraction of the stamps.
    flags : int
        Pipeline flags to add to the engine's (NO_FLUX is added here when the fitted flux is
        not positive).
    metacal : mapping, optional
        Values of the METACAL_* columns (:data:`METACAL_COLUMNS`) by name; those not given
        are NaN (the run does not calibrate, or the response failed).

    Returns
    -------
    dict
        Every column of :data:`COLUMNS`, by name, in order.
    """
    du, dv, flux = measurement["du"], measurement["dv"], measurement["flux"]
    positive = bool(np.isfinite(flux) and flux > 0)
    fit_flags = int(measurement["flags"]) | int(flags)
    if not positive:
        fit_flags |= PIPELINE_FLAGS["NO_FLUX"]
    pipeline = {
        "OBJECT_ID": int(object_id),
        "GROUP_ID": int(group_id),
        "GROUP_SIZE": int(group_size),
        # Small-offset tangent plane: u along -RA, v along Dec.
        "RA": (ra - du / 3600.0 / np.cos(np.radians(dec))) % 360.0,
        "DEC": dec + dv / 3600.0,
        "MAGNITUDE": -2.5 * np.log10(flux) + zero_point if positive else np.nan,
        "NEXP": int(nexp),
        "STAMP_SIZE": int(stamp_size),
        "UNMASKED_FRACTION": float(unmasked_fraction),
        "FIT_FLAGS": fit_flags,
    }
    pipeline.update({name: np.nan for name in METACAL_COLUMNS})
    # Filled after the fit by the self-calibration, if the run asks for it.
    pipeline.update({c.name: _unfilled(c) for c in COLUMNS if c.name in SELFCAL_COLUMNS})
    if metacal:
        unknown = set(metacal) - set(METACAL_COLUMNS)
        if unknown:
            raise KeyError(f"not metacal columns: {sorted(unknown)}")
        pipeline.update({name: float(value) for name, value in metacal.items()})
    # A pipeline column added to the table without a value here fails loudly (KeyError).
    return {c.name: (measurement[c.key] if c.source == "engine" else pipeline[c.name])
            for c in COLUMNS}
