"""Running a catalogue's tasks on a ``dask.distributed`` cluster.

The run's inputs travel once per worker, inside a worker plugin that builds the worker's
context in its ``setup`` (also on workers that join late or replace a lost one). The
plugin is registered under a name keyed by the run's fingerprint, tasks look it up on
their worker, and it is removed when the run ends.

What a Dask task costs beyond its fits, and what this module does about it (measured with
one single-threaded worker against this process, MAP fits of about 60 ms; see
``benchmarks/README.md``):

- Between two tasks a worker idles for a few milliseconds (its event loop reports the
  finished task and starts the next), 3-13 ms per task on 2 cores. Small tiles are therefore
  sent in chunks (:func:`chunk_tiles`): large chunks first and smaller ones towards the
  end, so that the workers still finish together. A chunk measures its tiles one by one
  (each tile's files are closed after it, so memory still follows the tile) and returns
  each tile's results, or its error.
- A worker keeps the template bank of its last run (:func:`_bank`): a long-lived cluster
  builds it once, not once per run.
- A Dask worker samples the stack of its running task every 10 ms (its profiler, for the
  dashboard); with the task's Python code this costs several per cent of a fit. The
  plugin pauses that sampling on its workers for the run and restarts it at the end
  (:data:`PAUSE_WORKER_PROFILER`).

Faults. A tile that raises inside a chunk does not fail the chunk's other tiles: it is sent
again alone, and retried by the scheduler (:data:`RETRIES` attempts after the first in all);
if it keeps failing its objects come back flagged MEASUREMENT_ERROR. (The group function
itself never raises; a worker can still fail, e.g. out of memory.) A chunk lost with its
worker is rerun by the scheduler; its rows are recorded once, when it first completes.
"""

from __future__ import annotations

import logging
import threading
from typing import Any, Dict, Iterator, List, Optional, Sequence, Tuple

from distributed import WorkerPlugin, as_completed, get_worker

from ..rendering import TemplateBank
from .executor import RETRIES, RunInputs, measure_batch
from .group_measurement import GroupResult, WorkerContext, failed_result
from .tasks import GroupTask

__all__ = ["DaskExecutor", "RETRIES", "chunk_tiles"]

log = logging.getLogger(__name__)

#: Most objects one Dask task measures (several tiles make one task up to this; 1 sends
#: every tile alone). Read when a run starts.
MAX_TASK_OBJECTS = 64
#: Chunks are cut so that about this many are left per worker thread at any point: the
#: chunks shrink as the run goes on and the last ones are single tiles.
CHUNKS_PER_THREAD = 4
#: Pause the Dask worker's stack sampling while a run's plugin is on the worker (read when
#: a run starts, in the client's process).
PAUSE_WORKER_PROFILER = True
_PROFILER_CALLBACKS = ("profile", "profile-cycle")

Tile = Sequence[GroupTask]
#: A chunk's answer per tile: its results, or None and the error it raised (as text: an
#: exception need not pickle).
TileOutcome = Tuple[Optional[List[GroupResult]], Optional[str]]


def _plugin_name(key: str) -> str:
    return f"lensmc-run-{key[:16]}"


def _objects(tile: Tile) -> int:
    return sum(len(t.members) for t in tile)


def chunk_tiles(tiles: Sequence[Tile], threads: int,
                max_objects: int = MAX_TASK_OBJECTS,
                per_thread: int = CHUNKS_PER_THREAD) -> List[List[Tile]]:
    """Consecutive tiles grouped into the chunks that travel as one Dask task each.

    Guided self-scheduling: each chunk takes tiles until it holds at least the objects
    left divided by ``per_thread * threads`` (at most `max_objects`; never fewer than
    one tile), so the chunks are large while there is much work left and down to single
    tiles at the end. The chunks only group the work: the rows do not depend on them.

    Parameters
    ----------
    tiles : sequence of sequences of GroupTask
    threads : int
        Worker threads of the cluster.
    max_objects : int
    per_thread : int

    Returns
    -------
    list of lists of tiles
        Every tile once, in the given order.
    """
    left = sum(_objects(tile) for tile in tiles)
    slots = max(1, per_thread * max(1, threads))
    chunks: List[List[Tile]] = []
    current: List[Tile] = []
    held = 0
    for tile in tiles:
        if not current:
            target = min(max_objects, left // slots)
        current.append(tile)
        held += _objects(tile)
        if held >= target:
            chunks.append(current)
            left -= held
            current, held = [], 0
    if current:
        chunks.append(current)
    return chunks


# The template bank of this worker process's last run, by its constructor arguments (one
# only: a bank is immutable, and runs of one survey share their bank settings).
_BANK: Dict[Tuple[Tuple[str, float], ...], TemplateBank] = {}
_BANK_LOCK = threading.Lock()


def _bank(parameters: Dict[str, float]) -> TemplateBank:
    """The bank with these constructor arguments, built at most once per process in a row."""
    key = tuple(sorted(parameters.items()))
    with _BANK_LOCK:
        bank = _BANK.get(key)
        if bank is None:
            _BANK.clear()
            bank = _BANK[key] = TemplateBank(**parameters)
        return bank


class _ContextPlugin(WorkerPlugin):
    """Holds a run's context on a worker; pickled once per worker with the run's inputs."""

    def __init__(self, inputs: RunInputs, pause_profiler: bool) -> None:
        self.inputs = inputs
        self.name = _plugin_name(inputs.key)
        self.pause_profiler = pause_profiler
        self.context: Optional[WorkerContext] = None
        self._paused: List[Any] = []

    def setup(self, worker: Any) -> None:
        self.context = self.inputs.build_context(_bank(self.inputs.bank))
        if self.pause_profiler and worker is not None:
            callbacks = getattr(worker, "periodic_callbacks", {})
            for name in _PROFILER_CALLBACKS:
                callback = callbacks.get(name)
                if callback is not None and callback.is_running():
                    callback.stop()
                    self._paused.append(callback)

    def teardown(self, worker: Any) -> None:
        self.context = None
        for callback in self._paused:
            callback.start()
        self._paused = []


def _context(name: str) -> WorkerContext:
    plugin = get_worker().plugins[name]
    if plugin.context is None:  # defensive: setup always runs first on a live worker
        plugin.setup(None)
    return plugin.context


def _dask_batch(name: str, tasks: Sequence[GroupTask]) -> List[GroupResult]:
    """One tile, raising if it fails (so that the scheduler retries it)."""
    return measure_batch(_context(name), tasks)


def _dask_chunk(name: str, tiles: Sequence[Tile]) -> List[TileOutcome]:
    """The tiles of a chunk, one after the other; a tile that raises is reported, not
    raised, so that the chunk's other tiles keep their results."""
    context = _context(name)
    outcomes: List[TileOutcome] = []
    for tile in tiles:
        try:
            outcomes.append((measure_batch(context, tile), None))
        except Exception as error:
            outcomes.append((None, f"{type(error).__name__}: {error}"))
    return outcomes


def _threads(client: Any) -> Tuple[int, int]:
    workers = client.scheduler_info().get("workers", {})
    return max(1, len(workers)), max(1, sum(int(w.get("nthreads", 1))
                                            for w in workers.values()))


class DaskExecutor:
    """Run the tasks on a ``dask.distributed`` cluster through `client`.

    Parameters
    ----------
    inputs : RunInputs
    client : distributed.Client
    """

    def __init__(self, inputs: RunInputs, client: Any) -> None:
        self.inputs = inputs
        self.client = client
        self.workers, self.threads = _threads(client)

    def _flagged(self, tile: Tile, error: Any) -> List[GroupResult]:
        log.error("tasks %s failed on the cluster (%s); their objects are flagged",
                  [t.task_id for t in tile], error)
        results = []
        for task in tile:
            result = failed_result(self.inputs.catalogue, task)
            # Not measured: a run directory does not keep it (run.py).
            result.executor_failed = True
            results.append(result)
        return results

    def run(self, tiles: Sequence[Tile]) -> Iterator[GroupResult]:
        """Yield each task's result as its chunk of tiles finishes."""
        if not any(tiles):  # all resumed: do not send the inputs for nothing
            return
        plugin = _ContextPlugin(self.inputs, PAUSE_WORKER_PROFILER)
        self.client.register_plugin(plugin, name=plugin.name)
        futures: List[Any] = []
        submitted: Dict[str, Tuple[bool, List[Tile]]] = {}  # key: (a lone retry?, tiles)

        def submit(function: Any, work: Any, retries: int, lone: bool) -> Any:
            future = self.client.submit(function, plugin.name, work, pure=False,
                                        retries=retries)
            futures.append(future)
            submitted[future.key] = (lone, [work] if lone else list(work))
            return future

        for chunk in chunk_tiles(tiles, self.threads, MAX_TASK_OBJECTS, CHUNKS_PER_THREAD):
            submit(_dask_chunk, chunk, RETRIES, lone=False)
        pending = as_completed(futures, loop=self.client.loop)
        try:
            for future in pending:
                lone, chunk = submitted[future.key]
                if future.status == "error":
                    for tile in chunk:
                        yield from self._flagged(tile, future.exception())
                    continue
                if lone:
                    yield from future.result()
                    continue
                for tile, (results, error) in zip(chunk, future.result()):
                    if results is not None:
                        yield from results
                    elif RETRIES > 0:
                        log.warning("tasks %s raised (%s); run again",
                                    [t.task_id for t in tile], error)
                        pending.add(submit(_dask_batch, list(tile), RETRIES - 1, lone=True))
                    else:
                        yield from self._flagged(tile, error)
        finally:
            self.client.cancel(futures)
            try:
                self.client.unregister_worker_plugin(plugin.name)
            except Exception as error:  # the cluster may be gone: nothing is left to free
                log.debug("could not unregister %s: %s", plugin.name, error)
