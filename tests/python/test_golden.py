"""Regression guard: the catalogues of a fixed small run, bit for bit in every numeric column.

The golden files were written by ``golden/make_golden.py`` with the code of the commit that
added (or last regenerated) them. A change that means to move the numbers regenerates them
on purpose and gives the reason in its commit message; any other difference is a bug.
"""

import sys
from pathlib import Path

import numpy as np
import pytest
from astropy.table import Table

GOLDEN = Path(__file__).resolve().parent / "golden"
sys.path.insert(0, str(GOLDEN))
from make_golden import golden_tables  # noqa: E402


@pytest.fixture(scope="module")
def tables(tmp_path_factory):
    return golden_tables(tmp_path_factory.mktemp("golden"))


@pytest.mark.parametrize("name", ["mcmc", "map"])
def test_catalogue_matches_the_golden_run_bit_for_bit(tables, name):
    golden = Table.read(GOLDEN / f"golden_{name}.fits")
    table = tables[name]
    assert len(table) == len(golden)
    assert set(golden.colnames) <= set(table.colnames), "a golden column disappeared"
    for column in golden.colnames:
        expected = np.asarray(golden[column])
        if expected.dtype.kind not in "fiu":
            continue
        actual = np.asarray(table[column]).astype(expected.dtype.newbyteorder("="))
        # Bit patterns, so that NaN == NaN and -0.0 != 0.0.
        assert actual.tobytes() == expected.astype(expected.dtype.newbyteorder("=")).tobytes(), \
            column
