"""The output catalogue: Euclid LensMC measurement-table column names where one exists, the
flag definitions and the configuration in the header; FITS binary table or HDF5, with the
MCMC chains optionally in a second table (FITS extension ``CHAINS``, HDF5 path ``chains``).

The columns and flags come from the library's record table (:mod:`lensmc.record`). Flags
(FIT_FLAGS) combine the engine's (:data:`lensmc.MEASUREMENT_FLAGS`, bits 0-15) with the
pipeline's (:data:`PIPELINE_FLAGS`, bits 16 and up); the FLAGS header card lists every
name and bit as JSON, FLAGSVER the engine's version of the definitions and PFLAGVER the
pipeline's. A row with FIT_FLAGS = 0 has finite G1, G2, E_VAR, RE, FLUX, SNR and weights;
with ``map_only`` the MCMC diagnostics (ACCEPTANCE, TAU_*, ESS_*) are NaN by construction.
FITS has no unit for electrons: the flux columns' unit (electron / s) is in the FLUXUNIT
header card there; HDF5 keeps the units on the columns.
"""

import json

import numpy as np
from astropy.table import Table

from .. import __version__, record
from ..errors import InvalidArgumentError
from ..output_files import atomic_output
from ..record import ALL_FLAGS, FLAGS_VERSION, PIPELINE_FLAGS, PIPELINE_FLAGS_VERSION, empty_row
from ..measure import PARAMETER_NAMES

__all__ = ["PIPELINE_FLAGS", "PIPELINE_FLAGS_VERSION", "ALL_FLAGS", "COLUMNS", "CHAIN_COLUMNS",
           "empty_row", "build_table", "build_chain_table", "write_catalogue",
           "read_catalogue_file", "catalogue_format"]

# PIPELINE_FLAGS (bits 16 and up), ALL_FLAGS, their versions and empty_row come from the
# library's record and flag tables (lensmc.record); nothing here lists them again.

#: (name, dtype, unit, description) of every output column, from the record table.
COLUMNS = [(c.name, c.dtype, c.unit, c.description) for c in record.COLUMNS]


#: Columns of the chains table: one row per kept sample of each object. The fluxes are
#: sampled only in joint (group) fits; single objects' are marginalised (NaN here).
CHAIN_COLUMNS = [
    ("OBJECT_ID", "i8", "", "input object id"),
    ("STEP", "i4", "", "index of the kept sample"),
    ("E1", "f8", "", "ellipticity e1"),
    ("E2", "f8", "", "ellipticity e2"),
    ("RE", "f8", "arcsec", "disc scale length"),
    ("DELTA_RA", "f8", "arcsec", "offset along -RA (u)"),
    ("DELTA_DEC", "f8", "arcsec", "offset along Dec (v)"),
    ("FLUX_DISC", "f8", "electron / s", "disc flux (groups only)"),
    ("FLUX_BULGE", "f8", "electron / s", "bulge flux (groups only)"),
]


def build_table(rows, config_summary=None):
    """An astropy Table from per-object dicts, with units, descriptions and the header keys."""
    table = Table()
    for name, dtype, unit, description in COLUMNS:
        table[name] = np.array([r[name] for r in rows], dtype=dtype)
        if unit:
            table[name].unit = unit
        table[name].description = description
    _header(table, config_summary)
    return table


def _header(table, config_summary):
    table.meta["LENSMCV"] = __version__
    table.meta["FLAGSVER"] = FLAGS_VERSION
    table.meta["PFLAGVER"] = PIPELINE_FLAGS_VERSION
    # Flag names and bits as one JSON card (FITS keys are limited to 8 characters).
    table.meta["FLAGS"] = json.dumps(ALL_FLAGS)
    if config_summary:
        table.meta["CONFIG"] = json.dumps(config_summary, sort_keys=True)


def build_chain_table(chains, object_ids):
    """The chains table from {object id: (n_samples, 5 or 7) array}, in `object_ids` order.

    Objects without a chain (not sampled, flagged) have no rows.
    """
    blocks = {name: [] for name, *_ in CHAIN_COLUMNS}
    for object_id in object_ids:
        chain = chains.get(int(object_id))
        if chain is None:
            continue
        chain = np.asarray(chain, dtype=np.float64).reshape(len(chain), -1)
        if chain.size == 0:
            continue
        steps = len(chain)
        full = np.full((steps, len(PARAMETER_NAMES)), np.nan)
        full[:, :chain.shape[1]] = chain[:, :len(PARAMETER_NAMES)]
        blocks["OBJECT_ID"].append(np.full(steps, int(object_id), dtype=np.int64))
        blocks["STEP"].append(np.arange(steps, dtype=np.int32))
        for k, (name, *_) in enumerate(CHAIN_COLUMNS[2:]):
            blocks[name].append(full[:, k])
    table = Table()
    for name, dtype, unit, description in CHAIN_COLUMNS:
        table[name] = (np.concatenate(blocks[name]).astype(dtype) if blocks[name]
                       else np.zeros(0, dtype=dtype))
        if unit:
            table[name].unit = unit
        table[name].description = description
    table.meta["EXTNAME"] = "CHAINS"
    return table


def catalogue_format(path, format=None) -> str:
    """The catalogue format of `path`: `format` if given (checked), else from the extension.

    Parameters
    ----------
    path : str
    format : {"fits", "hdf5"}, optional
        Default: HDF5 for ``.h5``, ``.hdf5`` and ``.he5``, FITS otherwise.

    Returns
    -------
    str
        "fits" or "hdf5".
    """
    if format is None:
        format = "hdf5" if path.lower().endswith((".h5", ".hdf5", ".he5")) else "fits"
    if format not in ("fits", "hdf5"):
        raise InvalidArgumentError(f"format: must be 'fits' or 'hdf5', got {format!r}")
    return format


def write_catalogue(table, path, chains=None, format=None):
    """Write the catalogue, and optionally the chains table.

    Parameters
    ----------
    table : astropy.table.Table
    path : path-like
    chains : astropy.table.Table, optional
        Written as a second table: FITS extension ``CHAINS`` (HDU 2), HDF5 path ``chains``.
    format : {"fits", "hdf5"}, optional
        Default from the extension: HDF5 for ``.h5``/``.hdf5``, FITS binary table otherwise.
        HDF5 needs h5py.
    """
    path = str(path)
    format = catalogue_format(path, format)
    if format == "hdf5":
        try:
            import h5py  # noqa: F401  (astropy's HDF5 writer needs it)
        except ImportError:
            raise InvalidArgumentError(f"{path}: HDF5 output needs the h5py package "
                                       f"(pip install h5py)") from None
    # Written beside the target and renamed into place: a failed write leaves no file.
    with atomic_output(path) as temporary:
        if format == "hdf5":
            table.write(temporary, format="hdf5", path="measurements", overwrite=True,
                        serialize_meta=True)
            if chains is not None:
                chains.write(temporary, format="hdf5", path="chains", append=True,
                             serialize_meta=True)
        else:
            from astropy.io import fits

            hdus = [fits.PrimaryHDU(), _fits_table(table, "MEASUREMENTS")]
            if chains is not None:
                hdus.append(_fits_table(chains, "CHAINS"))
            fits.HDUList(hdus).writeto(temporary, overwrite=True)


def _fits_table(table, name):
    """A binary-table HDU; units FITS cannot express (electron / s) go to FLUXUNIT."""
    from astropy.io import fits

    table = table.copy(copy_data=False)
    for column in table.columns.values():
        if column.unit is None:
            continue
        try:
            column.unit.to_string("fits")
        except ValueError:
            table.meta["FLUXUNIT"] = column.unit.to_string()
            column.unit = None
    hdu = fits.table_to_hdu(table)
    hdu.name = name
    return hdu


#: The first bytes of an HDF5 file (its superblock signature at offset 0).
_HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"


def _is_hdf5(path: str) -> bool:
    with open(path, "rb") as handle:
        return handle.read(len(_HDF5_SIGNATURE)) == _HDF5_SIGNATURE


def read_catalogue_file(path, chains=False):
    """Read a catalogue written by :func:`write_catalogue` (and its chains if asked).

    The format is told from the file's first bytes, not its name, so an HDF5 catalogue
    written under a ``.fits`` name (``--format hdf5``) reads back too.
    """
    path = str(path)
    if _is_hdf5(path):
        table = Table.read(path, format="hdf5", path="measurements")
        return (table, Table.read(path, format="hdf5", path="chains")) if chains else table
    table = Table.read(path, format="fits", hdu="MEASUREMENTS")
    return (table, Table.read(path, format="fits", hdu="CHAINS")) if chains else table
