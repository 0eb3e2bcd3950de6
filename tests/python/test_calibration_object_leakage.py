"""PSF leakage per galaxy with rotated clones (:func:`lensmc.calibration.object_psf_leakage`):
a synthetic catalogue with a known α, m and c, galaxy model biases that the clones cancel,
and errors that match the injected noise."""

import numpy as np
import pytest

from lensmc import InvalidArgumentError
from lensmc.calibration import field_psf_leakage, object_psf_leakage
from lensmc.simulation import rotate_ellipticity, shear_ellipticity

NOISE = 2e-4  # per object, per component


def clone_catalogue(alpha, m=(0.01, -0.02), c=(3e-4, -2e-4), n_galaxies=800, n_patches=8,
                    seed=3, psf_shear=0.0):
    """Rows of 4 rotated clones per galaxy; each patch its own shear (plus `psf_shear` times
    the galaxy's PSF ellipticity, to make shear and PSF correlate)."""
    rng = np.random.default_rng(seed)
    g = rng.normal(0, 0.03, (n_patches, 2)) @ np.array([1.0, 1j])
    patch = np.arange(n_galaxies) % n_patches
    u, v = rng.uniform(-1, 1, (2, n_galaxies))
    e_psf = 0.03 * (u * u - v * v) + 0.05j * u * v
    e_int = rng.normal(0, 0.25, n_galaxies) + 1j * rng.normal(0, 0.25, n_galaxies)
    shear = g[patch] + psf_shear * e_psf
    rows = []
    for clone in range(4):
        e_rot = rotate_ellipticity(e_int, clone, 4)
        e_true = shear_ellipticity(e_rot, shear)
        # A per-galaxy model bias that is odd in the intrinsic shape (and its cross term with
        # the PSF): large per object, cancelled by the clone average.
        bias = 0.02 * e_rot + 0.5 * e_rot ** 2 * np.conj(e_psf) + 0.01 * np.conj(e_rot)
        e = (e_true + m[0] * shear.real + 1j * m[1] * shear.imag
             + alpha[0] * e_psf.real + 1j * alpha[1] * e_psf.imag + c[0] + 1j * c[1] + bias
             + NOISE * (rng.normal(size=n_galaxies) + 1j * rng.normal(size=n_galaxies)))
        rows.append((e, e_true, e_psf, shear,
                     patch * 10000 + np.arange(n_galaxies), u, v))
    return [np.concatenate(parts) for parts in zip(*rows)]


@pytest.mark.parametrize("alpha", [(0.0, 0.0), (0.003, -0.002)])
def test_known_alpha_m_and_c_are_recovered_with_honest_errors(alpha):
    e, e_true, e_psf, g, groups, u, v = clone_catalogue(alpha)
    leak = object_psf_leakage(e, e_true, e_psf, np.ones(len(e)), groups, g, bootstrap=300)
    assert leak.n_sets == 800 and leak.n_objects == 3200
    for i, (got, err, boot, want, lever) in enumerate((
            (leak.alpha1, leak.alpha1_err, leak.alpha1_err_bootstrap, alpha[0], leak.lever1),
            (leak.alpha2, leak.alpha2_err, leak.alpha2_err_bootstrap, alpha[1], leak.lever2))):
        # The clone average leaves NOISE / 2 per set; α's error is that over the lever arm.
        expected = NOISE / 2 / (lever * np.sqrt(800))
        assert 0.8 < err / expected < 1.25, (i, err, expected)
        assert 0.7 < boot / expected < 1.4, (i, boot, expected)
        assert abs(got - want) < 4 * err, (i, got, want, err)
        assert err < 5e-4  # the design reaches below the 1e-3 goal here
    assert abs(leak.scatter1 - NOISE / 2) < 0.15 * NOISE / 2
    assert abs(leak.m1 - 0.01) < 4 * leak.m1_err and abs(leak.m2 + 0.02) < 4 * leak.m2_err
    assert abs(leak.c1 - 3e-4) < 4 * leak.c1_err and abs(leak.c2 + 2e-4) < 4 * leak.c2_err


def test_without_clone_sets_the_model_bias_stays_and_the_error_says_so():
    alpha = (0.003, -0.002)
    e, e_true, e_psf, g, groups, u, v = clone_catalogue(alpha)
    with_sets = object_psf_leakage(e, e_true, e_psf, np.ones(len(e)), groups, g, bootstrap=0)
    single = object_psf_leakage(e, e_true, e_psf, np.ones(len(e)), None, g, bootstrap=0)
    # Per object the odd terms (~0.01) dominate: 20x larger errors, still honest.
    assert single.alpha1_err > 20 * with_sets.alpha1_err
    assert abs(single.alpha1 - alpha[0]) < 4 * single.alpha1_err
    assert np.isnan(with_sets.alpha1_err_bootstrap)
    # The cell estimator on the same rows, for comparison: far larger errors.
    cells, _ = field_psf_leakage(e, e_true, e_psf, np.ones(len(e)), (u + 1) * 500,
                                 (v + 1) * 500, (1000, 1000), cells=4)
    assert cells.alpha1_err > 2 * with_sets.alpha1_err


def test_shear_left_in_the_residual_biases_alpha_when_it_correlates_with_the_psf():
    # Patches whose shear follows their PSF: m g then looks like leakage unless fitted.
    e, e_true, e_psf, g, groups, u, v = clone_catalogue((0.0, 0.0), m=(0.05, 0.05),
                                                        psf_shear=0.5)
    joint = object_psf_leakage(e, e_true, e_psf, np.ones(len(e)), groups, g, bootstrap=0)
    blind = object_psf_leakage(e, e_true, e_psf, np.ones(len(e)), groups, None, bootstrap=0)
    assert abs(joint.alpha1) < 4 * joint.alpha1_err
    assert abs(blind.alpha1 - 0.025) < 4 * blind.alpha1_err  # m x 0.5 shows up as α
    assert np.isnan(blind.m1)


def test_clipping_removes_catastrophic_sets_and_says_how_many():
    alpha = (0.003, -0.002)
    e, e_true, e_psf, g, groups, u, v = clone_catalogue(alpha)
    e = e.copy()
    bad = np.isin(groups % 10000, [11, 222, 333])
    e[bad] += 0.02 - 0.01j  # three galaxies whose every clone fails by 0.02
    plain = object_psf_leakage(e, e_true, e_psf, np.ones(len(e)), groups, g, bootstrap=0)
    clipped = object_psf_leakage(e, e_true, e_psf, np.ones(len(e)), groups, g, bootstrap=0,
                                 clip=5.0)
    assert plain.n_clipped == 0 and clipped.n_clipped == 3 and clipped.n_sets == 797
    assert plain.alpha1_err > 5 * clipped.alpha1_err
    assert abs(clipped.alpha1 - alpha[0]) < 4 * clipped.alpha1_err
    assert abs(clipped.scatter1 - NOISE / 2) < 0.15 * NOISE / 2
    with pytest.raises(InvalidArgumentError, match="clip"):
        object_psf_leakage(e, e_true, e_psf, np.ones(len(e)), groups, g, clip=0.0)


def test_incomplete_sets_and_bad_input():
    e, e_true, e_psf, g, groups, u, v = clone_catalogue((0.003, -0.002))
    w = np.ones(len(e))
    w[:5] = 0.0  # one clone of 5 galaxies lost: those sets are left out
    e = e.copy()
    e[:5] = np.nan
    leak = object_psf_leakage(e, e_true, e_psf, w, groups, g, bootstrap=0)
    assert leak.n_sets == 795 and leak.n_objects == 3180
    with pytest.raises(InvalidArgumentError, match="finite"):
        object_psf_leakage(e, e_true, e_psf, np.ones(len(e)), groups, g)
    with pytest.raises(InvalidArgumentError, match="groups"):
        object_psf_leakage(e, e_true, e_psf, w, groups[:10], g)
    with pytest.raises(InvalidArgumentError, match="bootstrap"):
        object_psf_leakage(e, e_true, e_psf, w, groups, g, bootstrap=-1)
    with pytest.raises(InvalidArgumentError, match="e_psf"):
        object_psf_leakage(e, e_true, np.zeros(len(e), complex), w, groups, g)
    with pytest.raises(InvalidArgumentError, match="clone sets"):
        object_psf_leakage(e[5:9], e_true[5:9], e_psf[5:9], w[5:9], None, g[5:9])


def test_same_input_and_seed_give_the_same_bootstrap():
    e, e_true, e_psf, g, groups, u, v = clone_catalogue((0.003, -0.002), n_galaxies=200)
    a = object_psf_leakage(e, e_true, e_psf, np.ones(len(e)), groups, g, bootstrap=50, seed=4)
    b = object_psf_leakage(e, e_true, e_psf, np.ones(len(e)), groups, g, bootstrap=50, seed=4)
    assert a == b
