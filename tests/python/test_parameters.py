"""The parameter layout exported by the extension (lensmc/parameters.hpp)."""

from lensmc import _core
from lensmc.measure import PARAMETER_NAMES
from lensmc.pipeline.catalogue import CHAIN_COLUMNS


def test_layout_names_and_strides():
    assert PARAMETER_NAMES == ("e1", "e2", "re", "du", "dv", "flux_disc", "flux_bulge")
    assert _core.JOINT_STRIDE == len(PARAMETER_NAMES) == 7
    assert _core.MARGINAL_STRIDE == PARAMETER_NAMES.index("flux_disc") == 5


def test_chain_table_has_one_column_per_parameter():
    assert len(CHAIN_COLUMNS) - 2 == len(PARAMETER_NAMES)  # after OBJECT_ID and STEP
