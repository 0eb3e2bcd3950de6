"""The catalogue run (:mod:`lensmc.pipeline.run`): accuracy against deeper data and joint fits,
identical results for any number of workers, run directories and resume, capped groups.

Small simulated fields (``field`` in ``conftest.py``), MAP-only fits where the test is about
plumbing and short chains where MCMC output is needed.
"""

import json

import numpy as np
import pytest
from astropy.table import Table
from scipy import stats

from lensmc import MEASUREMENT_FLAGS
from lensmc.errors import InvalidArgumentError
from lensmc.pipeline import (
    PIPELINE_FLAGS,
    PipelineConfig,
    detect_and_segment,
    load_exposure,
    load_psf,
    measure_catalogue,
)
from lensmc.simulation import simulate_field
from pipeline_helpers import (
    ERROR,
    NO_DATA,
    OFF_IMAGE,
    assert_tables_identical,
    fast,
    grid_config,
    measure,
    paint,
    short_chains,
    tile_files,
)


def test_dithered_exposures_agree_with_one_exposure_of_the_combined_depth(tmp_path, bank):
    """Four dithered exposures and one exposure four times as long: the same ellipticities
    and magnitudes within the errors (independent noise, so the differences are pulls of
    variance var_a + var_b).

    MAP with Laplace errors on galaxies fainter than 22.5: the errors leave out the
    sources' own Poisson noise (as the paper's do), which matters for brighter ones, and
    the variance of 200 MCMC samples with effective sizes of 5-30 scatters too much for a
    chi-square test of 20 pulls."""
    mags = (22.5, 24.0)
    dithered = simulate_field(grid_config(galaxies=10, stars=0, exposures=4, magnitudes=mags),
                              tmp_path / "dithered", seed=5)
    deep = simulate_field(grid_config(galaxies=10, stars=0, exposures=1, exposure_time=4 * 565.0,
                                      magnitudes=mags), tmp_path / "deep", seed=5)
    np.testing.assert_allclose(dithered.truth["E1_SHEARED"], deep.truth["E1_SHEARED"])
    tables = []
    for result in (dithered, deep):
        exposures = [load_exposure(f.image) for f in result.exposures]
        psfs = [load_psf(f.psf) for f in result.exposures]
        tables.append(measure_catalogue(exposures, psfs, result.truth, bank=bank,
                                        measure_config=fast(), progress=False))
    a, b = tables
    assert list(a["NEXP"]) == [4] * 10 and list(b["NEXP"]) == [1] * 10
    serious = ~(MEASUREMENT_FLAGS["BULGE_MODE_SWAPPED"] | MEASUREMENT_FLAGS["BAD_FIT"])
    good = ((a["FIT_FLAGS"] & serious) == 0) & ((b["FIT_FLAGS"] & serious) == 0)
    assert good.sum() >= 8
    pulls = np.concatenate([
        (a[c][good] - b[c][good]) / np.sqrt(a[v][good] + b[v][good])
        for c, v in (("G1", "E1_VAR"), ("G2", "E2_VAR"))])
    assert np.all(np.abs(pulls) < 4.5), pulls
    assert np.sum(pulls**2) < stats.chi2.ppf(0.999, len(pulls)), pulls
    # Photometric normalisation: e-/s from GAIN, EXPTIME and the zero point.
    # (Flux errors are not reported; faint galaxies' sizes and fluxes are degenerate.)
    for table in (a, b):
        offsets = table["MAGNITUDE"][good] - dithered.truth["MAG"][good]
        assert abs(np.mean(offsets)) < 0.05 and np.median(np.abs(offsets)) < 0.1


@pytest.fixture(scope="module")
def pair_field(field, bank):
    """8 pairs of similar galaxies 0.7" apart, far from each other, with a SEP segmentation."""
    rng = np.random.default_rng(5)
    n, columns, spacing, separation = 8, 4, 60, 7.0
    cx = (np.arange(n) % columns + 0.5) * spacing
    cy = (np.arange(n) // columns + 0.5) * spacing
    angle = rng.uniform(0, np.pi, n)
    dx, dy = 0.5 * separation * np.cos(angle), 0.5 * separation * np.sin(angle)
    objects = dict(x=np.concatenate([cx - dx, cx + dx]) + rng.uniform(-0.5, 0.5, 2 * n),
                   y=np.concatenate([cy - dy, cy + dy]) + rng.uniform(-0.5, 0.5, 2 * n),
                   mag=rng.uniform(21.0, 22.0, 2 * n), re=rng.uniform(0.25, 0.4, 2 * n),
                   e1=rng.normal(0, 0.25, 2 * n), e2=rng.normal(0, 0.25, 2 * n))
    exposure, ra, dec = paint(objects, columns * spacing, 1, field[0].psfs[0], bank)
    _, segmented = detect_and_segment([exposure])
    catalogue = Table({"OBJECT_ID": np.arange(1, 2 * n + 1), "RA": ra, "DEC": dec})
    return segmented, load_psf(field[0].psfs[0]), catalogue, objects


def test_joint_fits_of_close_pairs_reduce_the_neighbour_bias(pair_field, bank):
    """Pairs within r_friend fitted jointly vs each member alone with the other masked by
    the segmentation: the joint fit removes most of the neighbour bias."""
    exposures, psf, catalogue, truth = pair_field
    errors = {}
    for name, r_friend in (("joint", 1.0), ("single", 0.0)):
        table = measure_catalogue(exposures, [psf], catalogue, measure_config=fast(),
                                  config=PipelineConfig(r_friend=r_friend), bank=bank,
                                  progress=False)
        expected_size = 2 if r_friend else 1
        assert np.all(table["GROUP_SIZE"] == expected_size)
        assert not np.any(table["FIT_FLAGS"] & (ERROR | NO_DATA | OFF_IMAGE))
        errors[name] = np.hypot(table["G1"] - truth["e1"], table["G2"] - truth["e2"])
    rms = {name: float(np.sqrt(np.mean(e**2))) for name, e in errors.items()}
    assert rms["joint"] < 0.05, rms
    assert rms["joint"] < 0.3 * rms["single"], rms
    assert np.median(errors["joint"]) < 0.5 * np.median(errors["single"]), rms


def test_results_identical_for_one_and_two_workers(field, bank):
    config = short_chains()
    one = measure(field, bank, config=config, workers=1)
    two = measure(field, bank, config=config, workers=2)
    assert_tables_identical(one, two)
    assert np.all(np.isfinite(one["ACCEPTANCE"]))
    # The seed matters, and the caller's configuration is left as it was.
    config.seed = 1
    other = measure(field, bank, config=config, workers=2)
    assert not np.array_equal(one["G1"], other["G1"])
    assert config.keep_chain is False


def test_resume_from_a_run_directory(field, bank, tmp_path):
    path = tmp_path / "run"
    small = PipelineConfig(tile_size=10.0)
    full = measure(field, bank, run_dir=path, pipeline=small)
    files = tile_files(path)
    assert len(files) > 2
    # An interrupted run: two tiles done, a third torn (a copy cut short).
    for extra in files[3:]:
        extra.unlink()
    files[2].write_bytes(files[2].read_bytes()[:100])
    resumed = measure(field, bank, run_dir=path, workers=2, pipeline=small)
    assert_tables_identical(full, resumed)
    tasks = [json.loads(line)["task"] for f in tile_files(path)
             for line in f.read_text().splitlines()[1:]]
    assert sorted(tasks) == list(range(len(full)))
    # A finished run directory measures nothing more, and a different run refuses it.
    assert_tables_identical(full, measure(field, bank, run_dir=path, pipeline=small))
    other = fast()
    other.seed = 3
    with pytest.raises(InvalidArgumentError, match=r"run_dir \(--run-dir\).*fingerprint"):
        measure(field, bank, config=other, run_dir=path, pipeline=small)


def test_large_groups_are_capped_and_flagged(field, bank):
    """A chain of 6 objects 0.6" apart with max_group_size 3: each measured alone, flagged,
    promptly."""
    _, exposures, _, _ = field
    ny, nx = exposures[0].image.shape
    corner = nx / 3  # where four cells of the 3 x 3 grid meet: empty sky
    catalogue = Table({"OBJECT_ID": np.arange(1, 7), "X": corner - 15 + 6.0 * np.arange(6),
                       "Y": np.full(6, corner)})
    table = measure_catalogue(exposures, field[2], catalogue, measure_config=fast(),
                              config=PipelineConfig(max_group_size=3), bank=bank,
                              progress=False)
    assert np.all(table["GROUP_SIZE"] == 6) and len(set(table["GROUP_ID"])) == 1
    assert np.all(table["FIT_FLAGS"] & PIPELINE_FLAGS["GROUP_TOO_LARGE"])
    assert not np.any(table["FIT_FLAGS"] & ERROR)
