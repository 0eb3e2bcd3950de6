"""The manual's generated catalogue tables (docs/_ext/lensmc_tables.py): one row per column
and per flag of the package's own definitions, with the right bits and sources."""

import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

from lensmc import MEASUREMENT_FLAGS
from lensmc.pipeline import ALL_FLAGS, CHAIN_COLUMNS, COLUMNS, PIPELINE_FLAGS

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "docs" / "_ext"))
from lensmc_tables import column_rows, flag_rows  # noqa: E402


@pytest.mark.parametrize("columns", [COLUMNS, CHAIN_COLUMNS], ids=["catalogue", "chains"])
def test_every_column_has_a_row_in_order(columns):
    rows = column_rows(columns)
    assert [r[0] for r in rows] == [c[0] for c in columns]
    assert all(r[1] in ("float64", "int64", "int32", "int16", "bool") for r in rows), rows
    assert all(r[3] for r in rows)  # every column is described


def test_column_entries_may_be_records():
    entry = SimpleNamespace(name="G1", dtype="f8", unit="", description="ellipticity")
    assert column_rows([entry]) == [("G1", "float64", "", "ellipticity")]


def test_every_flag_has_its_bit_and_source():
    rows = flag_rows(ALL_FLAGS, MEASUREMENT_FLAGS)
    assert sorted(r[0] for r in rows) == sorted(ALL_FLAGS)
    bits = [int(r[1]) for r in rows]
    assert bits == sorted(bits) and len(set(bits)) == len(bits)
    for name, bit, value, source, _ in rows:
        assert 1 << int(bit) == ALL_FLAGS[name] == int(value, 16)
        assert source == ("engine" if name in MEASUREMENT_FLAGS else "pipeline")
    assert {r[0] for r in rows if r[3] == "pipeline"} == set(PIPELINE_FLAGS)


def test_flag_records_with_descriptions_and_bad_bits():
    described = {"NO_DATA": SimpleNamespace(value=1, description="no usable pixel")}
    assert flag_rows(described, described) == [("NO_DATA", "0", "0x1", "engine",
                                                 "no usable pixel")]
    with pytest.raises(ValueError, match="TWO_BITS"):
        flag_rows({"TWO_BITS": 3}, {})
