"""Faults on a Dask cluster: a worker process killed in the middle of a run costs no row and
duplicates none, and a batch that keeps failing comes back as flagged rows.

A real ``distributed.LocalCluster`` with 2 worker processes; the killed worker is restarted
by its nanny and the scheduler reruns what it held.
"""

import json
import os
import signal
import threading
import time

import numpy as np
import pytest

from lensmc import MeasureConfig, TemplateBank
from lensmc.pipeline import PIPELINE_FLAGS, PipelineConfig, measure_catalogue
from lensmc.pipeline.group_measurement import failed_result
from lensmc.pipeline.tasks import GroupTask
from test_pipeline_executor import assert_identical, tiny_field

distributed = pytest.importorskip("distributed")


def short_chains():
    """A short MCMC, so that each group takes long enough to be caught mid-run."""
    config = MeasureConfig()
    config.sampler.burn_in = 150
    config.sampler.samples = 50
    return config


def test_a_worker_killed_mid_run_costs_no_row_and_duplicates_none(tmp_path):
    exposures, psfs, catalogue, _ = tiny_field(tmp_path / "field")
    bank = TemplateBank()
    reference = measure_catalogue(exposures, psfs, catalogue, measure_config=short_chains(),
                                  bank=bank, progress=False)
    path = tmp_path / "run"
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=":0") as cluster, \
            distributed.Client(cluster, set_as_default=False) as client:
        client.wait_for_workers(2, timeout=60)
        pids = client.run(os.getpid)
        out = {}

        def measure():
            out["table"] = measure_catalogue(exposures, psfs, catalogue,
                                             measure_config=short_chains(), bank=bank,
                                             progress=False, client=client, run_dir=path,
                                             config=PipelineConfig(tile_size=10.0))

        thread = threading.Thread(target=measure)
        thread.start()
        busy, deadline = [], time.monotonic() + 60
        while not busy and time.monotonic() < deadline:
            busy = [address for address, keys in client.processing().items()
                    if keys and address in pids]
            time.sleep(0.02)
        assert busy, "no worker ever started a batch"
        os.kill(pids[busy[0]], signal.SIGKILL)
        killed_mid_run = thread.is_alive()
        thread.join(180)
        assert not thread.is_alive()
        assert killed_mid_run
    table = out["table"]
    assert_identical(reference, table)
    assert len(np.unique(table["OBJECT_ID"])) == len(catalogue)
    tasks = [json.loads(line)["task"] for f in sorted(path.glob("tile-*.jsonl"))
             for line in f.read_text().splitlines()[1:]]
    assert sorted(tasks) == list(range(len(catalogue)))  # each group recorded once


def test_a_failed_batch_flags_its_rows():
    catalogue = {"id": np.array([7, -3, 11]), "ra": np.zeros(3), "dec": np.zeros(3),
                 "size": np.full(3, np.nan)}
    task = GroupTask(4, 2, 5, (0, 2), PIPELINE_FLAGS["GROUP_TOO_LARGE"])
    result = failed_result(catalogue, task)
    assert result.task_id == 4 and result.chains == {}
    assert [r["OBJECT_ID"] for r in result.rows] == [7, 11]
    for row in result.rows:
        assert row["GROUP_ID"] == 2 and row["GROUP_SIZE"] == 5
        assert row["FIT_FLAGS"] == (PIPELINE_FLAGS["MEASUREMENT_ERROR"]
                                    | PIPELINE_FLAGS["GROUP_TOO_LARGE"])
        assert np.isnan(row["G1"]) and row["SHEAR_WEIGHT"] == 0.0
