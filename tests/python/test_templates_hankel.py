"""TemplateBank templates against an independent Hankel transform computed with SciPy.

The bank builds its tables by projecting each profile onto a line and integrating a cosine
transform by Gauss-Legendre quadrature. Here the reference is the textbook definition,

    T(kappa) = 2 pi int_0^R I(r) J0(kappa r) r dr / (2 pi int_0^R I(r) r dr),

integrated directly with ``scipy.integrate.quad`` and ``scipy.special.j0``: a different
formula, a different quadrature and a different Bessel implementation, so agreement is
evidence that both are right rather than that both share a mistake.

Accuracy measured against this reference (and asserted below with a margin):

* the paper's disc (cut at 4.5 r_e), interpolated ``value``: 4.9e-11 (worst in the first
  table interval, kappa = 0.025); direct ``exact``: 1.3e-15;
* the "long_disc" preset's disc (cut at 8 r_e): 2.9e-10 (value, same interval), 2.2e-15 (exact);
* default bulge (n = 1, r_h = 0.15): 3.5e-15 (value), 1.4e-15 (exact);
* n = 4 bulge with r_h = 0.5 (cusp at r = 0): 7.6e-13 for both.

All are far below the ~1e-9 the C++ documents for the interpolation.
"""

import numpy as np
import pytest
from scipy import integrate, special

import lensmc

#: Table spacing of the default bank; interpolation errors peak mid-interval.
KAPPA_STEP = 0.05

#: kappa = k r_e at which the templates are checked. The first 100 interval midpoints cover
#: the smooth core (where the interpolant's error is largest); 40 points spread up to the
#: default kappa_max = 300 cover the ringing caused by the truncation (the disc template
#: changes sign 10 times among them), at offsets from the table nodes.
KAPPAS = np.concatenate([
    [0.0],
    (np.arange(100) + 0.5) * KAPPA_STEP,
    np.geomspace(5.0, 299.0, 40) + 0.0123,
])


def sersic_profile(b, scale, n):
    """Return the circular profile I(r) = exp(-b (r / scale)^(1/n))."""
    return lambda r: np.exp(-b * (r / scale) ** (1.0 / n))


def hankel_transform(profile, radius, kappa):
    """Return 2 pi int_0^radius I(r) J0(kappa r) r dr by adaptive quadrature.

    The range is split into pieces no longer than half a period of J0 (pi / kappa), so that
    each piece holds at most one sign change of the integrand and QUADPACK's Gauss-Kronrod
    rule converges to rounding; at least 8 pieces keep the smooth, steep centre of the
    profiles (and the r^(1/n) cusp of an n > 1 Sersic, which QAGS extrapolates away at the
    endpoint r = 0) well resolved.
    """
    pieces = max(8, int(np.ceil(kappa * radius / np.pi)))
    edges = np.linspace(0.0, radius, pieces + 1)

    def integrand(r):
        return profile(r) * special.j0(kappa * r) * r

    total = 0.0
    for low, high in zip(edges[:-1], edges[1:]):
        value, _ = integrate.quad(integrand, low, high, epsabs=1e-15, epsrel=1e-13, limit=200)
        total += value
    return 2.0 * np.pi * total


def reference_templates(profile, radius, kappas):
    """Unit-flux templates of the profile truncated at `radius`, at each kappa."""
    flux = hankel_transform(profile, radius, 0.0)
    return np.array([hankel_transform(profile, radius, k) for k in kappas]) / flux


@pytest.fixture(scope="module")
def paper_bank():
    """The paper's model (disc cut at 4.5 r_e, n = 1 bulge of 0.15 r_e cut at 4.5 r_h)."""
    return lensmc.TemplateBank.preset("paper")


@pytest.fixture(scope="module")
def long_disc_bank():
    """The "long_disc" preset: the paper's model with the disc cut at 8 r_e."""
    return lensmc.TemplateBank.preset("long_disc")


@pytest.fixture(scope="module")
def cuspy_bank():
    """A de Vaucouleurs bulge (n = 4) half the disc's size: a cusp at r = 0."""
    return lensmc.TemplateBank(bulge_sersic_index=4.0, bulge_size_ratio=0.5)


# Profiles in units of the disc scale length r_e, as DESIGN.md section 2 defines them:
# disc exp(-r) cut at 4.5; bulge exp(-b (r / r_h)^(1/n)), b = 2n - 0.331, cut at 4.5 r_h.
CASES = {
    # name: (bank fixture, component, profile, truncation radius, value tol, exact tol)
    "disc": ("paper_bank", "disc", sersic_profile(1.0, 1.0, 1.0), 4.5, 2e-10, 1e-13),
    # The disc cut at 8 r_e: its transform rings more finely (period ~2 pi / 8).
    "disc_long": ("long_disc_bank", "disc", sersic_profile(1.0, 1.0, 1.0), 8.0, 1e-9, 1e-13),
    "bulge": ("paper_bank", "bulge", sersic_profile(2.0 - 0.331, 0.15, 1.0), 4.5 * 0.15,
              1e-13, 1e-13),
    "bulge_n4": ("cuspy_bank", "bulge", sersic_profile(8.0 - 0.331, 0.5, 4.0), 4.5 * 0.5,
                 3e-12, 3e-12),
}


@pytest.mark.parametrize("case", list(CASES))
def test_templates_match_scipy_hankel_transform(case, request):
    """Interpolated and direct templates agree with the SciPy Hankel transform."""
    bank_name, component, profile, radius, value_tol, exact_tol = CASES[case]
    bank = request.getfixturevalue(bank_name)
    reference = reference_templates(profile, radius, KAPPAS)

    interpolated = bank.value(component, KAPPAS)
    assert np.max(np.abs(interpolated - reference)) < value_tol

    direct = np.array([bank.exact(component, k) for k in KAPPAS])
    assert np.max(np.abs(direct - reference)) < exact_tol


@pytest.mark.parametrize("case", list(CASES))
def test_truncated_flux_fraction(case, request):
    """The flux kept by the truncation, against quad over [0, R] and the closed-form total.

    The untruncated Sersic flux is 2 pi n s^2 Gamma(2n) / b^(2n) for scale s.
    """
    bank_name, component, profile, radius, _, _ = CASES[case]
    bank = request.getfixturevalue(bank_name)
    config = bank.config
    if component == "disc":
        b, scale, n = 1.0, 1.0, 1.0
    else:
        b, scale, n = config.bulge_sersic_b, config.bulge_size_ratio, config.bulge_sersic_index
    untruncated = 2.0 * np.pi * n * scale**2 * special.gamma(2.0 * n) / b ** (2.0 * n)
    kept = hankel_transform(profile, radius, 0.0) / untruncated
    assert bank.truncated_flux_fraction(component) == pytest.approx(kept, rel=1e-12)
