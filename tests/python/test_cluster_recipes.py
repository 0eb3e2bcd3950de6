"""The README's cluster recipes, run for real where this machine allows it.

- "An existing scheduler": a scheduler and a worker started with Dask's own command line
  (`dask scheduler`, `dask worker`) as separate processes, and `lensmc measure --scheduler`
  sent to them.
- "SLURM, with dask-jobqueue": the README's ``SLURMCluster(...)`` arguments, read from the
  README itself, build a cluster whose batch script asks SLURM for what the text says (no
  job is submitted: there is no SLURM here).
"""

import ast
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from astropy.table import Table

from lensmc.cli import main
from test_pipeline_executor import tiny_field

pytest.importorskip("distributed")

README = Path(__file__).resolve().parents[2] / "README.md"
# `dask ...` run by this interpreter: the same command line as the `dask` script.
DASK = [sys.executable, "-m", "dask"]


@pytest.fixture(scope="module")
def field(tmp_path_factory):
    return tiny_field(tmp_path_factory.mktemp("recipe_field"))


def _wait_for(path: Path, process: subprocess.Popen, timeout: float = 60.0) -> None:
    start = time.monotonic()
    while not path.exists():
        if process.poll() is not None:
            raise AssertionError(f"{process.args} exited with {process.returncode}")
        if time.monotonic() - start > timeout:
            raise AssertionError(f"{path} did not appear within {timeout} s")
        time.sleep(0.2)


def test_measure_on_a_scheduler_started_with_the_dask_command_line(field, tmp_path, capsys):
    scheduler_file = tmp_path / "scheduler.json"
    common = ["--no-dashboard"]
    scheduler = subprocess.Popen([*DASK, "scheduler", "--port", "0", "--scheduler-file",
                                  str(scheduler_file), *common],
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    worker = None
    try:
        _wait_for(scheduler_file, scheduler)
        address = None
        for _ in range(50):  # the file can be seen before its content is complete
            try:
                address = json.loads(scheduler_file.read_text())["address"]
                break
            except (ValueError, KeyError):
                time.sleep(0.1)
        assert address and address.startswith("tcp://")
        worker = subprocess.Popen([*DASK, "worker", address, "--nworkers", "1",
                                   "--nthreads", "1", *common],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        image, psf = field[3]
        output = tmp_path / "shear.fits"
        status = main(["measure", "--image", str(image), "--psf", str(psf), "--fast",
                       "--output", str(output), "--scheduler", address])
        err = capsys.readouterr().err
        assert status == 0, err
        assert "dask, 1 worker(s)" in err
        local = tmp_path / "local.fits"
        assert main(["measure", "--image", str(image), "--psf", str(psf), "--fast",
                     "--output", str(local)]) == 0
        on_cluster, here = Table.read(output), Table.read(local)
        assert len(on_cluster) == len(here) >= 4
        for name in ("OBJECT_ID", "G1", "G2", "RE", "FLUX", "FIT_FLAGS"):
            np.testing.assert_array_equal(on_cluster[name], here[name])
    finally:
        for process in (worker, scheduler):
            if process is not None:
                process.terminate()
                try:
                    process.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    process.kill()


def _slurm_arguments() -> dict:
    """The keyword arguments of the README's ``SLURMCluster(...)`` call."""
    text = README.read_text()
    call = re.search(r"SLURMCluster\((.*?)\)\n", text, flags=re.S)
    assert call, "README: no SLURMCluster(...) recipe"
    tree = ast.parse(f"f({call.group(1)})", mode="eval")
    return {k.arg: ast.literal_eval(k.value) for k in tree.body.keywords}


def test_readme_slurm_recipe_builds_the_batch_script_it_describes():
    jobqueue = pytest.importorskip("dask_jobqueue")
    arguments = _slurm_arguments()
    assert {"queue", "account", "cores", "processes", "memory", "walltime", "python"} <= \
        set(arguments)
    arguments["scheduler_options"] = dict(arguments.get("scheduler_options", {}), port=0,
                                          dashboard_address=":0")
    cluster = jobqueue.SLURMCluster(**arguments)
    try:
        script = cluster.job_script()
    finally:
        cluster.close()
    assert f"#SBATCH -p {arguments['queue']}" in script
    assert f"#SBATCH -A {arguments['account']}" in script
    assert f"#SBATCH -t {arguments['walltime']}" in script
    assert arguments["python"] in script
    per_worker = arguments["cores"] // arguments["processes"]
    assert f"--nthreads {per_worker}" in script  # the README: workers of 1 thread
    assert f"--nworkers {arguments['processes']}" in script
    assert os.path.basename(arguments["python"]) == "python"
