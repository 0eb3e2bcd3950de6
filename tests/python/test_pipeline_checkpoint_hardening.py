"""Checkpoints that cannot wedge a run (:mod:`lensmc.pipeline.checkpoint`): every line is
checked against the record table when read, a line that fails (edited rows, wrong types,
bytes that are not UTF-8) is reported and its group measured again, and a checkpoint in
use by another run is refused through its lock.
"""

import json
import logging

import numpy as np
import pytest

from lensmc import InvalidArgumentError
from lensmc.pipeline.checkpoint import Checkpoint
from pipeline_helpers import measure


@pytest.fixture(scope="module")
def reference(field, bank):
    return measure(field, bank)


@pytest.fixture()
def complete(field, bank, tmp_path, reference):
    """A complete checkpoint of the reference run, as a list of lines."""
    path = tmp_path / "run.ckpt"
    table = measure(field, bank, checkpoint=path)
    assert_same(reference, table)
    lines = path.read_bytes().split(b"\n")
    assert len([x for x in lines if x.strip()]) == len(reference) + 1
    return path, lines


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
    "task_a_string": lambda r: r.update(task="1"),
    "task_of_no_group": lambda r: r.update(task=10**6),
    "chain_of_a_stranger": lambda r: r.update(chains={"987654": [[0.0] * 5]}),
    "chain_not_numbers": lambda r: r.update(chains={str(r["rows"][0]["OBJECT_ID"]): "x"}),
}


@pytest.mark.parametrize("kind", sorted(EDITS))
def test_edited_checkpoint_line_is_measured_again(field, bank, complete, reference, kind,
                                                  caplog):
    path, lines = complete
    lines[2] = edit(lines[2], EDITS[kind])
    path.write_bytes(b"\n".join(lines))
    with caplog.at_level(logging.WARNING, logger="lensmc.pipeline.checkpoint"):
        resumed = measure(field, bank, checkpoint=path)
    assert_same(reference, resumed)
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "line 3 is not usable" in warnings[0]
    # The checkpoint is whole again: the next run reads every line without a warning.
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="lensmc.pipeline.checkpoint"):
        assert_same(reference, measure(field, bank, checkpoint=path))
    assert not caplog.records


def test_checkpoint_bytes_that_are_not_utf8_are_measured_again(field, bank, complete,
                                                              reference, caplog):
    path, lines = complete
    lines[1] = lines[1][:40] + b"\xff\xfe\x80" + lines[1][40:]
    lines[4] = b"\xc3\x28 garbage"
    path.write_bytes(b"\n".join(lines))
    with caplog.at_level(logging.WARNING, logger="lensmc.pipeline.checkpoint"):
        resumed = measure(field, bank, checkpoint=path)
    assert_same(reference, resumed)
    messages = [r.getMessage() for r in caplog.records]
    assert sum("not UTF-8" in m for m in messages) == 2


def test_checkpoint_header_that_is_not_utf8_is_refused(field, bank, complete):
    path, lines = complete
    lines[0] = b"\xff" + lines[0]
    path.write_bytes(b"\n".join(lines))
    with pytest.raises(InvalidArgumentError, match="not a lensmc checkpoint"):
        measure(field, bank, checkpoint=path)


def test_checkpoint_in_use_by_another_run_is_refused(field, bank, complete, reference):
    path, lines = complete
    other = Checkpoint(path, json.loads(lines[0])["fingerprint"])
    other.resume([], [])
    try:
        with pytest.raises(InvalidArgumentError, match="in use by another run"):
            measure(field, bank, checkpoint=path)
    finally:
        other.close()
    # Released: the checkpoint is usable again, and still complete.
    assert_same(reference, measure(field, bank, checkpoint=path))


def test_checkpoint_lock_survives_the_rewrite_of_a_damaged_file(field, bank, complete):
    """Dropping a bad line replaces the file; the lock must move to the new file, or a
    second run could append to the name while the first appends to an unlinked file."""
    path, lines = complete
    key = json.loads(lines[0])["fingerprint"]
    path.write_bytes(b"\n".join(lines[:3] + [b"{torn"]))
    first = Checkpoint(path, key)
    from lensmc.pipeline.tasks import build_tasks
    from lensmc.pipeline.inputs import read_catalogue

    _, exposures, _, catalogue = field
    cat = read_catalogue(catalogue, wcs=exposures[0].wcs)
    tasks = build_tasks(cat, 0.0, 5)
    assert len(first.resume(tasks, cat["id"])) == 2
    try:
        second = Checkpoint(path, key)
        with pytest.raises(InvalidArgumentError, match="in use"):
            second.resume(tasks, cat["id"])
    finally:
        first.close()
