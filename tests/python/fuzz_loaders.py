"""Fuzz targets for the FITS loaders (exposure, PSF) and the run directory's readers (a tile
file, the manifest).

Each target takes the bytes of a file, starting from the small corpus in ``fuzz_corpus/``
and mutated by hypothesis (bytes flipped, inserted, deleted, the file cut short, header
cards rewritten), writes them to a temporary file and reads it back. The only outcomes
allowed are a valid result or an InvalidArgumentError; anything else is a finding.

``test_fuzz_loaders.py`` runs a few hundred cases in the suite; ``make fuzz`` (this file
as a script) runs them for as long as asked::

    python tests/python/fuzz_loaders.py --seconds 600
"""

import argparse
import logging
import os
import shutil
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lensmc import InvalidArgumentError
from lensmc.pipeline import ExposureInput, PSFInput, load_exposure, load_psf
from lensmc.pipeline.checkpoint import MANIFEST, RunDirectory, check_line, tile_file_name
from lensmc.pipeline.tasks import GroupTask

CORPUS = Path(__file__).parent / "fuzz_corpus"
#: The run of the tile corpus: its fingerprint, and one tile of three tasks, the second a
#: pair (as in fuzz_corpus/make_corpus.py).
FINGERPRINT = "0" * 64
TASKS = [GroupTask(0, 0, 1, (0,)), GroupTask(1, 1, 2, (1, 2)), GroupTask(2, 2, 1, (3,))]
OBJECT_IDS = [10, 11, 12, 13]
#: Cases tried, by target (for the long run's report).
CASES = {"exposure": 0, "psf": 0, "tile": 0, "manifest": 0}
#: Of which gave a valid result (not an InvalidArgumentError).
VALID = {"exposure": 0, "psf": 0, "tile": 0, "manifest": 0}


def corpus(prefix):
    return [p.read_bytes() for p in sorted(CORPUS.glob(prefix + "*"))]


@st.composite
def mutated(draw, seeds):
    """One corpus file with a few random mutations."""
    data = bytearray(draw(st.sampled_from(seeds)))
    for _ in range(draw(st.integers(0, 4))):
        kind = draw(st.sampled_from(["flip", "insert", "delete", "truncate", "card",
                                     "splice"]))
        at = draw(st.integers(0, max(len(data) - 1, 0)))
        if kind == "flip" and data:
            data[at] = draw(st.integers(0, 255))
        elif kind == "insert":
            data[at:at] = draw(st.binary(min_size=1, max_size=16))
        elif kind == "delete":
            del data[at:at + draw(st.integers(1, 2880))]
        elif kind == "truncate":
            del data[at:]
        elif kind == "card":
            # Rewrite a FITS header card's value (or a JSON token) in place.
            card = at - at % 80
            value = draw(st.sampled_from([b"-1", b"0", b"NaN", b"1e308", b"'x'", b"T",
                                          b"99999999999999999999", b"", b"\xff\xfe"]))
            data[card + 10:card + 30] = value.ljust(20)[:20]
        elif kind == "splice":
            other = draw(st.sampled_from(seeds))
            data[at:] = other[draw(st.integers(0, max(len(other) - 1, 0))):]
    return bytes(data)


def _write(data, suffix):
    handle = tempfile.NamedTemporaryFile(suffix=suffix, delete=False)
    with handle:
        handle.write(data)
    return handle.name


def exposure_target(data):
    """Read `data` as an exposure: an ExposureInput with a 2-d image, or InvalidArgumentError."""
    CASES["exposure"] += 1
    path = _write(data, ".fits")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            result = load_exposure(path)
        assert isinstance(result, ExposureInput)
        assert result.image.ndim == 2 and result.image.size > 0
        VALID["exposure"] += 1
    except InvalidArgumentError:
        pass
    finally:
        os.unlink(path)


def psf_target(data):
    """Read `data` as a PSF: a PSFInput with a positive integer oversampling, or
    InvalidArgumentError."""
    CASES["psf"] += 1
    path = _write(data, ".fits")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            result = load_psf(path)
        assert isinstance(result, PSFInput)
        assert int(result.oversampling) == result.oversampling >= 1
        VALID["psf"] += 1
    except InvalidArgumentError:
        pass
    finally:
        os.unlink(path)


def _run_directory(manifest, tile):
    """A temporary run directory holding `manifest` and `tile` (bytes) as its files."""
    directory = tempfile.mkdtemp(prefix="lensmc-fuzz-")
    Path(directory, MANIFEST).write_bytes(manifest)
    Path(directory, tile_file_name(0)).write_bytes(tile)
    return directory


def _resume(directory):
    """The finished tasks of the run directory (every one checked against the record table),
    and proof that a second open of what is left reads the same."""
    store = RunDirectory(directory, FINGERPRINT, None)
    try:
        done = store.open([TASKS], OBJECT_IDS)
    finally:
        store.close()
    assert sorted(done) in ([], [0, 1, 2])  # a tile is whole or measured again
    for task_id, (rows, chains) in done.items():
        task = TASKS[task_id]
        record = {"rows": rows, "chains": {str(k): v.tolist() for k, v in chains.items()}}
        assert check_line(record, task, [OBJECT_IDS[m] for m in task.members]) is None
    again = RunDirectory(directory, FINGERPRINT, None)
    try:
        assert sorted(again.open([TASKS], OBJECT_IDS)) == sorted(done)
    finally:
        again.close()
    return done


def tile_target(data):
    """Resume from a tile file of bytes `data`: the whole tile if it passes the record check,
    or nothing (the tile is measured again); never an exception."""
    CASES["tile"] += 1
    directory = _run_directory(corpus("manifest")[0], data)
    try:
        _resume(directory)
        VALID["tile"] += 1
    finally:
        shutil.rmtree(directory)


def manifest_target(data):
    """Resume with a manifest of bytes `data`: the valid tile is read, or InvalidArgumentError
    (not the manifest of this run)."""
    CASES["manifest"] += 1
    directory = _run_directory(data, corpus("tile")[0])
    try:
        assert sorted(_resume(directory)) == [0, 1, 2]
        VALID["manifest"] += 1
    except InvalidArgumentError:
        pass
    finally:
        shutil.rmtree(directory)


def property_tests(examples, seed=None):
    """The four targets as hypothesis tests of `examples` cases each."""
    options = dict(max_examples=examples, deadline=None, database=None,
                   suppress_health_check=list(HealthCheck), derandomize=seed is None)
    tests = []
    for name, target, prefix in (("exposure", exposure_target, "exposure"),
                                 ("psf", psf_target, "psf"),
                                 ("tile", tile_target, "tile"),
                                 ("manifest", manifest_target, "manifest")):
        test = settings(**options)(given(data=mutated(corpus(prefix)))(target))
        if seed is not None:
            from hypothesis import seed as with_seed

            test = with_seed(seed)(test)
        tests.append((name, test))
    return tests


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=600.0)
    parser.add_argument("--batch", type=int, default=500, help="cases per target and round")
    args = parser.parse_args(argv)
    np.seterr(all="ignore")
    # Every mutated tile file would be reported: the outcomes are what is checked.
    logging.getLogger("lensmc.pipeline.checkpoint").setLevel(logging.ERROR)
    start, round_ = time.monotonic(), 0
    while time.monotonic() - start < args.seconds:
        for name, test in property_tests(args.batch, seed=round_):
            test()
        round_ += 1
        print(f"round {round_}: {time.monotonic() - start:.0f} s, cases {CASES}, valid "
              f"{VALID}", flush=True)
    total = sum(CASES.values())
    print(f"fuzz: {total} cases in {time.monotonic() - start:.0f} s without a finding "
          f"(cases {CASES}, of which valid {VALID})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
