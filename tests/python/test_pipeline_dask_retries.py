"""A tile that raises on a Dask cluster is retried, then its objects come back flagged
MEASUREMENT_ERROR, never lost; a run directory does not keep that tile, so the same run
started again measures it.

A real ``distributed.LocalCluster`` of 2 worker processes. The fault is put into the
workers (``client.run``): the batch function of the executor raises for the tile holding
task 0 and counts its attempts in a file, so the retries are counted across processes.
"""

import logging

import numpy as np
import pytest

from lensmc import TemplateBank
from lensmc.pipeline import PIPELINE_FLAGS, PipelineConfig, measure_catalogue
from lensmc.pipeline.dask_executor import RETRIES
from test_pipeline_executor import assert_identical, fast, tiny_field

distributed = pytest.importorskip("distributed")

SMALL = PipelineConfig(tile_size=10.0)


def _break_tile_of_task_0(counter):
    """In a worker: make the executor's batch function raise for the tile of task 0."""
    import lensmc.pipeline.dask_executor as executor

    original = getattr(executor, "_unbroken_measure_batch", executor.measure_batch)
    executor._unbroken_measure_batch = original

    def failing(context, tasks):
        if any(t.task_id == 0 for t in tasks):
            with open(counter, "a") as handle:
                handle.write("attempt\n")
            raise RuntimeError("this tile fails on purpose")
        return original(context, tasks)

    executor.measure_batch = failing


def _repair():
    import lensmc.pipeline.dask_executor as executor

    executor.measure_batch = getattr(executor, "_unbroken_measure_batch",
                                     executor.measure_batch)


def test_a_tile_that_raises_is_retried_then_flagged_and_measured_on_resume(tmp_path, caplog):
    exposures, psfs, catalogue, _ = tiny_field(tmp_path / "field")
    bank = TemplateBank()

    def run(**options):
        return measure_catalogue(exposures, psfs, catalogue, measure_config=fast(), bank=bank,
                                 progress=False, config=SMALL, **options)

    reference = run()
    counter, run_dir = tmp_path / "attempts.txt", tmp_path / "run"
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=":0") as cluster, \
            distributed.Client(cluster, set_as_default=False) as client:
        client.wait_for_workers(2, timeout=60)
        client.run(_break_tile_of_task_0, str(counter))
        with caplog.at_level(logging.WARNING):
            broken = run(client=client, run_dir=run_dir)
        # Every row is there, once, in input order.
        assert list(broken["OBJECT_ID"]) == list(reference["OBJECT_ID"])
        assert counter.read_text().count("attempt") == RETRIES + 1
        error = PIPELINE_FLAGS["MEASUREMENT_ERROR"]
        failed = (np.asarray(broken["FIT_FLAGS"]) & error) != 0
        assert failed[0] and 1 <= failed.sum() < len(broken)
        assert np.all(np.isnan(np.asarray(broken["G1"])[failed]))
        assert_identical(reference[~failed], broken[~failed])
        assert any("not written to the run directory" in r.getMessage() for r in caplog.records)
        # The failed tile is not in the run directory: repaired, the rerun measures it.
        client.run(_repair)
        resumed = run(client=client, run_dir=run_dir)
    assert_identical(reference, resumed)
    assert counter.read_text().count("attempt") == RETRIES + 1
