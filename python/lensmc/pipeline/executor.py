"""How a run's tasks are executed: in this process, in a local pool of processes, or on a
``dask.distributed`` cluster, all through the same :func:`measure_batch`.

A worker gets the run once, as a :class:`RunInputs` (exposures, PSFs, catalogue columns,
settings as plain values, the template bank's parameters: all picklable), and builds its
:class:`~.group_measurement.WorkerContext` from it; tasks then carry only catalogue row
numbers. Nothing relies on fork: the local pool starts its workers from a clean interpreter
("forkserver" or "spawn"), and a Dask worker may run on another machine.

- :class:`InProcessExecutor`: the caller's process, with the caller's objects.
- :class:`ThreadExecutor`: ``threads`` threads of the caller's process, sharing its context.
- :class:`LocalPoolExecutor`: ``workers`` local processes; the pool's initializer builds
  each worker's context once. A tile that raises, or whose worker process dies, is run
  again (:data:`RETRIES` times), then its objects come back flagged MEASUREMENT_ERROR, as
  on a Dask cluster.
- :class:`~.dask_executor.DaskExecutor`: a ``distributed.Client`` (in its own module, so
  that Dask is imported only when used).

Tasks are sent by sky tile (:mod:`.tiles`), one tile per call of :func:`measure_batch`, in
the order of the tiles' first tasks. Results come back in completion order;
the run orders the rows by catalogue position, so the output does not depend on the
executor or the number of workers.
"""

from __future__ import annotations

import concurrent.futures
import inspect
import logging
import multiprocessing
import os
import signal
import socket
import time
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import (TYPE_CHECKING, Any, Dict, Iterator, List, Mapping, Optional, Sequence,
                    Set)

import numpy as np

from ..errors import InvalidArgumentError
from ..rendering import TemplateBank
from .fits_windows import release_windows
from .group_measurement import GroupResult, WorkerContext, failed_result, measure_group_task
from .inputs import ExposureInput, PSFInput
from .tasks import GroupTask

if TYPE_CHECKING:  # run.py imports this module
    from .run import PipelineConfig

__all__ = ["RunInputs", "measure_batch", "InProcessExecutor", "ThreadExecutor",
           "LocalPoolExecutor", "connect"]

log = logging.getLogger(__name__)

#: Seconds to wait for a scheduler before giving up.
CONNECT_TIMEOUT = 10.0
#: Times a failed tile is run again on the local pool before its objects are flagged (as
#: on a Dask cluster: :data:`.dask_executor.RETRIES`).
RETRIES = 2
#: How the local pool starts its workers. Both start from a clean interpreter and get the
#: run only from the initializer's argument; "forkserver" forks them from a server process
#: that has imported lensmc once, so a pool starts in a fraction of a second after the
#: first (about 0.2 s against 3-10 s with "spawn", which is the fallback where there is no
#: forkserver).
START_METHOD = "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() \
    else "spawn"


def worker_name() -> str:
    """This process as the run's summary and log name a worker: ``host:pid`` (asked at
    each call: a forked worker has another pid than the process it came from)."""
    return f"{socket.gethostname()}:{os.getpid()}"


def bank_parameters(bank: TemplateBank) -> Dict[str, float]:
    """The constructor arguments that rebuild `bank` (its profile configuration)."""
    names = [n for n in inspect.signature(TemplateBank.__init__).parameters if n != "self"]
    return {n: getattr(bank.config, n) for n in names}


@dataclass
class RunInputs:
    """Everything a worker needs for a run, as picklable values.

    Attributes
    ----------
    key : str
        The run's fingerprint (names the Dask worker plugin).
    exposures, psfs : lists of ExposureInput and PSFInput
        PSFs given as callables must be picklable to run outside this process.
    catalogue : dict of numpy.ndarray
    config : PipelineConfig
    measure_config : dict
        The measurement settings as plain values (``measure_config_to_dict``).
    bank : dict
        The template bank's constructor arguments.
    zero_point : float
    """

    key: str
    exposures: List[ExposureInput]
    psfs: List[PSFInput]
    catalogue: Mapping[str, np.ndarray]
    config: "PipelineConfig"
    measure_config: Dict[str, Any]
    bank: Dict[str, float]
    zero_point: float

    def build_context(self, bank: Optional[TemplateBank] = None) -> WorkerContext:
        """The worker context of this run (a new template bank unless one is given)."""
        from .run import measure_config_from_dict  # run.py imports this module

        return WorkerContext(
            exposures=self.exposures, psfs=self.psfs, catalogue=self.catalogue,
            config=self.config, measure_config=measure_config_from_dict(self.measure_config),
            bank=bank or TemplateBank(**self.bank), zero_point=self.zero_point,
            factors=[e.electron_rate_factor(self.zero_point) for e in self.exposures])


def measure_batch(context: WorkerContext, tasks: Sequence[GroupTask]) -> List[GroupResult]:
    """Measure a tile's tasks, in order; the one task function of every executor.

    Files read by windows are closed afterwards, so what a worker holds between tiles
    does not grow with the exposures it has read from."""
    results = []
    try:
        for task in tasks:
            start = time.perf_counter()
            result = measure_group_task(context, task)
            # Who measured the task and for how long, for the run's per-worker rates and
            # its log (not part of the rows).
            result.worker = worker_name()
            result.seconds = time.perf_counter() - start
            results.append(result)
        return results
    finally:
        release_windows(context.exposures)


class InProcessExecutor:
    """Run the tasks in this process, one after the other."""

    def __init__(self, context: WorkerContext) -> None:
        self.context = context
        self.workers = 1

    def run(self, tiles: Sequence[Sequence[GroupTask]]) -> Iterator[GroupResult]:
        """Yield each task's result as it finishes, tile after tile."""
        for tile in tiles:
            yield from measure_batch(self.context, tile)


class ThreadExecutor:
    """Run the tasks on `threads` threads of this process, sharing one context.

    The engine releases the GIL while it measures, and the bank, the convolvers and the
    inputs are read-only (the context's caches are locked), so threads share them all.
    """

    def __init__(self, context: WorkerContext, threads: int) -> None:
        self.context = context
        self.workers = threads

    def run(self, tiles: Sequence[Sequence[GroupTask]]) -> Iterator[GroupResult]:
        """Yield each task's result as its tile finishes."""
        with concurrent.futures.ThreadPoolExecutor(self.workers) as pool:
            futures = [pool.submit(measure_batch, self.context, tile) for tile in tiles]
            try:
                for future in concurrent.futures.as_completed(futures):
                    yield from future.result()
            finally:
                for future in futures:
                    future.cancel()


# The context of the run a pool worker process serves, set by the pool's initializer in
# that process only (the parent never sets it, and a spawned worker inherits nothing), and
# the pool's shared array of which process runs which tile (see `_charged`).
_POOL_WORKER: Dict[str, WorkerContext] = {}
_POOL_RUNNING: List[Any] = []


def _start_pool_worker(inputs: RunInputs, running: Any) -> None:
    # Ctrl-C reaches the whole process group: the parent stops the run in order, so a
    # worker ignores it instead of dying with a traceback of its own.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _POOL_WORKER.clear()
    _POOL_WORKER[inputs.key] = inputs.build_context()
    _POOL_RUNNING[:] = [running]


def _pool_batch(key: str, index: int, tasks: Sequence[GroupTask]) -> List[GroupResult]:
    running = _POOL_RUNNING[0]
    running[index] = os.getpid()  # left set if this process dies in the tile
    try:
        return measure_batch(_POOL_WORKER[key], tasks)
    finally:
        running[index] = 0


def _end_survivors(pool: concurrent.futures.ProcessPoolExecutor, ended: Set[int]) -> None:
    """End the workers left in a broken pool, adding their pids to `ended`. Python 3.11's
    pool joins them without stopping them first, and an idle worker of a forkserver pool
    never returns: the run would hang on the pool's shutdown. (The pool keeps its
    processes in ``_processes``.)"""
    processes = getattr(pool, "_processes", None) or {}
    for pid, process in list(processes.items()):
        if process.is_alive():
            ended.add(pid)
            process.kill()


def _died_by_themselves(processes: Mapping[int, Any], ended: Set[int]) -> Set[int]:
    """The pids of a broken pool's processes that died of their own fault: not ended by
    this module (`ended`), nor by the pool, which ends the others with SIGTERM once one has
    died (an outside SIGTERM therefore cannot be told from it)."""
    return {pid for pid, process in processes.items()
            if pid not in ended and process.exitcode not in (None, 0, -signal.SIGTERM)}


def _charged(lost: Sequence[int], running: Mapping[int, int], culprits: Set[int]) -> Set[int]:
    """Which of the tiles `lost` with a broken pool count a failed attempt.

    Parameters
    ----------
    lost : sequence of int
        The tiles (their numbers) whose futures failed with the pool.
    running : mapping of int to int
        Per tile, the pid of the process that was measuring it when the pool broke (0
        if none: never started, or finished but its result not yet collected).
    culprits : set of int
        Pids of processes that died of their own fault (:func:`_died_by_themselves`).

    Returns
    -------
    set of int
        The tiles that were running in a culprit process; if none can be named, every
        tile that was running; if none was running (a worker died outside any tile),
        every lost tile, so that a pool that keeps breaking still ends the run.
    """
    started = {k for k in lost if running.get(k, 0)}
    blamed = {k for k in started if running[k] in culprits}
    return blamed or started or set(lost)


class LocalPoolExecutor:
    """Run the tasks on `workers` local processes, started from a clean interpreter.

    The inputs are pickled once per worker (as the initializer's argument), not per task.

    Parameters
    ----------
    inputs : RunInputs
    workers : int
    start_method : {"spawn", "forkserver"}, optional
        Default :data:`START_METHOD`. ("fork" is refused: the workers must not depend on
        what the parent process holds.)
    """

    def __init__(self, inputs: RunInputs, workers: int,
                 start_method: Optional[str] = None) -> None:
        start_method = start_method or START_METHOD
        if start_method not in ("spawn", "forkserver"):
            raise InvalidArgumentError(f"start_method: must be 'spawn' or 'forkserver', "
                                       f"got {start_method!r}")
        self.inputs = inputs
        self.workers = workers
        self.start_method = start_method

    def _pool(self, running: Any) -> concurrent.futures.ProcessPoolExecutor:
        context = multiprocessing.get_context(self.start_method)
        if self.start_method == "forkserver":
            # Imported once by the server, not by every worker (only the first server
            # start of the process reads this).
            context.set_forkserver_preload(["lensmc.pipeline.executor"])
        return concurrent.futures.ProcessPoolExecutor(
            self.workers, mp_context=context, initializer=_start_pool_worker,
            initargs=(self.inputs, running))

    def _flagged(self, tile: Sequence[GroupTask], error: BaseException) -> List[GroupResult]:
        log.error("tasks %s failed %d times (%s: %s); their objects are flagged",
                  [t.task_id for t in tile], RETRIES + 1, type(error).__name__, error)
        results = []
        for task in tile:
            result = failed_result(self.inputs.catalogue, task)
            result.executor_failed = True  # not measured: a run directory does not keep it
            results.append(result)
        return results

    def run(self, tiles: Sequence[Sequence[GroupTask]]) -> Iterator[GroupResult]:
        """Yield each task's result as its tile finishes.

        A tile that raises is run again, up to :data:`RETRIES` times, then its objects come
        back flagged MEASUREMENT_ERROR. A worker process that dies breaks the pool: the
        tiles it had not finished are run again on a new pool. An attempt is counted only
        against the tile that was running in the process that died (see :func:`_charged`),
        not against the tiles that other workers were running or had not started.
        """
        tiles = [list(tile) for tile in tiles]
        queue = [(k, 0) for k in range(len(tiles))]
        context = multiprocessing.get_context(self.start_method)
        while queue:
            lost: List[Any] = []
            charged: Set[int] = set()
            ended: Set[int] = set()
            # Per tile, the pid of the worker measuring it (shared with the workers).
            running = context.Array("q", max(1, len(tiles)), lock=False)
            with self._pool(running) as pool:
                futures: Dict[Any, Any] = {}

                def submit(k: int, tries: int) -> None:
                    try:
                        futures[pool.submit(_pool_batch, self.inputs.key, k, tiles[k])] = \
                            (k, tries)
                    except BrokenProcessPool as error:  # broken meanwhile: never started
                        lost.append((k, tries, error))

                for k, tries in queue:
                    submit(k, tries)
                queue = []
                # The pool's processes (started by the submits; looked at again when it breaks).
                processes = dict(getattr(pool, "_processes", None) or {})
                try:
                    while futures:
                        finished, _ = concurrent.futures.wait(
                            futures, return_when=concurrent.futures.FIRST_COMPLETED)
                        for future in finished:
                            k, tries = futures.pop(future)
                            try:
                                results = future.result()
                            except BrokenProcessPool as error:
                                lost.append((k, tries, error))
                                processes.update(getattr(pool, "_processes", None) or {})
                                _end_survivors(pool, ended)
                                continue
                            except Exception as error:
                                if tries < RETRIES:
                                    log.warning("tasks %s raised (%s); run again",
                                                [t.task_id for t in tiles[k]], error)
                                    submit(k, tries + 1)
                                else:
                                    yield from self._flagged(tiles[k], error)
                                continue
                            yield from results
                finally:
                    for future in futures:
                        future.cancel()
                    if lost:
                        _end_survivors(pool, ended)
            if lost:  # the pool has joined its processes: their exit codes are known
                charged = _charged([k for k, _, _ in lost], dict(enumerate(running)),
                                   _died_by_themselves(processes, ended))
            for k, tries, error in lost:
                tries += k in charged
                if tries <= RETRIES:
                    queue.append((k, tries))
                else:
                    yield from self._flagged(tiles[k], error)
            if queue:
                log.warning("a worker process died; %d tile(s) run again on a new pool",
                            len(queue))


def connect(address: str, timeout: float = CONNECT_TIMEOUT) -> Any:
    """A ``distributed.Client`` of the scheduler at `address` (``tcp://HOST:PORT``).

    Raises
    ------
    InvalidArgumentError
        If the scheduler cannot be reached within `timeout` seconds (naming ``scheduler``).
    """
    from distributed import Client

    try:
        return Client(address, timeout=f"{timeout}s", set_as_default=False)
    except (OSError, TimeoutError, ValueError) as error:
        raise InvalidArgumentError(f"scheduler: cannot reach {address} within {timeout:g} s "
                                   f"({type(error).__name__}: {error})") from None
