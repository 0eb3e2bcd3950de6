"""The output catalogue (:mod:`lensmc.pipeline.catalogue`): FITS and HDF5 files with their
header, chains, and chains through a run directory.
"""

import json

import numpy as np
import pytest
from astropy.io import fits

from lensmc import MEASUREMENT_FLAGS
from lensmc.pipeline import PipelineConfig, read_catalogue_file, write_catalogue
from pipeline_helpers import NO_DATA, OFF_IMAGE, assert_tables_identical, measure, short_chains


def test_output_fits_hdf5_and_chains(field, bank, tmp_path):
    table, chains = measure(field, bank, config=short_chains(300, 40), return_chains=True)
    assert len(chains) == 40 * len(table)
    sampled = (table["FIT_FLAGS"] & MEASUREMENT_FLAGS["SAMPLER_FAILED"]) == 0
    assert sampled.sum() >= len(table) - 2
    for object_id, g1, ok in zip(table["OBJECT_ID"], table["G1"], sampled):
        samples = chains[chains["OBJECT_ID"] == object_id]
        assert list(samples["STEP"]) == list(range(40))
        if ok:  # the estimate is the chain mean (a failed chain falls back to the MAP)
            assert np.mean(samples["E1"]) == pytest.approx(g1, abs=1e-12)
    header = table.meta
    flags = json.loads(header["FLAGS"])
    assert flags["OFF_IMAGE"] == OFF_IMAGE and flags["NO_DATA"] == NO_DATA
    config = json.loads(header["CONFIG"])
    assert config["measure"]["sampler"]["burn_in"] == 300
    assert config["pipeline"]["r_friend"] == 1.0
    write_catalogue(table, tmp_path / "shear.fits", chains=chains)
    back, back_chains = read_catalogue_file(tmp_path / "shear.fits", chains=True)
    assert_tables_identical(table, back)
    np.testing.assert_array_equal(back_chains["E1"], chains["E1"])
    assert json.loads(fits.getheader(tmp_path / "shear.fits", 1)["FLAGS"]) == flags
    # Chains survive a run directory: a resumed run returns them unchanged.
    run_dir = tmp_path / "chains.run"
    small = PipelineConfig(tile_size=10.0)
    first = measure(field, bank, config=short_chains(300, 40), return_chains=True,
                    run_dir=run_dir, pipeline=small)
    tiles = sorted(run_dir.glob("tile-*.jsonl"))
    assert len(tiles) > 2
    for extra in tiles[2:]:
        extra.unlink()
    resumed = measure(field, bank, config=short_chains(300, 40), return_chains=True,
                      run_dir=run_dir, workers=2, pipeline=small)
    for a, b in zip(first, resumed):
        assert_tables_identical(a, b)
    assert_tables_identical(first[1], chains)
    pytest.importorskip("h5py")
    write_catalogue(table, tmp_path / "shear.h5", chains=chains)
    back, back_chains = read_catalogue_file(tmp_path / "shear.h5", chains=True)
    assert_tables_identical(table, back)
    assert back.meta["CONFIG"] == header["CONFIG"]
    np.testing.assert_array_equal(back_chains["RE"], chains["RE"])
