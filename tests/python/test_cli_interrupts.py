"""SIGINT and SIGTERM stop ``lensmc measure`` in order: the tile file being written is
finished, one line says how to resume, the exit status is 130 or 143 and there is no
traceback; running the same command again completes the catalogue as if never stopped.
"""

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from lensmc.pipeline import read_catalogue_file

COMMAND = [sys.executable, "-c", "import sys; from lensmc.cli import main; sys.exit(main())"]


@pytest.fixture(scope="module")
def arguments(field):
    result = field[0]
    return ["measure", "--image", str(result.exposures[0].image), "--psf",
            str(result.psfs[0]), "--catalog", str(result.truth_path), "--no-progress",
            "--r-friend", "0", "--burn-in", "300", "--samples", "100", "--tile-size", "5"]


def tile_files(run_dir):
    return sorted(run_dir.glob("tile-*.jsonl"))


def wait_for_tiles(run_dir, count, process, timeout=240.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if len(tile_files(run_dir)) >= count:
            return
        assert process.poll() is None, process.communicate()
        time.sleep(0.05)
    raise AssertionError(f"{run_dir} did not reach {count} tile files")


@pytest.mark.parametrize("signum, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_stops_the_run_with_one_line_and_resumes(arguments, tmp_path, signum, status):
    run_dir, output = tmp_path / "run", tmp_path / "shear.fits"
    command = [*COMMAND, *arguments, "--output", str(output), "--run-dir", str(run_dir)]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True)
    wait_for_tiles(run_dir, 2, process)
    process.send_signal(signum)
    _, err = process.communicate(timeout=120)
    assert process.returncode == status, err
    assert "Traceback" not in err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "interrupted" in lines[0] and "rerun the same command" in lines[0]
    assert not output.exists()
    # Every tile file on disk is whole (JSON), none torn by the signal, and no temporary
    # file is left behind.
    records = [json.loads(line) for f in tile_files(run_dir)
               for line in f.read_text().splitlines()[1:]]
    assert 2 <= len(records) < 7
    assert sorted(p.name for p in run_dir.iterdir() if not p.name.startswith("tile-")) \
        == [".lock", "manifest.json"]
    resumed = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert resumed.returncode == 0, resumed.stderr
    table = read_catalogue_file(output)
    assert len(table) == 7 and not np.any(np.isnan(table["G1"][table["FIT_FLAGS"] == 0]))
    # As an uninterrupted run: the same rows bit for bit.
    reference = tmp_path / "reference.fits"
    whole = subprocess.run([*COMMAND, *arguments, "--output", str(reference)],
                           capture_output=True, text=True, timeout=600)
    assert whole.returncode == 0, whole.stderr
    expected = read_catalogue_file(reference)
    for name in expected.colnames:
        np.testing.assert_array_equal(expected[name], table[name], err_msg=name)
