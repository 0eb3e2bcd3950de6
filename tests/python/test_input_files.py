"""Truncated, corrupt and non-file inputs are clear errors naming the file: InvalidArgumentError
from the Python loaders, exit status 2 from ``lensmc measure`` (they once were "TypeError:
buffer is too small for requested array", exit 1, and "no such file" for a directory)."""

import os
from pathlib import Path

import numpy as np
import pytest
from astropy.io import fits

from lensmc.cli import main
from lensmc.errors import InvalidArgumentError
from lensmc.pipeline import load_exposure, load_psf, read_catalogue
from lensmc.pipeline.fits_files import check_input_file, open_fits
from lensmc.simulation import SimulationConfig, simulate_field


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A small simulated exposure (image, weight, PSF) and its catalogue, as written."""
    config = SimulationConfig()
    config.layout.kind = "grid"
    config.layout.n_galaxies = 2
    config.layout.n_stars = 0
    config.instrument.n_exposures = 1
    config.instrument.dither = "none"
    config.shear.n_clones = 1
    directory = tmp_path_factory.mktemp("inputs")
    result = simulate_field(config, directory, seed=2)
    catalogue = directory / "catalogue.fits"
    result.truth["OBJECT_ID", "RA", "DEC"].write(catalogue)
    exposure = result.exposures[0]
    return {"image": exposure.image, "weight": exposure.weight, "psf": exposure.psf,
            "catalogue": catalogue, "directory": directory}


def cut(path, destination, size):
    """A copy of the file's first `size` bytes (a negative size counts from the end)."""
    data = Path(path).read_bytes()
    destination.write_bytes(data[:size] if size >= 0 else data[:len(data) + size])
    return destination


def load(kind, path, files):
    """The Python loader that reads a file of this kind."""
    if kind == "image":
        return load_exposure(path)
    if kind == "weight":
        return load_exposure(files["image"], weight=path)
    if kind == "psf":
        return load_psf(path)
    return read_catalogue(path)


KINDS = ["image", "weight", "psf", "catalogue"]


@pytest.mark.parametrize("kind", KINDS)
def test_a_file_cut_in_half_is_an_error_naming_it(files, tmp_path, kind):
    path = cut(files[kind], tmp_path / f"half_{kind}.fits", os.path.getsize(files[kind]) // 2)
    with pytest.raises(InvalidArgumentError) as raised:
        load(kind, path, files)
    message = str(raised.value)
    assert f"half_{kind}.fits" in message
    assert "truncated" in message


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("size, problem", [
    (100, "not a readable FITS file"),  # inside the first header
    # One header block: a header without its END card, a header without its data, or (the
    # catalogue's) a complete primary HDU without the table extension.
    (2880, "not a readable FITS file|truncated: HDU 0|no table HDU"),
    (-2880 - 1, "truncated"),  # the last data block (and its padding) missing
    (0, "not a readable FITS file"),  # empty
])
def test_a_file_cut_anywhere_is_an_error_naming_it(files, tmp_path, kind, size, problem):
    path = cut(files[kind], tmp_path / f"cut_{kind}.fits", size)
    with pytest.raises(InvalidArgumentError, match=f"cut_{kind}.fits: .*({problem})"):
        load(kind, path, files)


def test_an_image_without_its_final_padding_still_loads(files, tmp_path):
    """FITS pads data to 2880 bytes; a writer that drops the padding of the last HDU loses no
    pixel, and such files are read as before."""
    with open_fits(files["image"]) as hdus:
        end = hdus.fileinfo(0)["datLoc"] + hdus[0].size
    path = cut(files["image"], tmp_path / "unpadded.fits", end)
    assert os.path.getsize(path) < os.path.getsize(files["image"])
    np.testing.assert_array_equal(load_exposure(path).image, load_exposure(files["image"]).image)


def test_a_header_that_claims_more_data_than_the_file_holds_is_truncated(files, tmp_path):
    """A corrupt NAXIS2 (four times the rows, same data), edited in the header's bytes."""
    original = Path(files["psf"]).read_bytes()
    rows = fits.getheader(files["psf"])["NAXIS2"]
    card = f"NAXIS2  = {rows:>20d}".encode()
    assert card in original
    path = tmp_path / "lying.fits"
    path.write_bytes(original.replace(card, f"NAXIS2  = {4 * rows:>20d}".encode(), 1))
    with pytest.raises(InvalidArgumentError, match="lying.fits: .*truncated: HDU 0"):
        load_psf(path)


def test_a_catalogue_cut_inside_its_table_header_is_corrupt(files, tmp_path):
    """astropy drops an extension whose header it cannot read ("no table found"); that is a
    corrupt file, said so."""
    with open_fits(files["catalogue"]) as hdus:
        table_header = hdus.fileinfo(1)["hdrLoc"]
    path = cut(files["catalogue"], tmp_path / "cat.fits", table_header + 1000)
    with pytest.raises(InvalidArgumentError, match="cat.fits: .*corrupt or truncated: HDU 1"):
        read_catalogue(path)


def test_garbage_is_not_a_fits_file(files, tmp_path):
    path = tmp_path / "garbage.fits"
    path.write_bytes(np.random.default_rng(0).bytes(5000))
    for kind in KINDS:
        with pytest.raises(InvalidArgumentError, match="garbage.fits: "):
            load(kind, path, files)


@pytest.mark.parametrize("kind", KINDS)
def test_a_directory_is_not_a_file(files, kind):
    with pytest.raises(InvalidArgumentError, match="is a directory, not a file"):
        load(kind, files["directory"], files)


def test_missing_and_special_files(tmp_path):
    with pytest.raises(InvalidArgumentError, match="nothing.fits: cannot be read as FITS: "
                                                   "no such file"):
        load_exposure(tmp_path / "nothing.fits")
    with pytest.raises(InvalidArgumentError, match="--mask: /dev/null: not a regular file"):
        check_input_file("/dev/null", "--mask")
    fifo = tmp_path / "pipe.fits"
    os.mkfifo(fifo)
    with pytest.raises(InvalidArgumentError, match="pipe.fits: .*not a regular file"):
        load_psf(fifo)  # must not block waiting for a writer


def run_cli(files, tmp_path, **replace):
    """``lensmc measure`` on the files, some replaced; returns the exit status."""
    inputs = {"image": files["image"], "psf": files["psf"], "catalogue": files["catalogue"]}
    inputs.update(replace)
    argv = ["measure", "--image", str(inputs["image"]), "--psf", str(inputs["psf"]),
            "--catalog", str(inputs["catalogue"]), "--fast", "--no-progress",
            "--output", str(tmp_path / "out.fits")]
    if "weight" in inputs:
        argv += ["--weight", str(inputs["weight"])]
    return main(argv)


@pytest.mark.parametrize("kind", KINDS)
def test_cli_measure_exits_2_on_a_truncated_file(files, tmp_path, capsys, kind):
    path = cut(files[kind], tmp_path / f"half_{kind}.fits", os.path.getsize(files[kind]) // 2)
    assert run_cli(files, tmp_path, **{kind: path}) == 2
    err = capsys.readouterr().err
    assert f"half_{kind}.fits" in err and "truncated" in err
    assert "Traceback" not in err
    assert not (tmp_path / "out.fits").exists()


@pytest.mark.parametrize("kind, option", [("image", "--image"), ("psf", "--psf"),
                                          ("catalogue", "--catalog"), ("weight", "--weight")])
def test_cli_measure_exits_2_on_a_directory(files, tmp_path, capsys, kind, option):
    assert run_cli(files, tmp_path, **{kind: files["directory"]}) == 2
    err = capsys.readouterr().err
    assert f"{option}: {files['directory']}: is a directory, not a file" in err


def test_compressed_files_load_and_a_cut_one_is_an_error(files, tmp_path):
    """Header offsets of a gzipped file are in the uncompressed stream: a whole one loads,
    a cut one is an error naming it (not mistaken either way by comparing lengths)."""
    import gzip

    packed = gzip.compress(Path(files["image"]).read_bytes())
    whole = tmp_path / "image.fits.gz"
    whole.write_bytes(packed)
    np.testing.assert_array_equal(load_exposure(whole).image,
                                  load_exposure(files["image"]).image)
    half = tmp_path / "half.fits.gz"
    half.write_bytes(packed[:len(packed) // 2])
    with pytest.raises(InvalidArgumentError, match="half.fits.gz: cannot be read as FITS"):
        load_exposure(half)
