"""The built-in demonstration end to end: simulate a small Euclid-like field, measure every
truth object with the default MCMC, calibrate, and write the catalogue and plots.

Small (3 patches x 4 clones of 4 galaxies and 2 stars, 2 threads) so that it runs in well
under a minute and a half; m and c are far too noisy at this size to be compared with zero,
so only their being finite is checked (``make demo`` runs the full size). Run with ``-s`` for the demo's own report.
"""

import time

import numpy as np
import pytest
from astropy.table import Table

import lensmc
from lensmc.calibration import star_galaxy_metrics
from lensmc.demo import run_demo
from lensmc.pipeline.catalogue import COLUMNS

PATCHES = 3
GALAXIES = 4
PLOTS = ("m_c_plane.png", "ellipticity_in_out.png", "chi2_histogram.png", "residuals.png")
#: Columns a shear catalogue must have (Euclid LensMC names, without the SHE_LENSMC_ prefix).
ESSENTIAL_COLUMNS = ("OBJECT_ID", "RA", "DEC", "G1", "G2", "E1_VAR", "E2_VAR", "E1E2_COVAR",
                     "SHEAR_WEIGHT", "RE", "FLUX", "SNR", "BULGE_FRAC", "CHI2", "FIT_FLAGS")
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    output = tmp_path_factory.mktemp("demo")
    start = time.perf_counter()
    catalogue, bias, seconds = run_demo(output=output, workers=2, patches=PATCHES,
                                        galaxies=GALAXIES, stars=2, progress=False)
    print(f"\n[stats] demo ({PATCHES} patches, {GALAXIES} galaxies each): {len(catalogue)} rows "
          f"in {time.perf_counter() - start:.1f} s (run_demo reports {seconds:.1f} s); "
          f"m1 {bias.m1:+.3f} +- {bias.m1_err:.3f}  m2 {bias.m2:+.3f} +- {bias.m2_err:.3f}  "
          f"c1 {bias.c1:+.4f} +- {bias.c1_err:.4f}  c2 {bias.c2:+.4f} +- {bias.c2_err:.4f}")
    return output, catalogue, bias


@pytest.fixture(scope="module")
def written(demo):
    """The catalogue as written to disk and the simulation's truth catalogue."""
    output, _, _ = demo
    path = output / "shear_catalogue.fits"
    assert path.is_file() and path.stat().st_size > 0
    catalogue = Table.read(path, hdu=1)
    truth = Table.read(output / "simulation" / "truth.fits", hdu=1)
    return catalogue, truth


def test_catalogue_has_one_row_per_truth_object(demo, written):
    _, returned, _ = demo
    catalogue, truth = written
    assert len(catalogue) == len(truth) == len(returned)
    assert len(np.unique(catalogue["OBJECT_ID"])) == len(catalogue)
    assert np.array_equal(np.sort(catalogue["OBJECT_ID"]), np.sort(truth["OBJECT_ID"]))
    # Both object types and every patch and clone made it through.
    assert np.any(truth["IS_STAR"]) and np.any(~truth["IS_STAR"])
    assert len(np.unique(truth["PATCH_ID"])) == PATCHES
    assert np.count_nonzero(~truth["IS_STAR"]) == PATCHES * truth.meta["NCLONE"] * GALAXIES


def test_catalogue_columns(written):
    catalogue, _ = written
    assert catalogue.colnames == [name for name, *_ in COLUMNS]
    missing = [name for name in ESSENTIAL_COLUMNS if name not in catalogue.colnames]
    assert not missing
    assert catalogue.meta["FLAGSVER"] == lensmc.FLAGS_VERSION


def test_plots_are_written(demo):
    output, _, _ = demo
    for name in PLOTS:
        path = output / "plots" / name
        assert path.is_file(), name
        content = path.read_bytes()
        assert len(content) > 1000 and content.startswith(PNG_SIGNATURE), name


def test_shear_bias_is_finite(demo):
    _, _, bias = demo
    values = [bias.m1, bias.m2, bias.c1, bias.c2]
    errors = [bias.m1_err, bias.m2_err, bias.c1_err, bias.c2_err]
    assert np.all(np.isfinite(values)), values
    assert np.all(np.isfinite(errors)) and np.all(np.asarray(errors) > 0), errors
    assert bias.n_points >= 3


def test_star_galaxy_separation(written):
    catalogue, truth = written
    truth = truth[np.searchsorted(truth["OBJECT_ID"], catalogue["OBJECT_ID"])]
    assert np.array_equal(truth["OBJECT_ID"], catalogue["OBJECT_ID"])
    # A failed measurement (RE NaN) counts as not classified a galaxy.
    size = np.where(np.isfinite(catalogue["RE"]), catalogue["RE"], 0.0)
    metrics = star_galaxy_metrics(size, np.asarray(truth["IS_STAR"]))
    print(f"\n[stats] star/galaxy: TPR {metrics.tpr:.3f} FPR {metrics.fpr:.3f} "
          f"purity {metrics.purity:.3f}")
    assert metrics.tpr > 0.5
    # Stars get no shear weight.
    assert np.all(catalogue["SHEAR_WEIGHT"][catalogue["RE"] <= 0.15] == 0)


def test_no_unflagged_nan(written):
    catalogue, _ = written
    flagged = catalogue["FIT_FLAGS"] != 0
    for name in ("G1", "G2", "SHEAR_WEIGHT"):
        bad = ~np.isfinite(catalogue[name]) & ~flagged
        ids = list(catalogue["OBJECT_ID"][bad])
        assert not np.any(bad), f"{name}: NaN without a flag for objects {ids}"
    weight = np.asarray(catalogue["SHEAR_WEIGHT"])
    assert np.all(weight[np.isfinite(weight)] >= 0)
    print(f"\n[stats] flagged rows {int(np.sum(flagged))} of {len(catalogue)}; flags "
          f"{sorted(set(int(f) for f in catalogue['FIT_FLAGS']))}")
