"""Star/galaxy separation metrics and the ROC curve (:mod:`lensmc.calibration.selection`).
"""

import numpy as np
import pytest

from lensmc.calibration import roc_curve, star_galaxy_metrics


def test_star_galaxy_metrics_on_a_hand_made_catalogue():
    # Galaxies: 4 above 0.15" and one below (a false negative); stars: 3 below and one above
    # (a false positive).
    size = [0.3, 0.5, 0.2, 0.16, 0.1, 0.05, 0.1, 0.01, 0.2]
    is_star = [False, False, False, False, False, True, True, True, True]
    metrics = star_galaxy_metrics(size, is_star)
    assert (metrics.n_g, metrics.n_not_s, metrics.n_s, metrics.n_not_g) == (4, 1, 3, 1)
    assert metrics.tpr == pytest.approx(0.8)
    assert metrics.fpr == pytest.approx(0.25)
    assert metrics.purity == pytest.approx(0.8)
    assert metrics.star_fraction == pytest.approx(3 / 7)
    # The paper's worked example: TPR 93.3%, FPR 4.6%, star fraction 6.6% give p(g|+) 99.7%.
    p_s = 0.066
    p_g_plus = 0.933 * (1 - p_s) / (0.933 * (1 - p_s) + 0.046 * p_s)
    assert p_g_plus == pytest.approx(0.997, abs=5e-4)
    assert metrics.p_galaxy_given_positive == pytest.approx(
        0.8 * (4 / 7) / (0.8 * (4 / 7) + 0.25 * (3 / 7)))
    assert star_galaxy_metrics(size, is_star, threshold=0.6).tpr == 0.0


def test_roc_curve_is_monotonic_and_spans_the_unit_square():
    rng = np.random.default_rng(8)
    is_star = rng.uniform(size=3000) < 0.1
    size = np.where(is_star, rng.normal(0.08, 0.04, 3000), rng.lognormal(np.log(0.3), 0.5, 3000))
    roc = roc_curve(size, is_star)
    assert np.all(np.diff(roc.thresholds) > 0)
    assert np.all(np.diff(roc.tpr) <= 0) and np.all(np.diff(roc.fpr) <= 0)
    assert (roc.tpr[0], roc.fpr[0]) == (1.0, 1.0)
    assert (roc.tpr[-1], roc.fpr[-1]) == (0.0, 0.0)
    assert 0.9 < roc.auc <= 1.0
    at = roc_curve(size, is_star, thresholds=[0.15])
    metrics = star_galaxy_metrics(size, is_star, 0.15)
    assert (at.tpr[0], at.fpr[0]) == pytest.approx((metrics.tpr, metrics.fpr))
    # Hand-made: P(galaxy size > star size), ties counting one half, is 17/20.
    small = roc_curve([0.3, 0.5, 0.2, 0.16, 0.1, 0.05, 0.1, 0.01, 0.2], [0] * 5 + [1] * 4)
    assert small.auc == pytest.approx(17 / 20)
