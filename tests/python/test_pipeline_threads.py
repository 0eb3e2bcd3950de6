"""``threads=T`` gives the same rows bit for bit with the MCMC too, on masked dithered
exposures of one PSF (whose renders share passes in the likelihood).

The executor tests check threads with MAP-only fits; here the tempered chains, the random
streams per object and the shared render passes of exposures with the same PSF and
Jacobian are all exercised on threads. Short chains keep it to well under a minute.
"""

import numpy as np
import pytest

from lensmc import MeasureConfig, TemplateBank
from lensmc.pipeline import load_exposure, load_psf, measure_catalogue
from lensmc.simulation import SimulationConfig, simulate_field


@pytest.fixture(scope="module")
def field(tmp_path_factory):
    """4 galaxies, 2 sub-pixel-dithered exposures with a bad column and a block masked."""
    directory = tmp_path_factory.mktemp("threads_field")
    config = SimulationConfig()
    config.layout.kind = "grid"
    config.layout.n_galaxies = 4
    config.layout.n_stars = 0
    config.instrument.n_exposures = 2
    config.instrument.dither = "subpixel"
    config.shear.n_clones = 1
    config.population.galaxy_magnitudes = (20.5, 22.5)
    result = simulate_field(config, directory, seed=9)
    exposures = []
    for e, files in enumerate(result.exposures):
        plain = load_exposure(files.image)
        mask = np.zeros(plain.image.shape, dtype=np.int16)
        mask[:, 7 + 5 * e] = 1
        mask[20:26, 30:40] = 1
        exposures.append(load_exposure(files.image, mask=mask))
    psfs = [load_psf(f.psf) for f in result.exposures]
    return exposures, psfs, result.truth["OBJECT_ID", "RA", "DEC"]


def short_chains():
    config = MeasureConfig()
    config.sampler.burn_in = 60
    config.sampler.cool_steps = 30  # the kept phase starts at temperature 1
    config.sampler.samples = 40
    return config


def test_mcmc_rows_are_identical_on_one_two_and_three_threads(field):
    exposures, psfs, catalogue = field
    bank = TemplateBank()
    runs = [measure_catalogue(exposures, psfs, catalogue, measure_config=short_chains(),
                              bank=bank, progress=False, threads=t) for t in (1, 2, 3)]
    reference = runs[0]
    assert len(reference) == len(catalogue)
    # The chains ran: a finite error and likelihood calls beyond the optimiser's.
    assert np.all(np.isfinite(np.asarray(reference["E1_VAR"], dtype=float)))
    assert np.all(np.asarray(reference["LIKELIHOOD_CALLS"]) > 100)
    for rows in runs[1:]:
        assert rows.colnames == reference.colnames
        for name in reference.colnames:
            a, b = np.asarray(reference[name]), np.asarray(rows[name])
            assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), name
