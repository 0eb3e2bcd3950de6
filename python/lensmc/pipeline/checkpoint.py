"""Checkpoints of a catalogue run: finished groups as JSON lines, appended as they finish.

The first line is a header with the format version and a fingerprint of everything that
determines the rows: the inputs' pixels and metadata, the catalogue, every setting, the
package version and the versions of the flag definitions. A checkpoint written by another
run (other inputs, other settings, or another version of lensmc) is refused instead of
mixing rows. Every other line is checked against the record table when read (task id,
columns and their types, the members' OBJECT_IDs): a line that fails, such as a torn last
line from a run killed while writing, an edited line or bytes that are not UTF-8, is
reported and its group measured again. The file is locked while a run uses it.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import logging
import os
import tempfile
from typing import Any, Dict, Mapping, Optional, Sequence, TextIO, Tuple

import numpy as np

from .. import __version__, interrupts
from .. import record as record_table
from ..errors import InvalidArgumentError
from ..measure import FLAGS_VERSION
from ..output_files import OutputWriteError
from .catalogue import PIPELINE_FLAGS_VERSION
from .group_measurement import GroupResult
from .inputs import ExposureInput, PSFInput
from .rows import plain_row
from .tasks import GroupTask

__all__ = ["CHECKPOINT_VERSION", "fingerprint", "check_line", "Checkpoint"]

log = logging.getLogger(__name__)

#: Version of the checkpoint format (3: the fingerprint covers the package and flag versions).
CHECKPOINT_VERSION = 3

Done = Dict[int, Tuple[list, Dict[int, np.ndarray]]]

_COLUMN_NAMES = frozenset(c.name for c in record_table.COLUMNS)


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


def _value_ok(value: Any, dtype: str) -> bool:
    """Whether a JSON value can be stored in a column of numpy type `dtype`."""
    if isinstance(value, bool):
        return False
    if dtype.startswith("f"):
        return isinstance(value, (int, float))
    if not isinstance(value, int):
        return False
    limits = np.iinfo(np.dtype(dtype))
    return int(limits.min) <= value <= int(limits.max)


def check_line(record: Any, task: GroupTask, member_ids: Sequence[int]) -> Optional[str]:
    """What is wrong with a decoded checkpoint line for `task`, or None when it is usable.

    A usable line has the task's id, one row per member with every catalogue column of
    the record table (:data:`lensmc.record.COLUMNS`) and no other, each of its type, the
    members' OBJECT_IDs and the task's GROUP_ID, and chains (if any) of members only, each
    a table of numbers.
    """
    if not isinstance(record, dict):
        return "not an object"
    rows = record.get("rows")
    if not isinstance(rows, list) or len(rows) != len(member_ids):
        return f"expected {len(member_ids)} rows"
    for row in rows:
        if not isinstance(row, dict):
            return "a row is not an object"
        if set(row) != _COLUMN_NAMES:
            missing = sorted(_COLUMN_NAMES - set(row))
            extra = sorted(set(row) - _COLUMN_NAMES)
            return f"columns missing {missing[:3]} or unknown {extra[:3]}"
        for column in record_table.COLUMNS:
            if not _value_ok(row[column.name], column.dtype):
                return f"column {column.name}: {row[column.name]!r} is not {column.dtype}"
        if row["GROUP_ID"] != task.group_id:
            return f"GROUP_ID {row['GROUP_ID']} is not the task's {task.group_id}"
    if sorted(r["OBJECT_ID"] for r in rows) != sorted(member_ids):
        return "OBJECT_IDs are not the task's members"
    chains = record.get("chains", {})
    if not isinstance(chains, dict):
        return "chains are not an object"
    for key, chain in chains.items():
        if not (key.lstrip("-").isdigit() and int(key) in member_ids):
            return f"chain {key!r} is not of a member"
        try:
            array = np.asarray(chain, dtype=np.float64)
        except (TypeError, ValueError):
            return f"chain {key}: not a table of numbers"
        if array.ndim != 2 and array.size:
            return f"chain {key}: not a table of numbers"
    return None


def _lock(path: str) -> int:
    """A descriptor of `path` (created if missing) holding an exclusive advisory lock."""
    for _ in range(5):
        try:
            descriptor = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as error:
            raise InvalidArgumentError(f"checkpoint {path}: cannot open "
                                       f"({error.strerror or error})") from None
        try:
            fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(descriptor)
            raise InvalidArgumentError(f"checkpoint {path}: in use by another run (it holds "
                                       f"the file's lock); wait for that run to finish or "
                                       f"choose another checkpoint") from None
        # The file may have been replaced between open and lock: lock what the name holds.
        try:
            if os.stat(path).st_ino == os.fstat(descriptor).st_ino:
                return descriptor
        except FileNotFoundError:
            pass
        os.close(descriptor)
    raise InvalidArgumentError(f"checkpoint {path}: keeps being replaced by another process")


class Checkpoint:
    """A run's checkpoint file: :meth:`resume` reads it, :meth:`append` adds a group.

    The file is locked (``fcntl.flock``, advisory) from :meth:`resume` to :meth:`close`,
    so a second run on the same checkpoint is refused instead of both appending.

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
        self._lock: Optional[int] = None

    def resume(self, tasks: Sequence[GroupTask], object_ids: Sequence[int]) -> Done:
        """The finished tasks among `tasks` (rows and chains by task id); the file is
        rewritten without unusable lines, or started with a header when empty.

        Parameters
        ----------
        tasks : sequence of GroupTask
            The run's tasks.
        object_ids : sequence of int
            The catalogue's ids (``catalogue["id"]``), to check each line's OBJECT_IDs.

        Raises
        ------
        InvalidArgumentError
            If the file is not a checkpoint of this version or of this run, or another run
            holds its lock.
        """
        if self._lock is None:
            self._lock = _lock(self.path)
        try:
            done = self._read(tasks, object_ids)
        except BaseException:
            self.close()
            raise
        if not done:
            with open(self.path, "w") as handle:
                handle.write(json.dumps({"lensmc_checkpoint": CHECKPOINT_VERSION,
                                         "fingerprint": self.fingerprint}) + "\n")
        return done

    def _read(self, tasks: Sequence[GroupTask], object_ids: Sequence[int]) -> Done:
        done: Done = {}
        path = self.path
        with open(path, "rb") as handle:
            lines = handle.read().split(b"\n")
        if not lines[0].strip():
            return done
        try:
            header = json.loads(lines[0].decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError):
            header = {}
        if not isinstance(header, dict) or header.get("lensmc_checkpoint") != CHECKPOINT_VERSION:
            raise InvalidArgumentError(f"checkpoint {path}: not a lensmc checkpoint (version "
                                       f"{CHECKPOINT_VERSION}); remove it or choose another file")
        if header.get("fingerprint") != self.fingerprint:
            raise InvalidArgumentError(f"checkpoint {path}: written for other inputs, settings "
                                       f"or lensmc version; remove it to start again")
        by_id = {t.task_id: t for t in tasks}
        kept, dropped = [lines[0]], 0
        for number, line in enumerate(lines[1:], start=2):
            if not line.strip():
                continue
            problem, task, record = None, None, None
            try:
                record = json.loads(line.decode("utf-8"))
                number_ = record.get("task") if isinstance(record, dict) else None
                if isinstance(number_, int) and not isinstance(number_, bool):
                    task = by_id.get(number_)
                if task is None:
                    problem = "no task of this run"
            except UnicodeDecodeError:
                problem = "bytes that are not UTF-8"
            except json.JSONDecodeError:
                problem = "not JSON (an interrupted write?)"
            if problem is None:
                problem = check_line(record, task,
                                     [int(object_ids[m]) for m in task.members])
            if problem is not None:
                dropped += 1
                log.warning("checkpoint %s: line %d is not usable (%s); its group is "
                            "measured again", path, number, problem)
                continue
            if task.task_id not in done:
                done[task.task_id] = (record["rows"],
                                      {int(k): np.asarray(v, dtype=np.float64)
                                       for k, v in record.get("chains", {}).items()})
                kept.append(line)
        if dropped:
            self._rewrite(kept)
        return done

    def _rewrite(self, lines: Sequence[bytes]) -> None:
        """Replace the file by `lines`, keeping the lock: the new file is locked before it
        takes the name, so no other run can slip in between."""
        directory = os.path.dirname(os.path.abspath(self.path))
        descriptor, temporary = tempfile.mkstemp(prefix=".checkpoint.", dir=directory)
        try:
            fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
            with os.fdopen(os.dup(descriptor), "wb") as handle:
                handle.write(b"\n".join(lines) + b"\n")
                handle.flush()
                os.fsync(handle.fileno())
            os.replace(temporary, self.path)
        except BaseException:
            os.close(descriptor)
            with contextlib.suppress(OSError):
                os.unlink(temporary)
            raise
        if self._lock is not None:
            os.close(self._lock)
        self._lock = descriptor

    def append(self, result: GroupResult) -> None:
        """Record one finished task (flushed at once, so a killed run loses at most it)."""
        if self._sink is None:
            self._sink = open(self.path, "a", encoding="utf-8")
        record: Dict[str, Any] = {"task": result.task_id,
                                  "rows": [plain_row(r) for r in result.rows]}
        if result.chains:
            record["chains"] = {str(k): np.asarray(v).tolist() for k, v in result.chains.items()}
        line = json.dumps(record) + "\n"
        # SIGINT/SIGTERM wait until the whole line is on disk (lensmc.interrupts).
        with interrupts.deferred():
            try:
                self._sink.write(line)
                self._sink.flush()
            except OSError as error:
                raise OutputWriteError(error.errno, f"cannot append to checkpoint "
                                       f"{self.path}: {error.strerror or error}") from None

    def close(self) -> None:
        """Close the file and release its lock (appending again reopens the file)."""
        if self._sink is not None:
            self._sink.close()
            self._sink = None
        if self._lock is not None:
            os.close(self._lock)
            self._lock = None
