"""Catalogue rows from the engine's per-object results (the columns are in :mod:`.catalogue`).

A row is a dict keyed by column name. :func:`measured_row` maps the engine's fields and the
pipeline's through the record table (:mod:`lensmc.record`) and adds the pipeline's checks;
:func:`flag_rows` marks the rows of a group that could not be measured.
"""

from __future__ import annotations

from typing import Any, Dict, List, Mapping

import numpy as np

from ..measure import MEASUREMENT_FLAGS
from ..record import row_from_measurement
from .catalogue import PIPELINE_FLAGS

__all__ = ["KEY_COLUMNS", "finish_row", "measured_row", "flag_rows", "plain_row"]

Row = Dict[str, Any]

#: Output columns that must be finite in a row without flags.
KEY_COLUMNS = ("G1", "G2", "E_VAR", "RE", "FLUX", "SNR", "SHEAR_WEIGHT", "SHEAR_WEIGHT_KIDS")


def measured_row(m: Mapping[str, Any], catalogue: Mapping[str, np.ndarray], i: int,
                 group_id: int, group_size: int, zero_point: float, extra_flags: int,
                 exposures_used: int, exposures_total: int, stamp_size: int,
                 unmasked_fraction: float) -> Row:
    """The row of catalogue object `i` from the engine's result `m`: every column through
    the record table (:func:`lensmc.record.row_from_measurement`), then the pipeline's
    checks (:func:`finish_row`)."""
    row = row_from_measurement(
        m, object_id=int(catalogue["id"][i]), group_id=group_id, group_size=group_size,
        ra=catalogue["ra"][i], dec=catalogue["dec"][i], zero_point=zero_point,
        nexp=exposures_used, stamp_size=stamp_size, unmasked_fraction=unmasked_fraction,
        flags=extra_flags)
    finish_row(row, exposures_used, exposures_total)
    return row


def finish_row(row: Row, exposures_used: int, exposures_total: int) -> None:
    """The pipeline's checks of a measured row (in place): PARTIAL_COVERAGE when some
    exposure had no usable stamp, and NON_FINITE for an unflagged row with a non-finite
    key column."""
    if exposures_used < exposures_total:
        row["FIT_FLAGS"] |= PIPELINE_FLAGS["PARTIAL_COVERAGE"]
    if row["FIT_FLAGS"] == 0 and not all(np.isfinite(row[k]) for k in KEY_COLUMNS):
        row["FIT_FLAGS"] |= MEASUREMENT_FLAGS["NON_FINITE"]


def flag_rows(rows: List[Row], flags: int, stamp_size: int | None = None) -> None:
    """Set FIT_FLAGS (replacing it) on rows that were not measured; optionally STAMP_SIZE."""
    for r in rows:
        r["FIT_FLAGS"] = flags
        if stamp_size is not None:
            r["STAMP_SIZE"] = stamp_size


def plain_row(row: Row) -> Row:
    """The row with numpy scalars as Python numbers (for JSON and for pickling small)."""
    return {k: (v.item() if hasattr(v, "item") else v) for k, v in row.items()}
