"""PSF leakage on a field whose PSF varies (:func:`lensmc.calibration.field_psf_leakage`):
the regression on synthetic residuals, and a small simulated field measured with the truth
PSF grid and with the fixed PSF of the detector's centre (the fast version of
``benchmarks/varying_psf.py``)."""

import numpy as np
import pytest

from lensmc import InvalidArgumentError, MeasureConfig
from lensmc.calibration import field_psf_leakage
from lensmc.pipeline import load_exposure, load_psf, measure_catalogue
from lensmc.pipeline.psf_models import load_psf_model
from lensmc.plots import plot_psf_leakage_field
from lensmc.simulation import SimulationConfig, simulate_field

SIDE = 1000


def synthetic(alpha, n=4000, noise=1e-3, seed=2):
    rng = np.random.default_rng(seed)
    x, y = rng.uniform(0, SIDE, (2, n))
    u, v = x / SIDE * 2 - 1, y / SIDE * 2 - 1
    e_psf = np.stack([0.03 * (u * u - v * v), 0.05 * u * v], axis=1)
    e_true = rng.normal(0, 0.25, (n, 2))
    e = e_true + np.asarray(alpha) * e_psf + 0.002 + rng.normal(0, noise, (n, 2))
    return e, e_true, e_psf, np.ones(n), x, y


@pytest.mark.parametrize("alpha", [(0.0, 0.0), (0.2, -0.1)])
def test_injected_leakage_is_recovered_within_its_error(alpha):
    leakage, cells = field_psf_leakage(*synthetic(alpha), shape=(SIDE, SIDE), cells=4)
    assert leakage.n_patches == len(cells) == 16
    for i, (got, err, want) in enumerate(((leakage.alpha1, leakage.alpha1_err, alpha[0]),
                                          (leakage.alpha2, leakage.alpha2_err, alpha[1]))):
        # The error of a slope: the cells' error (noise / sqrt(n)) over the spread of
        # their ε_PSF times sqrt(cells).
        spread = np.std(cells[f"e_psf{i + 1}"]) * np.sqrt(len(cells))
        expected = 1e-3 / np.sqrt(4000 / 16) / spread
        assert 0.5 < err / expected < 2.0, (err, expected)
        assert abs(got - want) < 4 * err
    assert abs(leakage.c0_1 - 0.002) < 4 * leakage.c0_1_err
    np.testing.assert_array_equal(cells["n_objects"].sum(), 4000)


def test_zero_weight_rows_are_left_out_and_bad_input_is_named():
    e, e_true, e_psf, w, x, y = synthetic((0.2, -0.1))
    e[:100] = np.nan
    w[:100] = 0.0
    leakage, cells = field_psf_leakage(e, e_true, e_psf, w, x, y, (SIDE, SIDE))
    assert cells["n_objects"].sum() == 3900 and np.isfinite(leakage.alpha1)
    with pytest.raises(InvalidArgumentError, match="cells"):
        field_psf_leakage(e, e_true, e_psf, w, x, y, (SIDE, SIDE), cells=1)
    with pytest.raises(InvalidArgumentError, match="shape"):
        field_psf_leakage(e, e_true, e_psf, w, x, y, (SIDE,))
    with pytest.raises(InvalidArgumentError, match="finite"):
        field_psf_leakage(e, e_true, e_psf, np.ones(len(w)), x, y, (SIDE, SIDE))
    corner = np.zeros(len(w))
    corner[(x < 100) & (y < 100)] = 1.0  # one cell only
    corner[:100] = 0.0
    with pytest.raises(InvalidArgumentError, match="fewer than 3 cells"):
        field_psf_leakage(e, e_true, e_psf, corner, x, y, (SIDE, SIDE))


@pytest.fixture(scope="module")
def varying_field(tmp_path_factory):
    """One patch of 16 bright galaxies x 4 clones through the optical field PSF."""
    config = SimulationConfig()
    config.layout.n_galaxies = 16
    config.layout.n_stars = 0
    config.population.galaxy_magnitudes = (20.0, 21.0)
    config.population.size_range = (0.1, 0.3)
    config.instrument.n_exposures = 1
    config.instrument.exposure_time = 565.0 * 100
    config.psf.field_variation = "optical"
    config.psf.e1 = config.psf.e2 = 0.0
    config.psf.n_wavelengths = 3
    config.psf.field_nodes = 3
    config.psf.grid_spacing = 48
    return simulate_field(config, tmp_path_factory.mktemp("varying"), seed=4)


def leakage_of(sim, psf_of):
    config = MeasureConfig()
    config.map_only = True
    truth = sim.truth
    es = []
    for clone in range(4):
        f = next(f for f in sim.exposures if f.clone == clone)
        rows = truth["CLONE_ID"] == clone
        table = measure_catalogue([load_exposure(f.image)], [psf_of(f)],
                                  truth["OBJECT_ID", "RA", "DEC"][rows], measure_config=config,
                                  progress=False)
        assert list(table["OBJECT_ID"]) == list(truth["OBJECT_ID"][rows])
        es.append(np.stack([table["G1"], table["G2"]], axis=1))
    e = np.concatenate(es)
    ok = np.all(np.isfinite(e), axis=1)
    assert ok.mean() > 0.9
    e_true = np.stack([truth["E1_SHEARED"], truth["E2_SHEARED"]], axis=1)
    e_psf = np.stack([truth["PSF_E1"], truth["PSF_E2"]], axis=1)
    shape = load_exposure(sim.exposures[0].image).image.shape
    return field_psf_leakage(np.where(ok[:, None], e, 0.0), e_true, e_psf, ok.astype(float),
                             truth["X"][:, 0], truth["Y"][:, 0], shape, cells=3), shape


def test_truth_psf_removes_the_leakage_a_fixed_psf_shows(varying_field, tmp_path):
    sim = varying_field
    (truth, cells_truth), shape = leakage_of(sim, lambda f: load_psf_model(f.psf))
    (fixed, cells_fixed), _ = leakage_of(sim, lambda f: load_psf(sim.psfs[0]))
    print(f"\n[stats] truth PSF: α1 {truth.alpha1:+.4f} ± {truth.alpha1_err:.4f}, α2 "
          f"{truth.alpha2:+.4f} ± {truth.alpha2_err:.4f}; centre PSF: α1 {fixed.alpha1:+.3f} ± "
          f"{fixed.alpha1_err:.3f}, α2 {fixed.alpha2:+.3f} ± {fixed.alpha2_err:.3f}")
    # The PSF at the centre leaks most of the field's PSF ellipticity into the galaxies...
    assert fixed.alpha2 > 0.3 and fixed.alpha2 > 3 * fixed.alpha2_err
    # ...which each object's own (truth) PSF removes.
    # (reached: α within ±0.05 at this size, |α| ~ 0.02-0.04 ± 0.01-0.015)
    assert abs(truth.alpha1) < 0.08 and abs(truth.alpha2) < 0.08
    assert abs(truth.alpha2) < fixed.alpha2 / 5
    path = tmp_path / "leakage.png"
    residuals = {"centre": {"x": [100.0, 300.0], "y": [50.0, 200.0], "de1": [0.01, -0.01],
                            "de2": [0.0, 0.02], "dsize": [0.01, 0.03]}}
    plot_psf_leakage_field({"truth": cells_truth, "centre": cells_fixed}, residuals, shape,
                           path)
    assert path.read_bytes().startswith(b"\x89PNG") and path.stat().st_size > 10000
