"""The executors of a catalogue run: in-process, threads, a local pool of processes (with
"spawn", and with the default start method) and a real two-worker
``distributed.LocalCluster``, all giving the same rows bit for bit; run directories resumed on
each; progress and the run summary; the CLI's ``--scheduler``, on the cluster and on an
address nobody listens on.

A tiny simulated field (5 galaxies, 2 dithered exposures) and MAP-only fits keep the module
to about a minute on 2 cores; the cluster is started once for the module.
"""

import json
import logging
import socket
import time

import numpy as np
import pytest
from astropy.table import Table

from lensmc import MEASUREMENT_FLAGS, MeasureConfig, TemplateBank
from lensmc.cli import main
from lensmc.errors import InvalidArgumentError
from lensmc.pipeline import PipelineConfig, load_exposure, load_psf, measure_catalogue
from lensmc.pipeline.executor import connect
from lensmc.simulation import SimulationConfig, simulate_field

distributed = pytest.importorskip("distributed")


def fast():
    config = MeasureConfig()
    config.map_only = True
    return config


def tiny_field(directory):
    """5 galaxies on a grid, 2 sub-pixel-dithered exposures, read back from FITS files:
    (exposures, psfs, catalogue, (first image file, first PSF file))."""
    config = SimulationConfig()
    config.layout.kind = "grid"
    config.layout.n_galaxies = 5
    config.layout.n_stars = 0
    config.instrument.n_exposures = 2
    config.instrument.dither = "subpixel"
    config.shear.n_clones = 1
    config.population.galaxy_magnitudes = (20.5, 22.0)
    result = simulate_field(config, directory, seed=5)
    exposures = [load_exposure(f.image) for f in result.exposures]
    psfs = [load_psf(f.psf) for f in result.exposures]
    files = (result.exposures[0].image, result.exposures[0].psf)
    return exposures, psfs, result.truth["OBJECT_ID", "RA", "DEC"], files


@pytest.fixture(scope="module")
def field(tmp_path_factory):
    return tiny_field(tmp_path_factory.mktemp("executor_field"))


@pytest.fixture(scope="module")
def bank():
    return TemplateBank()


@pytest.fixture(scope="module")
def client():
    """A real local cluster: 2 worker processes of 1 thread each."""
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=":0") as cluster, \
            distributed.Client(cluster, set_as_default=False) as c:
        c.wait_for_workers(2, timeout=60)
        yield c


@pytest.fixture(scope="module")
def reference(field, bank):
    """The in-process catalogue, against which every executor is compared."""
    exposures, psfs, catalogue, _ = field
    return measure_catalogue(exposures, psfs, catalogue, measure_config=fast(), bank=bank,
                             progress=False)


def run(field, bank, **kwargs):
    exposures, psfs, catalogue, _ = field
    kwargs.setdefault("progress", False)
    return measure_catalogue(exposures, psfs, catalogue, measure_config=fast(), bank=bank,
                             **kwargs)


def assert_identical(a, b):
    """Every column equal bit for bit (NaN == NaN, and -0.0 != 0.0)."""
    assert a.colnames == b.colnames
    for name in a.colnames:
        x, y = np.asarray(a[name]), np.asarray(b[name])
        assert x.dtype == y.dtype and x.tobytes() == y.tobytes(), name


def test_reference_run_measures_every_object(reference, field):
    assert len(reference) == len(field[2])
    assert np.array_equal(reference["OBJECT_ID"], field[2]["OBJECT_ID"])
    # No pipeline flag (bits 16 and up): every object was cut, measured and recorded.
    assert np.all(reference["FIT_FLAGS"] < (1 << 16))
    assert np.all(np.isfinite(reference["G1"])) and np.all(reference["LIKELIHOOD_CALLS"] > 0)


def test_spawned_process_pool_gives_identical_rows(field, bank, reference, monkeypatch):
    # "spawn", the start method of every platform (the default is the forkserver where
    # there is one; the resume test below runs on it).
    monkeypatch.setattr("lensmc.pipeline.executor.START_METHOD", "spawn")
    assert_identical(reference, run(field, bank, workers=2))


def test_fork_is_refused_as_a_start_method(field):
    from lensmc.pipeline.executor import LocalPoolExecutor

    with pytest.raises(InvalidArgumentError, match="start_method"):
        LocalPoolExecutor(None, 2, start_method="fork")


def test_local_cluster_gives_identical_rows_and_cleans_up(field, bank, reference, client):
    assert_identical(reference, run(field, bank, client=client))
    # The run's context plugin is gone from every worker afterwards.
    left = client.run(lambda dask_worker: [n for n in dask_worker.plugins
                                           if n.startswith("lensmc-run")])
    assert len(left) == 2 and all(v == [] for v in left.values())


def test_threads_give_identical_rows(field, bank, reference):
    assert_identical(reference, run(field, bank, threads=2))
    assert_identical(reference, run(field, bank, threads=3))


def test_client_workers_and_threads_together_are_refused(field, bank, client):
    with pytest.raises(InvalidArgumentError, match="workers"):
        run(field, bank, client=client, workers=2)
    with pytest.raises(InvalidArgumentError, match="threads"):
        run(field, bank, workers=2, threads=2)
    with pytest.raises(InvalidArgumentError, match="threads"):
        run(field, bank, threads=0)


def test_cli_measures_on_a_running_scheduler(field, client, tmp_path, capsys):
    image, psf = field[3]
    output = tmp_path / "shear.fits"
    status = main(["measure", "--image", str(image), "--psf", str(psf), "--fast",
                   "--output", str(output), "--scheduler", client.scheduler.address])
    assert status == 0, capsys.readouterr().err
    err = capsys.readouterr().err
    assert "dask, 2 worker(s)" in err
    table = Table.read(output)
    assert len(table) >= 4 and np.all(table["FIT_FLAGS"] < (1 << 16))
    assert main(["measure", "--image", str(image), "--psf", str(psf), "--output",
                 str(output), "--scheduler", client.scheduler.address, "--workers", "2"]) == 2
    assert "--workers: not with --scheduler" in capsys.readouterr().err


def _measured(caplog):
    """Objects measured by the last run, from its summary line."""
    lines = [r.getMessage() for r in caplog.records if "objects measured" in r.getMessage()]
    return int(lines[-1].split()[0])


@pytest.mark.parametrize("executor", ["in-process", "processes", "dask"])
def test_resume_from_a_run_directory_on_each_executor(field, bank, reference, client,
                                                      tmp_path, caplog, executor):
    options = {"in-process": {}, "processes": {"workers": 2}, "dask": {"client": client}}
    path = tmp_path / "run"
    small = PipelineConfig(tile_size=10.0)
    caplog.set_level(logging.INFO, logger="lensmc.pipeline.run")
    # The first run in-process (the executors' full runs are tested above), then resumed
    # on the executor under test.
    assert_identical(reference, run(field, bank, run_dir=path, config=small))
    manifest = json.loads((path / "manifest.json").read_text())
    assert manifest["lensmc_run"] == 1 and len(manifest["fingerprint"]) == 64
    files = sorted(path.glob("tile-*.jsonl"))
    assert [m["file"] for m in manifest["tiles"]] == [f.name for f in files]
    assert len(files) > 2
    kept = sum(len(f.read_text().splitlines()) - 1 for f in files[:2])
    for f in files[2:]:
        f.unlink()
    resumed = run(field, bank, run_dir=path, config=small, **options[executor])
    assert_identical(reference, resumed)
    assert _measured(caplog) == len(reference) - kept
    # The run directory is complete again: a third run measures nothing.
    assert_identical(reference, run(field, bank, run_dir=path, config=small,
                                    **options[executor]))
    assert _measured(caplog) == 0


def test_run_directory_of_another_version_is_refused(field, bank, tmp_path, monkeypatch):
    path = tmp_path / "run"
    run(field, bank, run_dir=path)
    monkeypatch.setattr("lensmc.pipeline.checkpoint.__version__", "0.0.0-other")
    with pytest.raises(InvalidArgumentError, match="version"):
        run(field, bank, run_dir=path)


def test_progress_and_summary(field, bank, reference, capsys):
    run(field, bank, progress=True)
    err = capsys.readouterr().err
    assert "5/5" in err and "obj" in err  # the bar counts objects
    summary = err.strip().splitlines()[-1]
    assert "5 of 5 objects measured" in summary and "objects/s" in summary
    assert "failures 0" in summary and "in-process" in summary
    # Flags by name, with the number of rows that have each.
    for name, bit in MEASUREMENT_FLAGS.items():
        count = int(np.count_nonzero(reference["FIT_FLAGS"] & bit))
        assert (f"{name} {count}" in summary) == (count > 0), name


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_unreachable_scheduler_is_a_clear_error_within_30_s(field, tmp_path, capsys):
    address = f"tcp://127.0.0.1:{_free_port()}"
    start = time.perf_counter()
    with pytest.raises(InvalidArgumentError, match="scheduler: cannot reach"):
        connect(address, timeout=1)
    assert time.perf_counter() - start < 10
    # The command line: exit status 2, a message naming the option, in under 30 s.
    image, psf = field[3]
    start = time.perf_counter()
    status = main(["measure", "--image", str(image), "--psf", str(psf), "--fast",
                   "--output", str(tmp_path / "out.fits"), "--scheduler", address,
                   "--no-progress"])
    assert status == 2
    assert time.perf_counter() - start < 30
    assert "--scheduler: cannot reach" in capsys.readouterr().err
    assert not (tmp_path / "out.fits").exists()
