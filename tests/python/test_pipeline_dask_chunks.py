"""Tiles travel to a Dask cluster in chunks (several tiles per task, shrinking towards the
end of the run); a tile that raises inside a chunk costs only its own objects; the
workers' profiler is paused while a run is on them and restarted after; a worker keeps
the template bank of its last run.

The cluster tests use a real ``distributed.LocalCluster`` of 1 worker process.
"""

import json

import numpy as np
import pytest

from lensmc import TemplateBank
from lensmc.pipeline import PIPELINE_FLAGS, PipelineConfig, measure_catalogue
from lensmc.pipeline import dask_executor
from lensmc.pipeline.dask_executor import RETRIES, chunk_tiles
from lensmc.pipeline.tasks import GroupTask
from test_pipeline_executor import assert_identical, fast, tiny_field

distributed = pytest.importorskip("distributed")


def _tiles(sizes):
    """One tile per entry, holding one group of that many members."""
    tiles, row = [], 0
    for k, size in enumerate(sizes):
        tiles.append([GroupTask(k, k, size, tuple(range(row, row + size)))])
        row += size
    return tiles


def _objects(chunk):
    return sum(len(t.members) for tile in chunk for t in tile)


def test_chunks_hold_every_tile_once_in_order_and_shrink_to_single_tiles():
    tiles = _tiles([1] * 400)
    chunks = chunk_tiles(tiles, threads=1, max_objects=64, per_thread=4)
    assert [tile for chunk in chunks for tile in chunk] == tiles
    sizes = [_objects(c) for c in chunks]
    # The first chunk takes a quarter of the work, capped at max_objects.
    assert sizes[0] == 64
    assert all(a >= b for a, b in zip(sizes, sizes[1:]))  # never growing
    assert sizes[-4:] == [1, 1, 1, 1]
    assert 20 <= len(chunks) <= 60  # far fewer tasks than tiles


def test_more_threads_give_smaller_chunks():
    tiles = _tiles([1] * 400)
    one = chunk_tiles(tiles, threads=1, max_objects=1000, per_thread=4)
    two = chunk_tiles(tiles, threads=2, max_objects=1000, per_thread=4)
    assert _objects(one[0]) == 100 and _objects(two[0]) == 50
    assert len(two) > len(one)


def test_a_tile_is_never_split_and_one_object_per_task_sends_tiles_alone():
    tiles = _tiles([3, 70, 2, 5, 1])
    chunks = chunk_tiles(tiles, threads=1, max_objects=64, per_thread=1)
    assert [tile for chunk in chunks for tile in chunk] == tiles
    assert [len(c) for c in chunks] == [2, 3]  # 3 + 70 >= 64; then 8 >= 8 left
    alone = chunk_tiles(tiles, threads=1, max_objects=1)
    assert alone == [[tile] for tile in tiles]
    assert chunk_tiles([], threads=2) == []


def _break_tile_of_task_0(counter):
    """In a worker: make the executor's batch function raise for the tile of task 0, and
    note for every tile whether the worker's profiler is running."""
    import lensmc.pipeline.dask_executor as executor

    original = getattr(executor, "_unbroken_measure_batch", executor.measure_batch)
    executor._unbroken_measure_batch = original

    def failing(context, tasks):
        profiler = distributed.get_worker().periodic_callbacks.get("profile")
        with open(counter, "a") as handle:
            handle.write(f"profiler {profiler is not None and profiler.is_running()}\n")
            if any(t.task_id == 0 for t in tasks):
                handle.write("attempt\n")
                handle.write(f"rows {sorted(m for t in tasks for m in t.members)}\n")
        if any(t.task_id == 0 for t in tasks):
            raise RuntimeError("this tile fails on purpose")
        return original(context, tasks)

    executor.measure_batch = failing


def _repair():
    import lensmc.pipeline.dask_executor as executor

    executor.measure_batch = getattr(executor, "_unbroken_measure_batch",
                                     executor.measure_batch)


def _profiler_running(dask_worker):
    return dask_worker.periodic_callbacks["profile"].is_running()


def test_a_raising_tile_in_a_chunk_flags_only_its_own_objects(tmp_path, monkeypatch):
    exposures, psfs, catalogue, _ = tiny_field(tmp_path / "field")
    bank = TemplateBank()
    config = PipelineConfig(tile_size=10.0)

    def run(**options):
        return measure_catalogue(exposures, psfs, catalogue, measure_config=fast(), bank=bank,
                                 progress=False, config=config, **options)

    reference = run()
    # One chunk holds every tile: the failing tile shares its task with the others.
    monkeypatch.setattr(dask_executor, "MAX_TASK_OBJECTS", 1000)
    monkeypatch.setattr(dask_executor, "CHUNKS_PER_THREAD", 1)
    counter = tmp_path / "attempts.txt"
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  dashboard_address=":0") as cluster, \
            distributed.Client(cluster, set_as_default=False) as client:
        client.wait_for_workers(1, timeout=60)
        assert all(client.run(_profiler_running).values())
        client.run(_break_tile_of_task_0, str(counter))
        broken = run(client=client)
        log = counter.read_text().splitlines()
        assert log.count("attempt") == RETRIES + 1
        assert "profiler True" not in log  # paused during the run ...
        assert all(client.run(_profiler_running).values())  # ... and restarted after it
        client.run(_repair)
    assert list(broken["OBJECT_ID"]) == list(reference["OBJECT_ID"])
    failed = (np.asarray(broken["FIT_FLAGS"]) & PIPELINE_FLAGS["MEASUREMENT_ERROR"]) != 0
    # Exactly the rows of task 0's tile failed; every other row is as measured here.
    rows = {line for line in log if line.startswith("rows ")}
    assert len(rows) == 1
    assert sorted(np.flatnonzero(failed)) == json.loads(rows.pop()[5:])
    assert failed.sum() < len(broken)
    assert_identical(reference[~failed], broken[~failed])


def test_a_worker_keeps_the_bank_of_its_last_run():
    from lensmc.pipeline.executor import bank_parameters

    parameters = bank_parameters(TemplateBank())
    first = dask_executor._bank(parameters)
    assert dask_executor._bank(dict(parameters)) is first
    other = dask_executor._bank({**parameters, "disc_truncation": 4.0})
    assert other is not first and other.config.disc_truncation == 4.0
    assert dask_executor._bank(parameters) is not first  # only the last one is kept
