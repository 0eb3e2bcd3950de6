"""A run directory: the finished sky tiles of a catalogue run, one file each, and a manifest.

``manifest.json`` is written once, when the directory is started. It records the format
version, the run's :func:`fingerprint` (everything that determines the rows: the inputs'
pixels and metadata, the catalogue, every setting, the package version and the versions of
the flag definitions), those versions in plain words, the tile grid (:mod:`.tiles`) and the
list of tiles with their tasks. A directory of another run (other inputs, settings, lensmc
version or tile size) is refused instead of mixing rows.

Each tile, once all its groups are measured, is written as ``tile-NNNNNN.jsonl``: to a
temporary file in the same directory, synced, then renamed onto its name, so a tile file is
either absent or whole. The file is JSON lines: a header (format version, fingerprint, tile
number and task ids), then one line per task with its rows and chains. JSON is used rather
than a FITS table because it carries the rows and the chains (of any length) of a task
together, it is checked line by line against the record table (:func:`check_line`), and
Python writes every float as the shortest text that reads back to the same bits (NaN and
infinities included), so rows round-trip value for value.

When a run starts again on the directory, a tile whose file is present and passes every
check is skipped; a tile file that fails (edited, torn by a copy, bytes that are not UTF-8)
is reported and its tile measured again. The directory is locked (``.lock``, an advisory
``flock``) while a run uses it, so two runs cannot write to it at once.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import logging
import os
import tempfile
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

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

__all__ = ["RUN_FORMAT_VERSION", "MANIFEST", "fingerprint", "check_line", "tile_file_name",
           "RunDirectory"]

log = logging.getLogger(__name__)

#: Version of the run directory format (manifest and tile files).
RUN_FORMAT_VERSION = 1
#: The manifest's file name in a run directory.
MANIFEST = "manifest.json"
_LOCK = ".lock"
_TEMPORARY_PREFIX = ".tile-"

#: Rows and chains of finished tasks, by task id.
Done = Dict[int, Tuple[list, Dict[int, np.ndarray]]]

_COLUMN_NAMES = frozenset(c.name for c in record_table.COLUMNS)


def fingerprint(exposures: Sequence[ExposureInput], psfs: Sequence[PSFInput],
                catalogue: Mapping[str, np.ndarray], settings: Mapping[str, Any]) -> str:
    """A hex digest of everything that determines the rows.

    Parameters
    ----------
    exposures, psfs : sequences of ExposureInput and PSFInput
    catalogue : dict of numpy.ndarray
        ``id``, ``ra``, ``dec``, ``size``, and ``footprint`` when the run groups or masks
        by light footprints (they come from the catalogue's fluxes and sizes).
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
    for key in ("id", "ra", "dec", "size", "footprint"):
        if key in catalogue:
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
    """What is wrong with a decoded task line of a tile file for `task`, or None when usable.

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




def tile_file_name(index: int) -> str:
    """The file name of tile `index` (its position in the run's list of tiles)."""
    return f"tile-{index:06d}.jsonl"


def _sync_directory(path: str) -> None:
    """Make a rename in directory `path` durable (where the platform allows it)."""
    with contextlib.suppress(OSError):
        descriptor = os.open(path, os.O_RDONLY)
        try:
            os.fsync(descriptor)
        finally:
            os.close(descriptor)


def _write_atomically(directory: str, name: str, data: bytes) -> None:
    """Write `data` to `directory`/`name` through a synced temporary file and a rename."""
    target = os.path.join(directory, name)
    try:
        descriptor, temporary = tempfile.mkstemp(prefix=_TEMPORARY_PREFIX, suffix=".part",
                                                 dir=directory)
    except OSError as error:
        raise OutputWriteError(error.errno, f"cannot write {target}: "
                               f"{error.strerror or error}") from None
    try:
        with os.fdopen(descriptor, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temporary, target)
    except OSError as error:
        with contextlib.suppress(OSError):
            os.unlink(temporary)
        raise OutputWriteError(error.errno, f"cannot write {target}: "
                               f"{error.strerror or error}") from None
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(temporary)
        raise
    _sync_directory(directory)


def _plan(tiles: Sequence[Sequence[GroupTask]]) -> List[Dict[str, Any]]:
    """The manifest's list of tiles: file name, task ids and number of objects of each."""
    return [{"file": tile_file_name(k), "tasks": [t.task_id for t in tile],
             "objects": sum(len(t.members) for t in tile)} for k, tile in enumerate(tiles)]


class RunDirectory:
    """The run directory of a catalogue run: :meth:`open` resumes, :meth:`write_tile` adds.

    Parameters
    ----------
    path : str or os.PathLike
        The directory; created (not its parents) when missing.
    run_fingerprint : str
        From :func:`fingerprint`.
    tile_size : float or None
        The tile grid's cell side, arcsec (None: the whole field is one tile); a directory
        started with another tile size is refused, since its tiles are other sets of groups.
    """

    def __init__(self, path: "str | os.PathLike[str]", run_fingerprint: str,
                 tile_size: Optional[float]) -> None:
        self.path = os.fspath(path)
        self.fingerprint = run_fingerprint
        self.tile_size = None if tile_size is None else float(tile_size)
        self._lock: Optional[int] = None
        self._tiles: List[List[GroupTask]] = []

    def _error(self, what: str) -> InvalidArgumentError:
        return InvalidArgumentError(f"run_dir (--run-dir) {self.path}: {what}")

    def manifest(self, tiles: Sequence[Sequence[GroupTask]], objects: int) -> Dict[str, Any]:
        """The manifest of this run with `tiles` (its whole list, in order)."""
        return {"lensmc_run": RUN_FORMAT_VERSION, "fingerprint": self.fingerprint,
                "versions": {"lensmc": __version__, "flags": FLAGS_VERSION,
                             "pipeline_flags": PIPELINE_FLAGS_VERSION},
                "tile_grid": {"kind": "declination bands cut in right ascension",
                              "tile_size_arcsec": self.tile_size},
                "objects": int(objects), "tiles": _plan(tiles)}

    def open(self, tiles: Sequence[Sequence[GroupTask]], object_ids: Sequence[int]) -> Done:
        """Lock the directory, start or check its manifest, and read its finished tiles.

        Parameters
        ----------
        tiles : sequence of sequences of GroupTask
            Every tile of the run, in order (:func:`~.tiles.build_tiles` of all tasks).
        object_ids : sequence of int
            The catalogue's ids (``catalogue["id"]``), to check the tiles' OBJECT_IDs.

        Returns
        -------
        dict
            Rows and chains by task id, of the tasks of every usable tile file.

        Raises
        ------
        InvalidArgumentError
            If the path cannot be a run directory, the directory is of another run, format
            or tile size, or another run holds its lock; the message names ``run_dir``
            (``--run-dir``) and, for the tile size, ``tile_size`` (``--tile-size``).
        """
        self._tiles = [list(tile) for tile in tiles]
        self._prepare()
        try:
            expected = self.manifest(self._tiles, len(object_ids))
            self._check_manifest(expected)
            done: Done = {}
            for k, tile in enumerate(self._tiles):
                done.update(self._read_tile(k, tile, object_ids))
            return done
        except BaseException:
            self.close()
            raise

    def _prepare(self) -> None:
        """Create the directory if needed, lock it and remove temporary files of a killed
        run (only the lock holder writes, so no temporary file is in use)."""
        path = self.path
        if os.path.exists(path) and not os.path.isdir(path):
            raise self._error("is not a directory (a run resumes from a run directory of "
                              "tile files; a checkpoint file of an older lensmc cannot be "
                              "used)")
        parent = os.path.dirname(os.path.abspath(path))
        if not os.path.isdir(parent):
            raise self._error(f"its parent directory {parent} does not exist")
        try:
            os.makedirs(path, exist_ok=True)
            descriptor = os.open(os.path.join(path, _LOCK), os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as error:
            raise self._error(f"cannot be created or written "
                              f"({error.strerror or error})") from None
        try:
            fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(descriptor)
            raise self._error("in use by another run (it holds the directory's lock); wait "
                              "for that run to finish or choose another run directory") from None
        self._lock = descriptor
        for name in os.listdir(path):
            if name.startswith(_TEMPORARY_PREFIX):
                with contextlib.suppress(OSError):
                    os.unlink(os.path.join(path, name))

    def _check_manifest(self, expected: Dict[str, Any]) -> None:
        manifest_path = os.path.join(self.path, MANIFEST)
        if not os.path.exists(manifest_path):
            strangers = sorted(n for n in os.listdir(self.path) if n != _LOCK)
            if strangers:
                raise self._error(f"has no {MANIFEST} but holds other files ({strangers[0]}, "
                                  f"...): not a lensmc run directory; choose an empty or new "
                                  f"directory")
            text = json.dumps(expected, indent=1) + "\n"
            with interrupts.deferred():
                _write_atomically(self.path, MANIFEST, text.encode())
            return
        try:
            with open(manifest_path, "rb") as handle:
                manifest = json.loads(handle.read().decode("utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            manifest = None
        if not isinstance(manifest, dict) or manifest.get("lensmc_run") != RUN_FORMAT_VERSION:
            raise self._error(f"{MANIFEST} is not a lensmc run manifest (format version "
                              f"{RUN_FORMAT_VERSION}); remove the directory or choose another")
        if manifest.get("fingerprint") != self.fingerprint:
            raise self._error(f"written for other inputs, settings or lensmc version "
                              f"(versions {manifest.get('versions')!r}; the run's fingerprint "
                              f"differs); choose another run directory or remove it to start "
                              f"again")
        grid = manifest.get("tile_grid")
        size = grid.get("tile_size_arcsec") if isinstance(grid, dict) else "unknown"
        if size != self.tile_size:
            raise self._error(f"started with tile_size (--tile-size) {size} arcsec, this run "
                              f"has {self.tile_size}; rerun with the same tile size or choose "
                              f"another run directory")
        if manifest.get("tiles") != expected["tiles"]:
            raise self._error(f"{MANIFEST} lists other tiles than this run's; remove the "
                              f"directory or choose another")

    def _read_tile(self, index: int, tile: Sequence[GroupTask],
                   object_ids: Sequence[int]) -> Done:
        """The tasks of tile `index` from its file, or nothing if absent or not usable."""
        name = tile_file_name(index)
        path = os.path.join(self.path, name)
        try:
            with open(path, "rb") as handle:
                data = handle.read()
        except FileNotFoundError:
            return {}
        except OSError as error:
            problem: Optional[str] = f"cannot be read ({error.strerror or error})"
            data = b""
        else:
            problem = None
        done: Done = {}
        if problem is None:
            problem = self._parse_tile(data, index, tile, object_ids, done)
        if problem is not None:
            log.warning("run directory %s: tile file %s is not usable (%s); its tile is "
                        "measured again", self.path, name, problem)
            return {}
        return done

    def _parse_tile(self, data: bytes, index: int, tile: Sequence[GroupTask],
                    object_ids: Sequence[int], done: Done) -> Optional[str]:
        """Fill `done` from the bytes of a tile file; returns what is wrong, or None."""
        lines = [line for line in data.split(b"\n") if line.strip()]
        records = []
        for number, line in enumerate(lines, start=1):
            try:
                records.append(json.loads(line.decode("utf-8")))
            except UnicodeDecodeError:
                return f"line {number}: bytes that are not UTF-8"
            except json.JSONDecodeError:
                return f"line {number}: not JSON"
        ids = [t.task_id for t in tile]
        header = records[0] if records else None
        if not (isinstance(header, dict) and header.get("lensmc_tile") == RUN_FORMAT_VERSION
                and header.get("fingerprint") == self.fingerprint
                and header.get("tile") == index and header.get("tasks") == ids):
            return "line 1: not the header of this run's tile"
        if len(records) != len(tile) + 1:
            return f"{len(records) - 1} task lines for {len(tile)} tasks"
        for number, (task, record) in enumerate(zip(tile, records[1:]), start=2):
            if not isinstance(record, dict) or record.get("task") != task.task_id \
                    or isinstance(record.get("task"), bool):
                return f"line {number}: not task {task.task_id}"
            problem = check_line(record, task, [int(object_ids[m]) for m in task.members])
            if problem is not None:
                return f"line {number}: {problem}"
            done[task.task_id] = (record["rows"],
                                  {int(k): np.asarray(v, dtype=np.float64)
                                   for k, v in record.get("chains", {}).items()})
        return None

    def write_tile(self, index: int, results: Sequence[GroupResult]) -> None:
        """Write tile `index` from its tasks' results, atomically (a signal waits for it).

        Raises
        ------
        OutputWriteError
            If the file cannot be written (the directory is left without it).
        """
        by_id = {r.task_id: r for r in results}
        tile = self._tiles[index]
        lines = [json.dumps({"lensmc_tile": RUN_FORMAT_VERSION,
                             "fingerprint": self.fingerprint, "tile": index,
                             "tasks": [t.task_id for t in tile]})]
        for task in tile:
            result = by_id[task.task_id]
            record: Dict[str, Any] = {"task": task.task_id,
                                      "rows": [plain_row(r) for r in result.rows]}
            if result.chains:
                record["chains"] = {str(k): np.asarray(v).tolist()
                                    for k, v in result.chains.items()}
            lines.append(json.dumps(record))
        data = ("\n".join(lines) + "\n").encode()
        # SIGINT/SIGTERM wait until the file has its name (lensmc.interrupts).
        with interrupts.deferred():
            _write_atomically(self.path, tile_file_name(index), data)

    def close(self) -> None:
        """Release the directory's lock."""
        if self._lock is not None:
            os.close(self._lock)
            self._lock = None
