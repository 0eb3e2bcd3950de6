"""Writes the golden catalogues that guard the numbers against unintended change.

A small random field (a friend-of-friend pair, so the joint fit is covered, and a single)
with 2 dithered exposures is simulated and measured twice: short MCMC chains and MAP only.
`test_golden.py` repeats exactly this and compares every numeric column bit for bit.

Run it only when a change means to move the numbers, and say why in the commit:

    python tests/python/golden/make_golden.py
"""

from pathlib import Path

from lensmc import MeasureConfig
from lensmc.pipeline import load_exposure, load_psf, measure_catalogue
from lensmc.simulation import SimulationConfig, simulate_field

HERE = Path(__file__).resolve().parent
SEED = 2


def field_config():
    config = SimulationConfig()
    config.layout.kind = "random"
    config.layout.n_galaxies = 3
    config.layout.n_stars = 0
    config.layout.galaxy_density = 300.0  # dense: with this seed, a pair and a single
    config.instrument.n_exposures = 2
    config.instrument.dither = "subpixel"
    config.shear.n_clones = 1
    config.population.galaxy_magnitudes = (20.5, 23.0)
    return config


def measure_configs():
    mcmc = MeasureConfig()
    mcmc.sampler.burn_in = 150
    mcmc.sampler.samples = 50
    mcmc.seed = 7
    fast = MeasureConfig()
    fast.map_only = True
    return {"mcmc": mcmc, "map": fast}


def golden_tables(workdir):
    """The catalogues of the golden run, by name, measured on a field simulated in `workdir`."""
    result = simulate_field(field_config(), Path(workdir), seed=SEED)
    exposures = [load_exposure(f.image) for f in result.exposures]
    psfs = [load_psf(f.psf) for f in result.exposures]
    catalogue = result.truth["OBJECT_ID", "RA", "DEC"]
    return {name: measure_catalogue(exposures, psfs, catalogue, measure_config=config,
                                    progress=False)
            for name, config in measure_configs().items()}


if __name__ == "__main__":
    import tempfile

    with tempfile.TemporaryDirectory() as workdir:
        for name, table in golden_tables(workdir).items():
            table.meta.clear()
            table.write(HERE / f"golden_{name}.fits", overwrite=True)
            print(name, len(table), "rows; groups:", len(set(table["GROUP_ID"])))
