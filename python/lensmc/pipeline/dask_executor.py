"""Running a catalogue's tasks on a ``dask.distributed`` cluster.

The run's inputs travel once per worker, inside a worker plugin that builds the worker's
context in its ``setup`` (also on workers that join late or replace a lost one). The
plugin is registered under a name keyed by the run's fingerprint, tasks look it up on
their worker, and it is removed when the run ends. A tile lost with its worker is rerun
by the scheduler; its rows are recorded once, when it first completes. A tile that raises
(the group function itself never does; a worker can still fail, e.g. out of memory) is
retried, and if it keeps failing its objects come back flagged MEASUREMENT_ERROR.
"""

from __future__ import annotations

import logging
from typing import Any, Iterator, List, Optional, Sequence

from distributed import WorkerPlugin, as_completed, get_worker

from .executor import RETRIES, RunInputs, measure_batch
from .group_measurement import GroupResult, WorkerContext, failed_result
from .tasks import GroupTask

__all__ = ["DaskExecutor", "RETRIES"]

log = logging.getLogger(__name__)


def _plugin_name(key: str) -> str:
    return f"lensmc-run-{key[:16]}"


class _ContextPlugin(WorkerPlugin):
    """Holds a run's context on a worker; pickled once per worker with the run's inputs."""

    def __init__(self, inputs: RunInputs) -> None:
        self.inputs = inputs
        self.name = _plugin_name(inputs.key)
        self.context: Optional[WorkerContext] = None

    def setup(self, worker: Any) -> None:
        self.context = self.inputs.build_context()

    def teardown(self, worker: Any) -> None:
        self.context = None


def _dask_batch(name: str, tasks: Sequence[GroupTask]) -> List[GroupResult]:
    plugin = get_worker().plugins[name]
    if plugin.context is None:  # defensive: setup always runs first on a live worker
        plugin.setup(None)
    return measure_batch(plugin.context, tasks)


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
        self.workers = max(1, len(client.scheduler_info().get("workers", {})))

    def run(self, tiles: Sequence[Sequence[GroupTask]]) -> Iterator[GroupResult]:
        """Yield each task's result as its tile finishes."""
        if not any(tiles):  # all resumed: do not send the inputs for nothing
            return
        plugin = _ContextPlugin(self.inputs)
        self.client.register_plugin(plugin, name=plugin.name)
        futures, submitted = [], {}
        for tile in tiles:
            future = self.client.submit(_dask_batch, plugin.name, list(tile), pure=False,
                                        retries=RETRIES)
            futures.append(future)
            submitted[future.key] = tile
        try:
            for future in as_completed(futures, loop=self.client.loop):
                if future.status == "error":
                    log.error("tasks %s failed on the cluster (%s); their objects are "
                              "flagged", [t.task_id for t in submitted[future.key]],
                              future.exception())
                    for task in submitted[future.key]:
                        result = failed_result(self.inputs.catalogue, task)
                        # Not measured: a run directory does not keep it (run.py).
                        result.executor_failed = True
                        yield result
                    continue
                yield from future.result()
        finally:
            self.client.cancel(futures)
            try:
                self.client.unregister_worker_plugin(plugin.name)
            except Exception as error:  # the cluster may be gone: nothing is left to free
                log.debug("could not unregister %s: %s", plugin.name, error)
