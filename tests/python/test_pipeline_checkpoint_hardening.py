"""Run directories that cannot wedge a run (:mod:`lensmc.pipeline.checkpoint`): every tile
file is checked against the record table when read, a file that fails (edited rows, wrong
types, bytes that are not UTF-8, a line missing, the header of another tile or run) is
reported and its tile measured again, a directory in use by another run is refused through
its lock, and what a killed run leaves (temporary files) is cleared.
"""

import json
import logging

import numpy as np
import pytest

from lensmc import InvalidArgumentError
from lensmc.pipeline import PipelineConfig
from lensmc.pipeline.checkpoint import RunDirectory
from lensmc.pipeline.inputs import read_catalogue
from lensmc.pipeline.tasks import build_tasks
from lensmc.pipeline.tiles import build_tiles
from pipeline_helpers import measure, tile_files

SMALL = PipelineConfig(tile_size=10.0)
LOGGER = "lensmc.pipeline.checkpoint"


@pytest.fixture(scope="module")
def reference(field, bank):
    return measure(field, bank, pipeline=SMALL)


@pytest.fixture()
def complete(field, bank, tmp_path, reference):
    """A complete run directory of the reference run, and its tile files."""
    path = tmp_path / "run"
    table = measure(field, bank, run_dir=path, pipeline=SMALL)
    assert_same(reference, table)
    files = tile_files(path)
    assert len(files) >= 3
    assert sum(len(f.read_bytes().splitlines()) - 1 for f in files) == len(reference)
    return path, files


def assert_same(a, b):
    assert a.colnames == b.colnames and len(a) == len(b)
    for name in a.colnames:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


def edit(line, change):
    record = json.loads(line)
    change(record)
    return json.dumps(record).encode()


def set_first(column, value):
    def change(record):
        record["rows"][0][column] = value
    return change


def drop_first(column):
    def change(record):
        del record["rows"][0][column]
    return change


EDITS = {
    "wrong_object_id": set_first("OBJECT_ID", 987654),
    "missing_column": drop_first("G1"),
    "string_value": set_first("G1", "0.1"),
    "boolean_flags": set_first("FIT_FLAGS", True),
    "float_in_integer_column": set_first("NEXP", 1.5),
    "integer_out_of_range": set_first("STAMP_SIZE", 2**40),
    "unknown_column": set_first("EXTRA", 1),
    "wrong_group_id": set_first("GROUP_ID", -5),
    "empty_rows": lambda r: r.update(rows=[]),
    "rows_a_string": lambda r: r.update(rows="rows"),
    "task_a_string": lambda r: r.update(task=str(r["task"])),
    "task_of_no_group": lambda r: r.update(task=10**6),
    "task_a_boolean": lambda r: r.update(task=True),
    "chain_of_a_stranger": lambda r: r.update(chains={"987654": [[0.0] * 5]}),
    "chain_not_numbers": lambda r: r.update(chains={str(r["rows"][0]["OBJECT_ID"]): "x"}),
}


def resume_warnings(field, bank, path, reference, caplog):
    """Resume on `path`: the catalogue is the reference; returns the warnings logged."""
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        assert_same(reference, measure(field, bank, run_dir=path, pipeline=SMALL))
    return [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]


@pytest.mark.parametrize("kind", sorted(EDITS))
def test_edited_tile_file_is_measured_again(field, bank, complete, reference, kind, caplog):
    path, files = complete
    lines = files[1].read_bytes().splitlines()
    lines[1] = edit(lines[1], EDITS[kind])
    files[1].write_bytes(b"\n".join(lines) + b"\n")
    warnings = resume_warnings(field, bank, path, reference, caplog)
    assert len(warnings) == 1
    assert f"tile file {files[1].name} is not usable (line 2" in warnings[0]
    # The tile file is whole again: the next run reads every file without a warning.
    assert resume_warnings(field, bank, path, reference, caplog) == []


HEADER_EDITS = {
    "other_tile": lambda h: h.update(tile=h["tile"] + 1),
    "other_run": lambda h: h.update(fingerprint="f" * 64),
    "other_tasks": lambda h: h.update(tasks=h["tasks"][:-1] + [10**6]),
    "other_version": lambda h: h.update(lensmc_tile=99),
}


@pytest.mark.parametrize("kind", sorted(HEADER_EDITS))
def test_tile_file_of_another_tile_or_run_is_measured_again(field, bank, complete, reference,
                                                           kind, caplog):
    path, files = complete
    lines = files[0].read_bytes().splitlines()
    lines[0] = edit(lines[0], HEADER_EDITS[kind])
    files[0].write_bytes(b"\n".join(lines) + b"\n")
    [warning] = resume_warnings(field, bank, path, reference, caplog)
    assert f"{files[0].name} is not usable (line 1: not the header" in warning


def test_tile_files_cut_short_or_not_utf8_are_measured_again(field, bank, complete,
                                                             reference, caplog):
    path, files = complete
    files[0].write_bytes(files[0].read_bytes()[:-40])  # the last line torn
    data = files[1].read_bytes()
    files[1].write_bytes(data[:60] + b"\xff\xfe\x80" + data[60:])
    lines = files[2].read_bytes().splitlines()
    files[2].write_bytes(b"\n".join(lines[:-1]) + b"\n")  # a whole task line missing
    warnings = resume_warnings(field, bank, path, reference, caplog)
    assert len(warnings) == 3
    assert "not JSON" in warnings[0] and "not UTF-8" in warnings[1]
    assert f"{len(lines) - 2} task lines for {len(lines) - 1} tasks" in warnings[2]
    assert resume_warnings(field, bank, path, reference, caplog) == []


def test_manifest_that_is_not_one_or_of_another_tile_size_is_refused(field, bank, complete):
    path, _ = complete
    manifest = path / "manifest.json"
    original = manifest.read_bytes()
    with pytest.raises(InvalidArgumentError, match=r"tile_size \(--tile-size\) 10.0"):
        measure(field, bank, run_dir=path, pipeline=PipelineConfig(tile_size=20.0))
    manifest.write_bytes(b"\xff" + original)
    with pytest.raises(InvalidArgumentError, match="not a lensmc run manifest"):
        measure(field, bank, run_dir=path, pipeline=SMALL)
    record = json.loads(original)
    record["tiles"] = record["tiles"][:-1]
    manifest.write_text(json.dumps(record))
    with pytest.raises(InvalidArgumentError, match="other tiles"):
        measure(field, bank, run_dir=path, pipeline=SMALL)
    # Without a manifest, a directory that holds files is not taken for a run directory.
    manifest.unlink()
    with pytest.raises(InvalidArgumentError, match="has no manifest.json"):
        measure(field, bank, run_dir=path, pipeline=SMALL)


def _tiles(field):
    _, exposures, _, catalogue = field
    cat = read_catalogue(catalogue, wcs=exposures[0].wcs)
    return build_tiles(build_tasks(cat, 1.0, 5), cat, SMALL.tile_size), cat["id"]


def test_run_directory_in_use_by_another_run_is_refused(field, bank, complete, reference):
    path, _ = complete
    key = json.loads((path / "manifest.json").read_text())["fingerprint"]
    tiles, ids = _tiles(field)
    other = RunDirectory(path, key, SMALL.tile_size)
    assert len(other.open(tiles, ids)) == len(reference)
    try:
        with pytest.raises(InvalidArgumentError, match="in use by another run"):
            measure(field, bank, run_dir=path, pipeline=SMALL)
    finally:
        other.close()
    # Released: the run directory is usable again, and still complete.
    assert_same(reference, measure(field, bank, run_dir=path, pipeline=SMALL))


def test_temporary_files_of_a_killed_run_are_cleared(field, bank, complete, reference,
                                                     caplog):
    path, files = complete
    (path / ".tile-abc.part").write_bytes(files[0].read_bytes()[:10])
    files[-1].unlink()
    assert resume_warnings(field, bank, path, reference, caplog) == []
    assert sorted(p.name for p in path.iterdir() if not p.name.startswith("tile-")) \
        == [".lock", "manifest.json"]
    assert [f.name for f in tile_files(path)] == [f.name for f in files]


def test_fingerprint_covers_the_footprints_when_the_run_uses_them():
    # Footprint grouping reads the catalogue's fluxes and sizes: a catalogue edited only
    # there must not resume another run's tiles.
    from lensmc.pipeline.checkpoint import fingerprint

    cat = {k: np.arange(3, dtype=np.float64) for k in ("id", "ra", "dec", "size")}
    plain = fingerprint([], [], cat, {})
    wide = fingerprint([], [], dict(cat, footprint=np.array([1.0, 2.0, 3.0])), {})
    narrow = fingerprint([], [], dict(cat, footprint=np.array([1.0, 2.0, 2.5])), {})
    assert len({plain, wide, narrow}) == 3
    assert plain == fingerprint([], [], dict(cat), {})
