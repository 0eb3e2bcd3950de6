"""Fixtures shared by the Python tests.

The data fixtures are session-scoped: the template bank is read-only, and the simulated
fields are only read (tests that alter an exposure or a catalogue work on copies), so every
test module shares one of each instead of building its own.
"""

import pytest

from lensmc import TemplateBank
from lensmc.pipeline import load_exposure, load_psf
from lensmc.simulation import simulate_field
from pipeline_helpers import grid_config
from simulation_helpers import small_config


@pytest.fixture(scope="session")
def bank():
    """The default template bank."""
    return TemplateBank()


@pytest.fixture(scope="session")
def field(tmp_path_factory):
    """6 galaxies and a star on a grid, 2 sub-pixel-dithered exposures, from FITS files.

    ``(result, exposures, psfs, catalogue)``: the simulation's result, its exposures and
    PSFs loaded as pipeline inputs, and the truth catalogue's OBJECT_ID, RA and DEC.
    """
    result = simulate_field(grid_config(), tmp_path_factory.mktemp("field"), seed=11)
    exposures = [load_exposure(f.image) for f in result.exposures]
    psfs = [load_psf(f.psf) for f in result.exposures]
    return result, exposures, psfs, result.truth["OBJECT_ID", "RA", "DEC"]


@pytest.fixture(scope="session")
def small_run(tmp_path_factory):
    """The simulator's result for a small grid patch (``small_config()``) with seed 7."""
    return simulate_field(small_config(), tmp_path_factory.mktemp("small"), seed=7)


@pytest.fixture
def measure_catalogue_calls(monkeypatch):
    """The keyword arguments of every ``lensmc.pipeline.measure_catalogue`` call the test
    makes (the calls still run): to check that command-line options reach the run."""
    import lensmc.pipeline as pipeline

    calls = []
    real = pipeline.measure_catalogue

    def spy(*args, **kwargs):
        calls.append(kwargs)
        return real(*args, **kwargs)

    monkeypatch.setattr(pipeline, "measure_catalogue", spy)
    return calls
