"""The measurement record, declared once in C++: the binding's result dict, the record table,
the catalogue's columns and FLAGS header card must agree (this is where drift between the
layers shows up), and a measured row carries every column.
"""

import json
import re
from pathlib import Path

import numpy as np
import pytest
from astropy.table import Table

import lensmc
from lensmc import record
from lensmc.pipeline import catalogue

PACKAGE = Path(lensmc.__file__).resolve().parent
GOLDEN = Path(__file__).resolve().parent / "golden" / "golden_mcmc.fits"
N = 48
PIXEL = 0.1


@pytest.fixture(scope="module")
def galaxy():
    """One noisy rendered galaxy on a 48-pixel stamp, as an Exposure."""
    y, x = np.indices((45, 45)) - 22
    psf = np.exp(-0.5 * (x**2 + y**2) / 6.0)
    convolver = lensmc.PSFConvolver(psf / psf.sum(), stamp_size=N)
    bank = lensmc.TemplateBank()
    jacobian = [[PIXEL, 0.0], [0.0, PIXEL]]
    disc, bulge = lensmc.GalaxyRenderer(bank, convolver, jacobian).render(0.2, -0.1, 0.4)
    noise = np.random.default_rng(5).normal(0.0, 0.2, (N, N))
    data = 40.0 * disc + 10.0 * bulge + noise
    exposure = lensmc.Exposure(data, np.full((N, N), 1 / 0.2**2), convolver, jacobian,
                               [(N // 2, N // 2)])
    return exposure, bank


@pytest.fixture(scope="module")
def results(galaxy):
    """The result dicts of a MAP-only fit and of a short MCMC with its chain kept."""
    exposure, bank = galaxy
    fast = lensmc.MeasureConfig()
    fast.map_only = True
    mcmc = lensmc.MeasureConfig()
    mcmc.sampler.burn_in = 200
    mcmc.sampler.samples = 60
    mcmc.keep_chain = True
    return {"map": lensmc.measure_group([exposure], [3], bank, fast)[0],
            "mcmc": lensmc.measure_group([exposure], [3], bank, mcmc)[0]}


@pytest.mark.parametrize("mode", ["map", "mcmc"])
def test_result_dict_has_exactly_the_record_keys(results, mode):
    assert set(results[mode]) == set(record.RESULT_KEYS)
    assert len(record.RESULT_KEYS) == len(set(record.RESULT_KEYS))


def test_empty_measurement_has_the_record_keys_and_no_estimate():
    empty = lensmc.measure.empty_measurement()
    assert set(empty) == set(record.RESULT_KEYS)
    assert np.isnan(empty["e1"]) and np.isnan(empty["chi2_reduced"])
    assert empty["weight"] == 0.0 and empty["flags"] == 0
    empty["map"][0] = 1.0  # a copy: the next one is untouched
    assert np.isnan(lensmc.measure.empty_measurement()["map"][0])


def test_catalogue_columns_are_the_record_columns_in_the_golden_order():
    expected = [(c.name, c.dtype, c.unit, c.description) for c in record.COLUMNS]
    assert catalogue.COLUMNS == expected
    # The golden catalogue was written before the record table existed: its columns are all
    # there, in the same order and with the same dtypes (new columns may come in between).
    golden = Table.read(GOLDEN)
    names = [c.name for c in record.COLUMNS]
    assert [name for name in names if name in golden.colnames] == golden.colnames
    for column in record.COLUMNS:
        if column.name in golden.colnames:
            dtype = golden[column.name].dtype
            assert np.dtype(column.dtype).kind == dtype.kind, column.name
            assert np.dtype(column.dtype).itemsize == dtype.itemsize, column.name


def test_every_field_is_a_key_or_a_column_and_engine_columns_have_keys():
    for field in record.FIELDS:
        assert field.key or field.column, field
        assert field.description, field
        assert field.owner in ("engine", "pipeline"), field
    for column in record.COLUMNS:
        if column.source == "engine":
            assert column.key in record.RESULT_KEYS, column
        else:
            assert column.key is None, column
    pipeline = {c.name for c in record.COLUMNS if c.source == "pipeline"}
    assert pipeline >= {"OBJECT_ID", "GROUP_ID", "GROUP_SIZE", "RA", "DEC", "MAGNITUDE", "NEXP",
                        "STAMP_SIZE", "UNMASKED_FRACTION", "FIT_FLAGS"}


def test_derived_fields_follow_from_the_arrays(results):
    m = results["mcmc"]
    assert m["flags"] == 0, "the MCMC should succeed here"
    cov = np.asarray(m["e_covariance"])
    assert m["e1_var"] == cov[0, 0] and m["e2_var"] == cov[1, 1]
    assert m["e1e2_covar"] == cov[0, 1]
    assert m["chi2_reduced"] == m["chi2"] / m["dof"]
    assert m["chi2_background_reduced"] == m["chi2_background"] / m["dof_background"]
    tau, ess = np.asarray(m["autocorrelation_time"]), np.asarray(m["effective_samples"])
    assert tau.size >= 2 and ess.size >= 2
    assert (m["tau_e1"], m["tau_e2"], m["ess_e1"], m["ess_e2"]) == (tau[0], tau[1], ess[0],
                                                                    ess[1])
    assert len(m["map"]) == 7
    assert (m["e1_map"], m["e2_map"], m["re_map"]) == tuple(m["map"][:3])
    assert np.asarray(m["chain"]).shape == (60, 5)
    # Without sampling the MCMC diagnostics are NaN, not garbage.
    fast = results["map"]
    assert np.asarray(fast["autocorrelation_time"]).size == 0
    assert np.isnan(fast["tau_e1"]) and np.isnan(fast["ess_e2"])


def test_flag_table_matches_the_public_dicts_and_todays_bits():
    bits = [f.bit for f in record.FLAGS]
    assert len(bits) == len(set(bits))
    assert all(b & (b - 1) == 0 for b in bits)
    assert record.ENGINE_FLAGS == lensmc.MEASUREMENT_FLAGS
    assert all(b < 1 << 16 for b in record.ENGINE_FLAGS.values())
    assert record.PIPELINE_FLAGS == {"OFF_IMAGE": 1 << 16, "GROUP_TOO_LARGE": 1 << 17,
                                     "MEASUREMENT_ERROR": 1 << 18, "PARTIAL_COVERAGE": 1 << 19,
                                     "NO_FLUX": 1 << 20, "PSF_INVALID": 1 << 21,
                                     "METACAL_FAILED": 1 << 22, "SELFCAL_FAILED": 1 << 23}
    assert catalogue.PIPELINE_FLAGS == record.PIPELINE_FLAGS
    assert catalogue.ALL_FLAGS == {**lensmc.MEASUREMENT_FLAGS, **record.PIPELINE_FLAGS}
    assert (lensmc.FLAGS_VERSION, catalogue.PIPELINE_FLAGS_VERSION) == (3, 6)
    assert "NO_COVARIANCE" in lensmc.MEASUREMENT_FLAGS
    assert all(f.description for f in record.FLAGS)


def measured_row(m, **changes):
    values = dict(object_id=-17, group_id=4, group_size=1, ra=150.0, dec=2.0, zero_point=24.5,
                  nexp=2, stamp_size=N, unmasked_fraction=0.875, flags=0)
    values.update(changes)
    return record.row_from_measurement(m, **values)


def test_every_flag_of_the_table_is_in_the_catalogue_header(results):
    table = catalogue.build_table([measured_row(results["mcmc"])])
    header = json.loads(table.meta["FLAGS"])
    assert header == {f.name: f.bit for f in record.FLAGS}
    assert list(header) == [f.name for f in record.FLAGS]
    assert table.meta["FLAGSVER"] == record.FLAGS_VERSION
    assert table.meta["PFLAGVER"] == record.PIPELINE_FLAGS_VERSION


@pytest.mark.parametrize("mode", ["map", "mcmc"])
def test_a_measured_row_carries_every_column(results, mode):
    m = results[mode]
    row = measured_row(m, flags=record.PIPELINE_FLAGS["PARTIAL_COVERAGE"])
    assert list(row) == [c.name for c in record.COLUMNS]
    for column in record.COLUMNS:
        if column.source == "engine":
            value = row[column.name]
            assert value == m[column.key] or (np.isnan(value) and np.isnan(m[column.key])), \
                column.name
    assert (row["OBJECT_ID"], row["GROUP_ID"], row["NEXP"], row["STAMP_SIZE"]) == (-17, 4, 2, N)
    assert row["FIT_FLAGS"] == m["flags"] | record.PIPELINE_FLAGS["PARTIAL_COVERAGE"]
    assert row["MAGNITUDE"] == pytest.approx(-2.5 * np.log10(m["flux"]) + 24.5, abs=1e-12)
    # The offsets move the position: du along -RA (scaled by cos Dec), dv along Dec.
    assert row["DEC"] == pytest.approx(2.0 + m["dv"] / 3600, abs=1e-15)
    assert row["RA"] == pytest.approx(150.0 - m["du"] / 3600 / np.cos(np.radians(2.0)),
                                      abs=1e-15)
    if mode == "mcmc":
        assert np.isfinite(row["TAU_E1"]) and np.isfinite(row["ESS_E2"])
    # The row goes into a catalogue with every column at its dtype.
    table = catalogue.build_table([row, record.empty_row(5, 5, 1)])
    assert table.colnames == [c.name for c in record.COLUMNS]
    assert table["FIT_FLAGS"][0] == row["FIT_FLAGS"]


def test_a_row_without_positive_flux_is_flagged_no_flux(results):
    m = dict(results["map"], flux=-1.0)
    row = measured_row(m)
    assert row["FIT_FLAGS"] & record.PIPELINE_FLAGS["NO_FLUX"]
    assert np.isnan(row["MAGNITUDE"])
    assert not measured_row(results["map"])["FIT_FLAGS"] & record.PIPELINE_FLAGS["NO_FLUX"]


def test_empty_row_is_nan_with_zero_weights_and_no_flags():
    row = record.empty_row(9, 3, 2)
    assert list(row) == [c.name for c in record.COLUMNS]
    assert (row["OBJECT_ID"], row["GROUP_ID"], row["GROUP_SIZE"]) == (9, 3, 2)
    for column in record.COLUMNS:
        value = row[column.name]
        if column.name in ("SHEAR_WEIGHT", "SHEAR_WEIGHT_KIDS"):
            assert value == 0.0
        elif column.name in ("OBJECT_ID", "GROUP_ID", "GROUP_SIZE"):
            continue
        elif column.dtype == "f8":
            assert np.isnan(value), column.name
        else:
            assert value == 0, column.name


def test_only_measure_and_rendering_import_the_extension():
    """The extension is private: measure.py and rendering.py wrap it. errors.py re-exports its
    exception types (they must be the extension's own, so that C++ throws map onto them) and
    __init__.py its version string."""
    allowed = {"measure.py", "rendering.py", "errors.py", "__init__.py"}
    pattern = re.compile(r"^\s*(from\s+\.+\s+import\s+.*\b_core\b|from\s+\.+_core\s+import"
                         r"|import\s+lensmc\._core|from\s+lensmc(\._core)?\s+import\s+.*_core)",
                         re.MULTILINE)
    offenders = []
    for path in PACKAGE.rglob("*.py"):
        relative = path.relative_to(PACKAGE).as_posix()
        if pattern.search(path.read_text()) and relative not in allowed:
            offenders.append(relative)
    assert offenders == []


def test_cli_uses_the_public_catalogue_format():
    assert catalogue.catalogue_format("out.h5") == "hdf5"
    assert catalogue.catalogue_format("out.fits") == "fits"
    assert catalogue.catalogue_format("out.fits", "hdf5") == "hdf5"
    with pytest.raises(lensmc.InvalidArgumentError, match="format"):
        catalogue.catalogue_format("out.fits", "csv")
    assert "_format" not in (PACKAGE / "cli_measure.py").read_text().replace(
        "catalogue_format", "")
