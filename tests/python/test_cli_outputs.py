"""Outputs of ``lensmc measure`` that are never lost or clobbered: an output that is an
input, that cannot be written or that exists without ``--overwrite`` is refused before any
measurement (exit 2); every file is written beside its target and renamed into place, so a
failed write leaves no partial file and the run directory keeps the measured rows.
"""

import os
import subprocess
import sys

import numpy as np
import pytest
from astropy.io import fits
from astropy.table import Table

from lensmc.cli import main
from lensmc.output_files import OutputWriteError, atomic_output
from lensmc.pipeline import read_catalogue_file, write_catalogue

COMMAND = [sys.executable, "-c", "import sys; from lensmc.cli import main; sys.exit(main())"]


@pytest.fixture(scope="module")
def inputs(field):
    result = field[0]
    return ["--image", str(result.exposures[0].image), "--psf", str(result.psfs[0]),
            "--catalog", str(result.truth_path), "--fast", "--no-progress", "--r-friend", "0"]


def measure(inputs, *options):
    return main(["measure", *inputs, *options])


def test_output_that_is_an_input_is_refused(field, inputs, tmp_path, capsys):
    result = field[0]
    for path in (result.exposures[0].image, result.truth_path, result.psfs[0]):
        before = path.read_bytes()
        assert measure(inputs, "--output", str(path), "--overwrite") == 2
        assert "is also the" in capsys.readouterr().err
        assert path.read_bytes() == before
    # Through a symbolic link, and as the run directory.
    link = tmp_path / "link.fits"
    link.symlink_to(result.exposures[0].image)
    assert measure(inputs, "--output", str(link), "--overwrite") == 2
    assert "--image file" in capsys.readouterr().err
    assert measure(inputs, "--output", str(tmp_path / "o.fits"), "--run-dir",
                   str(result.truth_path)) == 2
    assert "--run-dir" in capsys.readouterr().err
    assert measure(inputs, "--output", str(tmp_path / "o.fits"), "--run-dir",
                   str(tmp_path / "o.fits")) == 2
    assert "--run-dir: " in capsys.readouterr().err
    assert not (tmp_path / "o.fits").exists()


def test_output_that_cannot_be_written_is_refused_before_measuring(inputs, tmp_path, capsys):
    assert measure(inputs, "--output", "/proc/lensmc-test.fits") == 2
    error = capsys.readouterr().err
    assert "--output: cannot create files in /proc" in error
    assert measure(inputs, "--output", str(tmp_path / "missing" / "x.fits")) == 2
    assert "does not exist" in capsys.readouterr().err
    assert measure(inputs, "--output", str(tmp_path)) == 2
    assert "is a directory" in capsys.readouterr().err


def test_existing_output_needs_overwrite(inputs, tmp_path, capsys):
    output = tmp_path / "shear.fits"
    output.write_bytes(b"keep me")
    assert measure(inputs, "--output", str(output)) == 2
    assert "exists; give --overwrite" in capsys.readouterr().err
    assert output.read_bytes() == b"keep me"
    assert measure(inputs, "--output", str(output), "--overwrite") == 0
    assert len(read_catalogue_file(output)) == 7
    assert sorted(os.listdir(tmp_path)) == ["shear.fits"]  # no temporary file left


def test_hdf5_catalogue_under_a_fits_name_reads_back(inputs, tmp_path):
    pytest.importorskip("h5py")
    output = tmp_path / "shear.fits"
    assert measure(inputs, "--output", str(output), "--format", "hdf5") == 0
    assert output.read_bytes()[:8] == b"\x89HDF\r\n\x1a\n"
    table = read_catalogue_file(output)
    assert len(table) == 7 and "G1" in table.colnames
    # And a FITS catalogue under an HDF5 name.
    other = tmp_path / "shear.h5"
    write_catalogue(table, other, format="fits")
    assert fits.getheader(other)["SIMPLE"]
    np.testing.assert_array_equal(read_catalogue_file(other)["G1"], table["G1"])


def test_failed_write_leaves_no_partial_file_and_keeps_the_old_one(tmp_path):
    target = tmp_path / "out.fits"
    target.write_bytes(b"old")

    class DiskFull(Exception):
        pass

    with pytest.raises(DiskFull):
        with atomic_output(target) as temporary:
            with open(temporary, "wb") as handle:
                handle.write(b"half")
            raise DiskFull()
    assert target.read_bytes() == b"old"
    assert os.listdir(tmp_path) == ["out.fits"]
    # A directory that vanished between the check and the write: a clear OSError.
    gone = tmp_path / "gone"
    with pytest.raises(OutputWriteError, match=f"cannot write {gone}"):
        write_catalogue(Table({"OBJECT_ID": [1]}), gone / "x.fits")


def test_file_size_limit_leaves_no_partial_file_and_rerun_loses_nothing(inputs, tmp_path):
    """``ulimit -f`` makes the catalogue write fail (EFBIG) after every row is measured;
    the run directory, whose files are each smaller than the limit, keeps them, and a
    rerun only writes."""
    reference = tmp_path / "reference.fits"
    run_dir = tmp_path / "run"
    assert measure(inputs, "--output", str(reference), "--run-dir",
                   str(tmp_path / "reference.run")) == 0
    largest = max(os.path.getsize(f) for f in (tmp_path / "reference.run").iterdir())
    size = os.path.getsize(reference)
    assert largest + 4096 < size
    limit_kib = (largest + size) // 2 // 1024
    output = tmp_path / "out" / "full.fits"
    output.parent.mkdir()
    command = " ".join(f"'{a}'" for a in [*COMMAND, "measure", *inputs, "--output",
                                           str(output), "--run-dir", str(run_dir)])
    run = subprocess.run(["bash", "-c", f"ulimit -f {limit_kib}; exec {command}"],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 1, run.stderr
    assert "Traceback" not in run.stderr
    assert f"cannot write {output}: " in run.stderr and "File too large" in run.stderr
    assert "measured rows are kept in" in run.stderr
    assert os.listdir(output.parent) == []  # no partial file, no temporary file
    rows = sum(len(f.read_text().splitlines()) - 1 for f in run_dir.glob("tile-*.jsonl"))
    assert rows == 7
    # The fault fixed, the same command measures nothing again and writes the catalogue.
    kept = {f.name: f.read_bytes() for f in run_dir.iterdir()}
    rerun = subprocess.run([*COMMAND, "measure", *inputs, "--output", str(output),
                            "--run-dir", str(run_dir)],
                           capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stderr
    # Every tile came from the run directory.
    assert {f.name: f.read_bytes() for f in run_dir.iterdir()} == kept
    a, b = read_catalogue_file(reference), read_catalogue_file(output)
    for name in a.colnames:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


def test_run_dir_that_cannot_be_a_directory_is_refused(inputs, tmp_path, capsys):
    output = str(tmp_path / "shear.fits")
    assert measure(inputs, "--output", output, "--run-dir",
                   str(tmp_path / "missing" / "run")) == 2
    assert "--run-dir: directory" in capsys.readouterr().err
    (tmp_path / "old.ckpt").write_text("{}\n")
    assert measure(inputs, "--output", output, "--run-dir", str(tmp_path / "old.ckpt")) == 2
    assert "is not a directory" in capsys.readouterr().err
    # The option of older versions says what replaced it.
    assert measure(inputs, "--output", output, "--checkpoint", str(tmp_path / "x.ckpt")) == 2
    assert "--checkpoint: replaced by --run-dir" in capsys.readouterr().err
    assert not os.path.exists(output)


def test_run_dir_that_cannot_be_a_directory_is_invalid_in_python(field, bank, tmp_path):
    from lensmc import InvalidArgumentError
    from pipeline_helpers import measure as run

    (tmp_path / "file").write_text("x")
    for path in (tmp_path / "file", tmp_path / "missing" / "run"):
        with pytest.raises(InvalidArgumentError, match="run_dir"):
            run(field, bank, run_dir=path)
