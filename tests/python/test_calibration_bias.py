"""Shear-bias regression (:mod:`lensmc.calibration.bias`, paper App. E): m and c recovered
from synthetic catalogues with a known bias, error bars against the scatter over many
realisations, clone cancellation, the measurement/selection split, binned bias and PSF
leakage.
"""

import numpy as np
import pytest

from lensmc.calibration import (
    MAGNITUDE_BINS,
    bias_split,
    binned_shear_bias,
    fit_line,
    psf_leakage,
    shear_bias,
)
from lensmc.errors import InvalidArgumentError
from calibration_helpers import make_catalogue


def pulls(result, m, c):
    return np.array([(result.m1 - m[0]) / result.m1_err, (result.m2 - m[1]) / result.m2_err,
                     (result.c1 - c[0]) / result.c1_err, (result.c2 - c[1]) / result.c2_err])


def test_fit_line_matches_the_explicit_appendix_e_formulae():
    rng = np.random.default_rng(3)
    g = rng.uniform(-0.02, 0.03, 500)
    e = 1.01 * g + 0.002 + rng.normal(0, 0.3, 500)
    w = rng.uniform(0.5, 2.0, 500)
    dg = e - g
    sw, swg, swg2 = w.sum(), (w * g).sum(), (w * g * g).sum()
    swd, swdg = (w * dg).sum(), (w * dg * g).sum()
    delta = swg2 * sw - swg**2
    m = (swdg * sw - swd * swg) / delta
    c = (swd * swg2 - swdg * swg) / delta
    chi2_nu = (w * (dg - m * g - c) ** 2).sum() / (len(g) - 2)

    fit = fit_line(dg, g, w)
    assert fit.slope == pytest.approx(m, rel=1e-10)
    assert fit.intercept == pytest.approx(c, rel=1e-10)
    assert fit.slope_err == pytest.approx(np.sqrt(chi2_nu * sw / delta), rel=1e-10)
    assert fit.intercept_err == pytest.approx(np.sqrt(chi2_nu * swg2 / delta), rel=1e-10)
    assert fit.covariance == pytest.approx(-chi2_nu * swg / delta, rel=1e-10)
    assert fit.dof == 498
    # The χ²/ν rescaling makes the result blind to the weights' normalisation.
    scaled = fit_line(dg, g, 7.0 * w)
    assert scaled.slope_err == pytest.approx(fit.slope_err, rel=1e-12)


def test_shear_bias_recovers_injected_m_and_c():
    rng = np.random.default_rng(11)
    m, c = (0.05, -0.03), (2e-3, -1e-3)
    cat = make_catalogue(rng, 2500, 10, m, c, clones=True, noise=(0.005, 0.05))
    result = shear_bias(cat["e"], cat["g"], cat["weight"], groups=cat["clone_set"])
    assert np.all(np.abs(pulls(result, m, c)) < 4)
    assert max(result.m1_err, result.m2_err) < 0.007
    assert max(result.c1_err, result.c2_err) < 1e-4
    assert result.m == pytest.approx(0.5 * (result.m1 + result.m2))
    assert result.m_err == pytest.approx(0.5 * np.hypot(result.m1_err, result.m2_err))
    assert result.n_objects == 100_000 and result.n_points == 25_000
    # The (N, 2) real form is the same input as the complex form.
    as_pairs = shear_bias(np.c_[cat["e"].real, cat["e"].imag], np.c_[cat["g"].real, cat["g"].imag],
                          cat["weight"], groups=cat["clone_set"])
    assert as_pairs == result


@pytest.mark.parametrize("clones", [False, True])
def test_error_bars_cover_the_truth_at_the_stated_rate(clones):
    # 300 independent realisations, 4 estimates each (m1, m2, c1, c2): 1200 pulls, so the
    # binomial scatter of the 1σ fraction is 1.3% and of the 2σ fraction 0.6%.
    rng = np.random.default_rng(2024)
    m, c = (0.01, -0.02), (1e-3, -5e-4)
    all_pulls = []
    for _ in range(300):
        if clones:
            cat = make_catalogue(rng, 250, 4, m, c, clones=True)
            result = shear_bias(cat["e"], cat["g"], cat["weight"], groups=cat["clone_set"])
        else:
            cat = make_catalogue(rng, 200, 20, m, c)
            result = shear_bias(cat["e"], cat["g"], cat["weight"])
        all_pulls.append(pulls(result, m, c))
    pull = np.abs(np.concatenate(all_pulls))
    assert np.mean(pull < 1) == pytest.approx(0.683, abs=0.045)
    assert np.mean(pull < 2) == pytest.approx(0.954, abs=0.02)


def test_clone_cancellation_gives_much_smaller_errors():
    rng = np.random.default_rng(5)
    m, c = (0.0, 0.0), (0.0, 0.0)
    plain = make_catalogue(rng, 1000, 40, m, c, noise=(0.01, 0.1))
    cloned = make_catalogue(rng, 1000, 10, m, c, clones=True, noise=(0.01, 0.1))
    assert len(plain["e"]) == len(cloned["e"])
    independent = shear_bias(plain["e"], plain["g"], plain["weight"])
    grouped = shear_bias(cloned["e"], cloned["g"], cloned["weight"], groups=cloned["clone_set"])
    by_patch = shear_bias(cloned["e"], cloned["g"], cloned["weight"], groups=cloned["patch"])
    ungrouped = shear_bias(cloned["e"], cloned["g"], cloned["weight"])
    for name in ("m1", "m2", "c1", "c2"):
        err = name + "_err"
        assert getattr(grouped, err) < 0.3 * getattr(independent, err)
        assert getattr(by_patch, err) < 0.3 * getattr(independent, err)
        # Grouping changes the errors only: the estimate is identical.
        assert getattr(grouped, name) == pytest.approx(getattr(ungrouped, name), rel=1e-9,
                                                       abs=1e-15)
        # Without the clone labels the per-object residuals still carry the shape noise.
        assert getattr(ungrouped, err) > 0.7 * getattr(independent, err)


def test_groups_must_share_one_shear():
    rng = np.random.default_rng(0)
    cat = make_catalogue(rng, 50, 10)
    with pytest.raises(InvalidArgumentError, match="groups"):
        shear_bias(cat["e"], cat["g"], cat["weight"], groups=np.arange(len(cat["e"])) // 15)


def test_bad_inputs_name_the_argument():
    e = np.zeros((10, 2))
    g = np.random.default_rng(0).uniform(-0.02, 0.02, (10, 2))
    with pytest.raises(InvalidArgumentError, match="weight"):
        shear_bias(e, g, -np.ones(10))
    with pytest.raises(InvalidArgumentError, match="g:"):
        shear_bias(e, g[:5], np.ones(10))
    with pytest.raises(InvalidArgumentError, match="e:"):
        shear_bias(np.full((10, 2), np.nan), g, np.ones(10))
    with pytest.raises(InvalidArgumentError, match="at least 3"):
        shear_bias(e, g, np.r_[1.0, 1.0, np.zeros(8)])
    # Zero-weight rows (e.g. failed fits) may hold NaN; they are left out.
    e_nan = e.copy()
    e_nan[0] = np.nan
    w = np.ones(10)
    w[0] = 0
    assert shear_bias(e_nan, g, w).n_objects == 9


def test_bias_split_separates_measurement_from_selection():
    rng = np.random.default_rng(17)
    m, c = (0.02, -0.01), (5e-4, 2e-4)
    cat = make_catalogue(rng, 20000, 20, m, c, noise=(0.005, 0.02))
    # An ellipticity-dependent selection, as detection produces: drop most objects with
    # ε_s,1 > 0.3. It biases the selected sample whatever the measurement does.
    keep = (cat["e_sel"].real < 0.3) | (rng.uniform(size=len(cat["e"])) < 0.3)
    e, e_sel, g, w = (cat[k][keep] for k in ("e", "e_sel", "g", "weight"))

    split = bias_split(e, e_sel, g, w)
    direct = shear_bias(e, g, w)
    selection = shear_bias(e_sel, g, w)
    assert abs(split.selection.m1) > 5 * split.selection.m1_err  # a real selection bias
    for name in ("m1", "m2", "c1", "c2"):
        err = name + "_err"
        assert getattr(split.selection, name) == pytest.approx(getattr(selection, name))
        assert getattr(split.total, name) == pytest.approx(getattr(direct, name), rel=1e-9)
        assert getattr(split.total, err) == pytest.approx(
            np.hypot(getattr(split.measurement, err), getattr(split.selection, err)))
        assert getattr(split.measurement, err) < 0.2 * getattr(split.selection, err)
    # ε̂ - ε_sel = m ε_sel + c + n, whose mean on the selection is m(1 + m_sel) g + c + m c_sel.
    expected_m = np.array(m) * (1 + np.array([split.selection.m1, split.selection.m2]))
    expected_c = np.array(c) + np.array(m) * [split.selection.c1, split.selection.c2]
    assert np.all(np.abs(pulls(split.measurement, expected_m, expected_c)) < 4)


def test_binned_bias_follows_an_injected_trend():
    rng = np.random.default_rng(23)
    cat = make_catalogue(rng, 4000, 15, clones=True, noise=(0.01, 0.05))
    n_gal = len(cat["e"]) // 4
    magnitude = np.repeat(rng.uniform(19.5, 25.0, n_gal), 4)  # clones share their magnitude
    m_true = 0.2 * (magnitude - 22.25) / 2.25
    e = (1 + m_true) * cat["e_sel"] + (cat["e"] - cat["e_sel"])  # noise kept, m made to vary

    table = binned_shear_bias(e, cat["g"], cat["weight"], magnitude, groups=cat["clone_set"])
    assert len(table) == 12
    assert np.allclose(table["x_low"], MAGNITUDE_BINS[:-1])
    assert np.allclose(table["x_high"], MAGNITUDE_BINS[1:])
    in_range = (magnitude >= 20) & (magnitude <= 24.5)
    assert table["n_objects"].sum() == in_range.sum()
    assert np.all((table["x_mean"] > table["x_low"]) & (table["x_mean"] < table["x_high"]))
    m_bin = 0.2 * (table["x_mean"] - 22.25) / 2.25  # m is linear in x: its bin mean
    for k in (1, 2):
        pull = (table[f"m{k}"] - m_bin) / table[f"m{k}_err"]
        assert np.all(np.abs(pull) < 4)
        assert np.all(np.abs(table[f"c{k}"] / table[f"c{k}_err"]) < 4)
    assert np.all(np.diff(table["m"]) > 0)  # the trend is resolved bin to bin

    split = binned_shear_bias(e, cat["g"], cat["weight"], magnitude, e_sel=cat["e_sel"],
                              groups=cat["clone_set"])
    for name in ("m1", "c2_err", "m_meas", "m1_meas_err", "c_sel", "c2_sel_err"):
        assert name in split.colnames
    assert np.allclose(split["m1"], table["m1"])


def test_binned_bias_leaves_empty_bins_undefined():
    rng = np.random.default_rng(1)
    cat = make_catalogue(rng, 100, 10)
    x = rng.uniform(0, 1, len(cat["e"]))
    table = binned_shear_bias(cat["e"], cat["g"], cat["weight"], x, bins=[0, 1, 2])
    assert list(table["n_objects"]) == [len(x), 0]
    assert np.isfinite(table["m1"][0]) and np.isnan(table["m1"][1])
    with pytest.raises(InvalidArgumentError, match="bins"):
        binned_shear_bias(cat["e"], cat["g"], cat["weight"], x, bins=[1, 0])


def test_psf_leakage_recovers_an_injected_alpha():
    rng = np.random.default_rng(31)
    alpha, c0 = np.array([0.05, -0.03]), np.array([1e-4, -2e-4])
    e_psf = np.c_[rng.uniform(-0.01, 0.06, 9), rng.uniform(-0.02, 0.04, 9)]
    c, c_err = [], []
    for psf in e_psf:  # one simulation per PSF realisation, as in the paper
        cat = make_catalogue(rng, 1000, 10, c=c0 + alpha * psf, clones=True, noise=(0.01, 0.1))
        result = shear_bias(cat["e"], cat["g"], cat["weight"], groups=cat["clone_set"])
        c.append([result.c1, result.c2])
        c_err.append([result.c1_err, result.c2_err])
    leakage = psf_leakage(c, c_err, e_psf)
    assert leakage.n_patches == 9
    assert abs(leakage.alpha1 - alpha[0]) < 4 * leakage.alpha1_err
    assert abs(leakage.alpha2 - alpha[1]) < 4 * leakage.alpha2_err
    assert max(leakage.alpha1_err, leakage.alpha2_err) < 0.01
    assert abs(leakage.c0_1 - c0[0]) < 4 * leakage.c0_1_err

    exact = psf_leakage(c0 + alpha * e_psf, np.full((9, 2), 1e-4), e_psf)
    assert (exact.alpha1, exact.alpha2) == pytest.approx(tuple(alpha), rel=1e-10)
