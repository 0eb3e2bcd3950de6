"""Progress over objects and the summary of a run (objects per second, flags by name)."""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from typing import Dict, Iterable, Mapping, Optional, Tuple

from tqdm import tqdm

from .catalogue import ALL_FLAGS
from .group_measurement import GroupResult

__all__ = ["Progress", "RunSummary", "summarise"]


class Progress:
    """A progress bar over objects (resumed ones count as done from the start)."""

    def __init__(self, total: int, done: int, enabled: bool, executor: str) -> None:
        self._bar = tqdm(total=total, initial=done, disable=not enabled, unit="obj",
                         desc=f"measuring ({executor})", file=sys.stderr)

    def update(self, result: GroupResult) -> None:
        """Count the objects of one finished task."""
        self._bar.update(len(result.rows))

    def close(self) -> None:
        self._bar.close()


@dataclass
class RunSummary:
    """What a run did.

    Attributes
    ----------
    objects : int
        Rows of the catalogue.
    measured : int
        Objects measured by this run (the rest came from a run directory).
    seconds : float
        Wall time of the measurement.
    executor : str
        ``in-process``, ``processes`` or ``dask``.
    workers : int
    flags : dict
        Rows with each flag set, by flag name (only flags that occur).
    per_worker : dict
        By worker name (``host:pid``): (objects measured, seconds spent measuring them).
    """

    objects: int
    measured: int
    seconds: float
    executor: str
    workers: int
    flags: Dict[str, int] = field(default_factory=dict)
    per_worker: Dict[str, Tuple[int, float]] = field(default_factory=dict)

    def worker_rates(self) -> Dict[str, float]:
        """Objects per second of measuring time, by worker."""
        return {name: (n / t if t > 0 else 0.0) for name, (n, t) in self.per_worker.items()}

    @property
    def objects_per_second(self) -> float:
        """Objects measured by this run per wall-clock second (0 if none)."""
        return self.measured / self.seconds if self.seconds > 0 else 0.0

    @property
    def failures(self) -> int:
        """Rows whose group raised in the engine (MEASUREMENT_ERROR)."""
        return self.flags.get("MEASUREMENT_ERROR", 0)

    def __str__(self) -> str:
        flags = ", ".join(f"{name} {count}" for name, count in self.flags.items()) or "none"
        text = (f"{self.measured} of {self.objects} objects measured in {self.seconds:.1f} s "
                f"({self.objects_per_second:.2f} objects/s, {self.executor}, "
                f"{self.workers} worker(s)); failures {self.failures}; flags: {flags}")
        if self.per_worker:
            rates = self.worker_rates()
            text += "; per worker: " + ", ".join(
                f"{name} {self.per_worker[name][0]} obj at {rates[name]:.2f}/s"
                for name in sorted(self.per_worker))
        return text


def summarise(rows: Iterable[Mapping[str, object]], measured: int, seconds: float,
              executor: str, workers: int,
              per_worker: Optional[Mapping[str, Tuple[int, float]]] = None) -> RunSummary:
    """The :class:`RunSummary` of a run from its rows (and the per-worker counts)."""
    rows = list(rows)
    counts = {}
    for name, bit in sorted(ALL_FLAGS.items(), key=lambda item: item[1]):
        n = sum(1 for r in rows if int(r["FIT_FLAGS"]) & bit)
        if n:
            counts[name] = n
    return RunSummary(len(rows), measured, seconds, executor, workers, counts,
                      dict(per_worker or {}))
