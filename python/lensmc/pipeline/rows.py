"""Catalogue rows from the engine's per-object results (the columns are in :mod:`.catalogue`).

A row is a dict keyed by column name. The engine's fields are mapped by :func:`fill_row`;
:func:`finish_row` adds what the pipeline knows (exposures used, stamp size, coverage, the
flags); :func:`flag_rows` marks the rows of a group that could not be measured.
"""

from __future__ import annotations

from typing import Any, Dict, List, Mapping

import numpy as np

from ..measure import MEASUREMENT_FLAGS
from .catalogue import PIPELINE_FLAGS

__all__ = ["KEY_COLUMNS", "fill_row", "finish_row", "flag_rows", "plain_row"]

Row = Dict[str, Any]

#: Output columns that must be finite in a row without flags.
KEY_COLUMNS = ("G1", "G2", "E_VAR", "RE", "FLUX", "SNR", "SHEAR_WEIGHT", "SHEAR_WEIGHT_KIDS")


def fill_row(row: Row, m: Mapping[str, Any], catalogue: Mapping[str, np.ndarray], i: int,
             zero_point: float) -> None:
    """Copy the engine's result `m` for catalogue row `i` into `row` (in place)."""
    dec0 = catalogue["dec"][i]
    row["RA"] = (catalogue["ra"][i] - m["du"] / 3600.0 / np.cos(np.radians(dec0))) % 360.0
    row["DEC"] = dec0 + m["dv"] / 3600.0
    cov = np.asarray(m["e_covariance"])
    flux = m["flux"]
    positive = bool(np.isfinite(flux) and flux > 0)
    row.update(
        G1=m["e1"], G2=m["e2"], E1_VAR=cov[0, 0], E2_VAR=cov[1, 1], E1E2_COVAR=cov[0, 1],
        E_VAR=m["e_var"], SHEAR_WEIGHT=m["weight"], SHEAR_WEIGHT_KIDS=m["weight_kids"],
        RE=m["re"], DELTA_RA=m["du"], DELTA_DEC=m["dv"], FLUX=flux, FLUX_DISC=m["flux_disc"],
        FLUX_BULGE=m["flux_bulge"],
        MAGNITUDE=-2.5 * np.log10(flux) + zero_point if positive else np.nan,
        BULGE_FRAC=m["bulge_fraction"], SNR=m["snr"],
        CHI2=m["chi2"] / m["dof"] if m["dof"] > 0 else np.nan, DOF=m["dof"],
        CHI2_BKG=(m["chi2_background"] / m["dof_background"]
                  if m["dof_background"] > 0 else np.nan),
        DOF_BKG=m["dof_background"], GAL_PVALUE=m["ftest_pvalue"], ACCEPTANCE=m["acceptance"],
        G1_MAP=m["map"][0], G2_MAP=m["map"][1], RE_MAP=m["map"][2],
        LIKELIHOOD_CALLS=m["likelihood_calls"],
    )
    if not positive:
        row["FIT_FLAGS"] |= PIPELINE_FLAGS["NO_FLUX"]
    tau, ess = np.asarray(m["autocorrelation_time"]), np.asarray(m["effective_samples"])
    if tau.size >= 2:
        row.update(TAU_E1=tau[0], TAU_E2=tau[1], ESS_E1=ess[0], ESS_E2=ess[1])


def finish_row(row: Row, engine_flags: int, extra_flags: int, exposures_used: int,
               exposures_total: int, stamp_size: int, unmasked_fraction: float) -> None:
    """The pipeline's columns and flags of a measured row (in place): NEXP, STAMP_SIZE,
    UNMASKED_FRACTION, the engine's and the task's flags, PARTIAL_COVERAGE when some
    exposure had no usable stamp, and NON_FINITE for an unflagged row with a non-finite
    key column."""
    row["NEXP"] = exposures_used
    row["STAMP_SIZE"] = stamp_size
    row["UNMASKED_FRACTION"] = unmasked_fraction
    row["FIT_FLAGS"] |= int(engine_flags) | extra_flags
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
