"""Checkpoints of a catalogue run: finished groups as JSON lines, appended as they finish.

The first line is a header with the format version and a fingerprint of everything that
determines the rows: the inputs' pixels and metadata, the catalogue, every setting, the
package version and the versions of the flag definitions. A checkpoint written by another
run (other inputs, other settings, or another version of lensmc) is refused instead of
mixing rows. A torn last line, from a run killed while writing, is dropped on resume.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from typing import Any, Dict, Iterable, Mapping, Optional, Sequence, Set, TextIO, Tuple

import numpy as np

from .. import __version__
from ..errors import InvalidArgumentError
from ..measure import FLAGS_VERSION
from .catalogue import PIPELINE_FLAGS_VERSION
from .group_measurement import GroupResult
from .inputs import ExposureInput, PSFInput
from .rows import plain_row

__all__ = ["CHECKPOINT_VERSION", "fingerprint", "Checkpoint"]

log = logging.getLogger(__name__)

#: Version of the checkpoint format (3: the fingerprint covers the package and flag versions).
CHECKPOINT_VERSION = 3

Done = Dict[int, Tuple[list, Dict[int, np.ndarray]]]


def fingerprint(exposures: Sequence[ExposureInput], psfs: Sequence[PSFInput],
                catalogue: Mapping[str, np.ndarray], settings: Mapping[str, Any]) -> str:
    """A hex digest of everything that determines the rows.

    Parameters
    ----------
    exposures, psfs : sequences of ExposureInput and PSFInput
    catalogue : dict of numpy.ndarray
        ``id``, ``ra``, ``dec``, ``size``.
    settings : mapping
        Every setting of the run as plain values (pipeline and measurement configs).
    """
    digest = hashlib.sha256()
    summary = {"settings": settings, "lensmc": __version__, "flags_version": FLAGS_VERSION,
               "pipeline_flags_version": PIPELINE_FLAGS_VERSION,
               "exposures": [(e.name, e.image.shape, e.zero_point, e.gain, e.exposure_time,
                              e.bias) for e in exposures],
               "psfs": [(p.name, p.oversampling, p.centre,
                         None if p.image is None else p.image.shape) for p in psfs]}
    digest.update(json.dumps(summary, sort_keys=True, default=str).encode())
    for key in ("id", "ra", "dec", "size"):
        digest.update(np.ascontiguousarray(catalogue[key]).tobytes())
    for e in exposures:
        for array in (e.image, e.weight, e.mask, e.segmentation):
            digest.update(b"-" if array is None else np.ascontiguousarray(array).tobytes())
    for p in psfs:
        if p.image is not None:
            digest.update(np.ascontiguousarray(p.image).tobytes())
    return digest.hexdigest()


class Checkpoint:
    """A run's checkpoint file: :meth:`resume` reads it, :meth:`append` adds a group.

    Parameters
    ----------
    path : str or os.PathLike
    run_fingerprint : str
        From :func:`fingerprint`.
    """

    def __init__(self, path: "str | os.PathLike[str]", run_fingerprint: str) -> None:
        self.path = str(path)
        self.fingerprint = run_fingerprint
        self._sink: Optional[TextIO] = None

    def resume(self, task_ids: Iterable[int]) -> Done:
        """The finished tasks among `task_ids` (rows and chains by task id); the file is
        rewritten without unreadable lines, or started with a header when empty.

        Raises
        ------
        InvalidArgumentError
            If the file is not a checkpoint of this version or of this run.
        """
        done = self._read(set(task_ids))
        if not done:
            with open(self.path, "w") as handle:
                handle.write(json.dumps({"lensmc_checkpoint": CHECKPOINT_VERSION,
                                         "fingerprint": self.fingerprint}) + "\n")
        return done

    def _read(self, task_ids: Set[int]) -> Done:
        done: Done = {}
        path = self.path
        if not os.path.exists(path) or os.path.getsize(path) == 0:
            return done
        with open(path) as handle:
            lines = handle.read().split("\n")
        try:
            header = json.loads(lines[0])
        except json.JSONDecodeError:
            header = {}
        if not isinstance(header, dict) or header.get("lensmc_checkpoint") != CHECKPOINT_VERSION:
            raise InvalidArgumentError(f"checkpoint {path}: not a lensmc checkpoint (version "
                                       f"{CHECKPOINT_VERSION}); remove it or choose another file")
        if header.get("fingerprint") != self.fingerprint:
            raise InvalidArgumentError(f"checkpoint {path}: written for other inputs, settings "
                                       f"or lensmc version; remove it to start again")
        kept = [lines[0]]
        for number, line in enumerate(lines[1:], start=2):
            if not line.strip():
                continue
            try:
                record = json.loads(line)
                task = int(record["task"])
                rows, chains = record["rows"], record.get("chains", {})
            except (json.JSONDecodeError, KeyError, TypeError, ValueError):
                log.warning("checkpoint %s: ignoring unreadable line %d (an interrupted write)",
                            path, number)
                continue
            if task in task_ids and task not in done:
                done[task] = (rows, {int(k): np.asarray(v, dtype=np.float64)
                                     for k, v in chains.items()})
                kept.append(line)
        temporary = f"{path}.tmp{os.getpid()}"
        with open(temporary, "w") as handle:
            handle.write("\n".join(kept) + "\n")
        os.replace(temporary, path)
        return done

    def append(self, result: GroupResult) -> None:
        """Record one finished task (flushed at once, so a killed run loses at most it)."""
        if self._sink is None:
            self._sink = open(self.path, "a")
        record: Dict[str, Any] = {"task": result.task_id,
                                  "rows": [plain_row(r) for r in result.rows]}
        if result.chains:
            record["chains"] = {str(k): np.asarray(v).tolist() for k, v in result.chains.items()}
        self._sink.write(json.dumps(record) + "\n")
        self._sink.flush()

    def close(self) -> None:
        """Close the file (appending again reopens it)."""
        if self._sink is not None:
            self._sink.close()
            self._sink = None
