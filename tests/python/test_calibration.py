"""Calibration: shear-bias regression (paper App. E), bias split, binned bias, PSF leakage,
catalogue matching, star/galaxy metrics, and the plots.

The bias tests draw synthetic catalogues with a known m and c, a realistic intrinsic
ellipticity distribution sheared by the exact ε transformation, per-object measurement
noise of varying size and the paper's shear weights, so the estimator is checked against
the truth it was given, and its error bars against the scatter over many realisations.
"""

import numpy as np
import pytest

from lensmc.calibration import (
    MAGNITUDE_BINS,
    bias_split,
    binned_shear_bias,
    fit_line,
    match_catalogues,
    psf_leakage,
    roc_curve,
    shear_bias,
    sheared_ellipticity,
    star_galaxy_metrics,
)
from lensmc.errors import InvalidArgumentError

G_AMPLITUDE = 0.02  # the paper's |g| per patch
SIGMA_E = 0.3  # shape noise assumed in the shear weight


def intrinsic_ellipticities(rng, n, sigma=0.25, e_max=0.9):
    """Complex ε with Gaussian components of width `sigma`, redrawn above `e_max`."""
    e = rng.normal(0, sigma, n) + 1j * rng.normal(0, sigma, n)
    bad = np.abs(e) >= e_max
    while np.any(bad):
        e[bad] = rng.normal(0, sigma, bad.sum()) + 1j * rng.normal(0, sigma, bad.sum())
        bad = np.abs(e) >= e_max
    return e


def make_catalogue(rng, n_patches, n_per_patch, m=(0.0, 0.0), c=(0.0, 0.0), clones=False,
                   noise=(0.02, 0.3)):
    """A synthetic measured catalogue with known bias.

    Each patch has one shear of amplitude 0.02 and random angle. With `clones`, every
    galaxy appears 4 times with its position angle rotated by 0, 45, 90, 135 degrees
    (ε multiplied by i^k), sharing the shear: the paper's shape-noise cancellation.
    ε̂ = (1 + m) ε_s + c + n, with n Gaussian of a per-object σ log-uniform in `noise`,
    and the weight is the paper's 1 / (σ² + σ_ε²).
    """
    g_patch = G_AMPLITUDE * np.exp(1j * rng.uniform(0, 2 * np.pi, n_patches))
    e_int = intrinsic_ellipticities(rng, n_patches * n_per_patch)
    patch = np.repeat(np.arange(n_patches), n_per_patch)
    clone_set = np.arange(len(e_int))
    if clones:
        e_int = (e_int[:, None] * 1j ** np.arange(4)).ravel()
        patch, clone_set = np.repeat(patch, 4), np.repeat(clone_set, 4)
    g = g_patch[patch]
    e_sel = sheared_ellipticity(e_int, g)
    sigma = np.exp(rng.uniform(np.log(noise[0]), np.log(noise[1]), len(g)))
    e = ((1 + m[0]) * e_sel.real + c[0] + sigma * rng.normal(size=len(g))
         + 1j * ((1 + m[1]) * e_sel.imag + c[1] + sigma * rng.normal(size=len(g))))
    return dict(e=e, g=g, e_sel=e_sel, weight=1 / (sigma**2 + SIGMA_E**2), clone_set=clone_set,
                patch=patch)


def pulls(result, m, c):
    return np.array([(result.m1 - m[0]) / result.m1_err, (result.m2 - m[1]) / result.m2_err,
                     (result.c1 - c[0]) / result.c1_err, (result.c2 - c[1]) / result.c2_err])


# --- the App. E estimator ------------------------------------------------------------------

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


# --- measurement versus selection ----------------------------------------------------------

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


# --- binned bias ----------------------------------------------------------------------------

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


# --- PSF leakage ----------------------------------------------------------------------------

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


# --- matching -------------------------------------------------------------------------------

def true_positions(rng, n):
    """Positions on a 5" grid with 1" random offsets: no two closer than 3", one field
    straddling RA = 0 so the wrap-around is exercised."""
    side = int(np.ceil(np.sqrt(n)))
    iy, ix = np.divmod(np.arange(n), side)
    dec = -30.0 + (iy * 5.0 + rng.uniform(-1, 1, n)) / 3600
    ra = (-0.01 + (ix * 5.0 + rng.uniform(-1, 1, n)) / 3600 / np.cos(np.radians(dec))) % 360
    return ra, dec


def offset(ra, dec, distance_arcsec, angle):
    dec_new = dec + distance_arcsec * np.sin(angle) / 3600
    ra_new = ra + distance_arcsec * np.cos(angle) / 3600 / np.cos(np.radians(dec))
    return ra_new % 360, dec_new


def test_matching_recovers_a_shuffled_jittered_catalogue():
    rng = np.random.default_rng(41)
    ra_t, dec_t = true_positions(rng, 2000)
    order = rng.permutation(2000)
    jitter = rng.uniform(0, 0.25, 2000)
    ra, dec = offset(ra_t[order], dec_t[order], jitter, rng.uniform(0, 2 * np.pi, 2000))
    # Spurious detections 1" from a true object (a far-off false positive).
    far_ra, far_dec = offset(ra_t[:50], dec_t[:50], 1.0, rng.uniform(0, 2 * np.pi, 50))
    ra, dec = np.r_[ra, far_ra], np.r_[dec, far_dec]

    match = match_catalogues(ra, dec, ra_t, dec_t)
    assert np.array_equal(match.index[:2000], order)
    assert np.allclose(match.separation[:2000], jitter, atol=1e-4)
    assert np.all(match.index[2000:] == -1) and np.all(np.isnan(match.separation[2000:]))
    assert match.matched.sum() == 2000
    assert np.array_equal(match.true_index, order)
    assert np.array_equal(match.measured_index, np.arange(2000))


def test_matching_is_one_to_one_and_nearest_first():
    ra_t, dec_t = np.array([10.0, 10.0]), np.array([0.0, 0.5 / 3600])  # 0.5" apart
    # Detections at 0.19", 0.05" and 0.22" from the first true object; the last is also
    # 0.28" from the second, the first 0.31" from it (out of reach).
    ra = np.array([10.0, 10.0, 10.0])
    dec = np.array([0.19, 0.05, 0.22]) / 3600
    match = match_catalogues(ra, dec, ra_t, dec_t)
    # The 0.05" detection takes object 0, so the 0.19" one is left unmatched and the 0.22"
    # one falls back to its second-nearest candidate.
    assert list(match.index) == [-1, 0, 1]
    assert match.separation[1] == pytest.approx(0.05, abs=1e-6)
    assert match.separation[2] == pytest.approx(0.28, abs=1e-6)
    assert len(set(match.true_index)) == len(match.true_index)
    with pytest.raises(InvalidArgumentError, match="dec"):
        match_catalogues(ra, np.r_[dec[:2], 91.0], ra_t, dec_t)


# --- star/galaxy separation -----------------------------------------------------------------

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


# --- plots ----------------------------------------------------------------------------------

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def assert_png(path):
    assert path.stat().st_size > 5000  # an empty canvas is ~2 kB
    assert path.read_bytes()[:8] == PNG_SIGNATURE


@pytest.fixture(scope="module")
def catalogue():
    rng = np.random.default_rng(99)
    cat = make_catalogue(rng, 600, 10, m=(-4e-3, -3e-3), c=(-2e-4, 1e-5), clones=True,
                         noise=(0.005, 0.05))
    cat["magnitude"] = np.repeat(rng.uniform(20, 24.5, len(cat["e"]) // 4), 4)
    return cat


def test_plot_mc_plane(tmp_path, catalogue):
    from matplotlib.figure import Figure

    from lensmc import plots

    split = bias_split(catalogue["e"], catalogue["e_sel"], catalogue["g"], catalogue["weight"],
                       groups=catalogue["clone_set"])
    path = tmp_path / "mc.png"
    figure = plots.plot_mc_plane({"measurement": split.measurement, "selection": split.selection},
                                 path)
    assert isinstance(figure, Figure)
    assert_png(path)


def test_plot_bias_binned(tmp_path, catalogue):
    from lensmc import plots

    table = binned_shear_bias(catalogue["e"], catalogue["g"], catalogue["weight"],
                              catalogue["magnitude"], e_sel=catalogue["e_sel"],
                              groups=catalogue["clone_set"])
    for part in ("", "_meas"):
        path = tmp_path / f"binned{part}.png"
        plots.plot_bias_binned(table, path, part=part)
        assert_png(path)
    with pytest.raises(InvalidArgumentError, match="part"):
        plots.plot_bias_binned(table, tmp_path / "x.png", part="meas")


def test_plot_residuals(tmp_path):
    from lensmc import plots

    rng = np.random.default_rng(4)
    y, x = np.mgrid[:48, :48] - 23.5
    model = np.stack([100 * np.exp(-(x**2 + (y * s) ** 2) / 20) for s in (1.0, 1.5)])
    weight = np.ones_like(model)
    weight[1, :5] = 0  # a masked strip
    data = model + rng.normal(size=model.shape)
    path = tmp_path / "residuals.png"
    plots.plot_residuals(data, model, weight, path, titles=["one", "two"])
    assert_png(path)


def test_plot_chi2_histogram(tmp_path):
    from lensmc import plots

    rng = np.random.default_rng(6)
    dof = 2000
    chi2_nu = np.r_[rng.chisquare(dof, 5000) / dof, 3.0, np.nan]
    path = tmp_path / "chi2.png"
    plots.plot_chi2_histogram(chi2_nu, path, dof=dof)
    assert_png(path)


def test_plot_ellipticity_scatter(tmp_path, catalogue):
    from lensmc import plots

    path = tmp_path / "scatter.png"
    plots.plot_ellipticity_scatter(catalogue["e_sel"], catalogue["e"], path,
                                   weight=catalogue["weight"])
    assert_png(path)
