"""The output catalogue: Euclid LensMC measurement-table column names where one exists, the
flag definitions and the configuration in the header; FITS binary table or HDF5."""

import json

import numpy as np
from astropy.table import Table

from .. import __version__
from ..measure import FLAGS_VERSION, MEASUREMENT_FLAGS

__all__ = ["PIPELINE_FLAGS", "ALL_FLAGS", "COLUMNS", "empty_row", "build_table", "write_catalogue"]

#: Flags set by the pipeline around the C++ engine (bits 16 and up).
PIPELINE_FLAGS = {
    "OFF_IMAGE": 1 << 16,        # no exposure has a usable stamp at the position
    "GROUP_TOO_LARGE": 1 << 17,  # the group exceeded max_group_size: measured alone, masked
    "MEASUREMENT_ERROR": 1 << 18,  # the engine raised; see the log
    "PARTIAL_COVERAGE": 1 << 19,   # some exposures had no usable stamp
}
ALL_FLAGS = {**MEASUREMENT_FLAGS, **PIPELINE_FLAGS}

#: (name, dtype, unit, description) of every output column.
COLUMNS = [
    ("OBJECT_ID", "i8", "", "input object id"),
    ("GROUP_ID", "i8", "", "friend-of-friend group"),
    ("GROUP_SIZE", "i4", "", "objects in the group"),
    ("RA", "f8", "deg", "fitted right ascension"),
    ("DEC", "f8", "deg", "fitted declination"),
    ("G1", "f8", "", "posterior-mean ellipticity e1 (tangent plane, (-RA, Dec))"),
    ("G2", "f8", "", "posterior-mean ellipticity e2"),
    ("E1_VAR", "f8", "", "variance of e1"),
    ("E2_VAR", "f8", "", "variance of e2"),
    ("E1E2_COVAR", "f8", "", "covariance of e1 and e2"),
    ("E_VAR", "f8", "", "C_e = (C11 + C22) / 2"),
    ("SHEAR_WEIGHT", "f8", "", "1 / (C_e + sigma_e^2), 0 for stars (RE <= cut)"),
    ("SHEAR_WEIGHT_KIDS", "f8", "", "lensfit-style weight variant"),
    ("RE", "f8", "arcsec", "disc scale length (semi-major)"),
    ("DELTA_RA", "f8", "arcsec", "fitted offset along -RA (u)"),
    ("DELTA_DEC", "f8", "arcsec", "fitted offset along Dec (v)"),
    ("FLUX", "f8", "", "total flux, e-/s"),
    ("FLUX_DISC", "f8", "", "disc flux, e-/s"),
    ("FLUX_BULGE", "f8", "", "bulge flux, e-/s"),
    ("MAGNITUDE", "f8", "mag", "-2.5 log10 FLUX + ZP"),
    ("BULGE_FRAC", "f8", "", "bulge flux fraction"),
    ("SNR", "f8", "", "signal-to-noise ratio of the fitted model"),
    ("CHI2", "f8", "", "chi^2 / dof of the group model"),
    ("DOF", "i8", "", "degrees of freedom"),
    ("CHI2_BKG", "f8", "", "background chi^2 / dof"),
    ("DOF_BKG", "i8", "", "background degrees of freedom"),
    ("GAL_PVALUE", "f8", "", "F-test p-value of chi^2 against the background"),
    ("ACCEPTANCE", "f8", "", "MCMC acceptance rate"),
    ("TAU_E1", "f8", "", "autocorrelation time of the e1 chain"),
    ("TAU_E2", "f8", "", "autocorrelation time of the e2 chain"),
    ("ESS_E1", "f8", "", "effective sample size of e1"),
    ("ESS_E2", "f8", "", "effective sample size of e2"),
    ("G1_MAP", "f8", "", "maximum-posterior e1"),
    ("G2_MAP", "f8", "", "maximum-posterior e2"),
    ("RE_MAP", "f8", "arcsec", "maximum-posterior RE"),
    ("LIKELIHOOD_CALLS", "i8", "", "likelihood evaluations for the group"),
    ("NEXP", "i4", "", "exposures with a usable stamp"),
    ("STAMP_SIZE", "i4", "pixel", "side of the stamps"),
    ("UNMASKED_FRACTION", "f8", "", "mean usable fraction of the stamps"),
    ("FIT_FLAGS", "i8", "", "bit flags, see the FLAGS header card"),
]


def empty_row(object_id, group_id, group_size):
    """A row with NaN/0 values, for objects that could not be measured."""
    row = {}
    for name, dtype, _, _ in COLUMNS:
        row[name] = np.nan if dtype == "f8" else 0
    row.update(OBJECT_ID=int(object_id), GROUP_ID=int(group_id), GROUP_SIZE=int(group_size),
               SHEAR_WEIGHT=0.0, SHEAR_WEIGHT_KIDS=0.0)
    return row


def build_table(rows, config_summary=None):
    """An astropy Table from per-object dicts, with units, descriptions and the header keys."""
    table = Table()
    for name, dtype, unit, description in COLUMNS:
        table[name] = np.array([r[name] for r in rows], dtype=dtype)
        if unit:
            table[name].unit = unit
        table[name].description = description
    table.meta["LENSMCV"] = __version__
    table.meta["FLAGSVER"] = FLAGS_VERSION
    # Flag names and bits as one JSON card (FITS keys are limited to 8 characters).
    table.meta["FLAGS"] = json.dumps(ALL_FLAGS)
    if config_summary:
        table.meta["CONFIG"] = json.dumps(config_summary)
    return table


def write_catalogue(table, path):
    """Write a FITS binary table (``.fits``) or HDF5 (``.h5``/``.hdf5``)."""
    path = str(path)
    if path.endswith((".h5", ".hdf5")):
        table.write(path, path="measurements", overwrite=True, serialize_meta=True)
    else:
        table.write(path, overwrite=True)
