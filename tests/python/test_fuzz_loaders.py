"""A short run of the fuzz targets (:mod:`fuzz_loaders`) for the FITS loaders and the
run directory's readers: mutated corpus files give a valid result or an InvalidArgumentError."""

import time

import pytest

import fuzz_loaders
from lensmc import InvalidArgumentError


@pytest.mark.parametrize("name, test", fuzz_loaders.property_tests(60),
                         ids=lambda value: value if isinstance(value, str) else "")
def test_mutated_input_file_gives_a_result_or_invalid_argument(name, test):
    test()


def test_corpus_files_load(tmp_path):
    """The unmutated corpus loads: the fuzzing starts from valid files."""
    for data in fuzz_loaders.corpus("exposure")[:1]:
        path = tmp_path / "e.fits"
        path.write_bytes(data)
        assert fuzz_loaders.load_exposure(path).image.shape == (40, 40)
    path = tmp_path / "p.fits"
    path.write_bytes((fuzz_loaders.CORPUS / "psf_oversampled.fits").read_bytes())
    assert fuzz_loaders.load_psf(path).oversampling == 3
    directory = fuzz_loaders._run_directory(fuzz_loaders.corpus("manifest")[0],
                                            fuzz_loaders.corpus("tile")[0])
    try:
        assert sorted(fuzz_loaders._resume(directory)) == [0, 1, 2]
    finally:
        fuzz_loaders.shutil.rmtree(directory)


def test_huge_axis_count_is_refused_not_looped_over():
    """The fuzzer's first hang: NAXIS = 10**20 made astropy loop over 10**20 axes."""
    start = time.monotonic()
    with pytest.raises(InvalidArgumentError, match="NAXIS"):
        fuzz_loaders.load_psf(fuzz_loaders.CORPUS / "psf_with_naxis_1e20.fits")
    assert time.monotonic() - start < 5.0
