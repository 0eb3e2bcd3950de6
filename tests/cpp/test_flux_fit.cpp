// solve_fluxes: the non-negative two-component flux fit (paper, App. B) against references
// computed independently here from the component images themselves:
//  - an analytic enumeration of the KKT cases (interior, disc only, bulge only, empty) in
//    long double, choosing the best feasible candidate by its explicit χ²;
//  - projected coordinate descent, an iterative NNLS that knows nothing about the cases;
//  - the χ² of the returned fluxes, summed pixel by pixel over the images.
// Edge cases: one flux truly zero (pure disc / pure bulge data), negative or zero
// correlations (empty model), identical and nearly identical components, zero component
// images, and a huge dynamic range in fluxes and in the overall scale of the weights.
#include <gtest/gtest.h>
#include <lensmc/flux_fit.hpp>
#include <lensmc/rng.hpp>

#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

using lensmc::FluxNormalEquations;
using lensmc::FluxSolution;
using lensmc::Rng;
using lensmc::solve_fluxes;

namespace {

using Image = std::vector<double>;

/// Component images, data and weights of one flux-fit problem.
struct Problem {
  Image disc, bulge, data, weight;
};

/// The normal equations of a problem, accumulated in long double.
FluxNormalEquations normal_equations(const Problem& p) {
  long double rd = 0, rb = 0, fdd = 0, fdb = 0, fbb = 0, c0 = 0;
  for (std::size_t i = 0; i < p.data.size(); ++i) {
    const long double w = p.weight[i], d = p.data[i], a = p.disc[i], b = p.bulge[i];
    rd += w * d * a;
    rb += w * d * b;
    fdd += w * a * a;
    fdb += w * a * b;
    fbb += w * b * b;
    c0 += w * d * d;
  }
  FluxNormalEquations eq;
  eq.rho[0] = static_cast<double>(rd);
  eq.rho[1] = static_cast<double>(rb);
  eq.fisher[0][0] = static_cast<double>(fdd);
  eq.fisher[0][1] = eq.fisher[1][0] = static_cast<double>(fdb);
  eq.fisher[1][1] = static_cast<double>(fbb);
  eq.data_chi2 = static_cast<double>(c0);
  return eq;
}

/// χ² of the model φ_d I_d + φ_b I_b, pixel by pixel.
long double chi2(const Problem& p, double phi_d, double phi_b) {
  long double s = 0;
  for (std::size_t i = 0; i < p.data.size(); ++i) {
    const long double r = static_cast<long double>(p.data[i]) - phi_d * (long double)p.disc[i] -
                          phi_b * (long double)p.bulge[i];
    s += p.weight[i] * r * r;
  }
  return s;
}

/// ln L gain over the empty model of fluxes φ under the normal equations:
/// Q(φ) = ρᵀφ - ½ φᵀ F φ (= ½ (χ²₀ - χ²(φ))).
long double objective(const FluxNormalEquations& eq, long double pd, long double pb) {
  return eq.rho[0] * pd + eq.rho[1] * pb -
         0.5L * (eq.fisher[0][0] * pd * pd + 2.0L * eq.fisher[0][1] * pd * pb +
                 eq.fisher[1][1] * pb * pb);
}

struct Reference {
  long double flux[2] = {0, 0};
  long double gain = 0;
};

/// Enumerate the KKT cases of max Q(φ) s.t. φ ≥ 0 and keep the best feasible candidate.
Reference enumerate(const FluxNormalEquations& eq) {
  const long double fdd = eq.fisher[0][0], fdb = eq.fisher[0][1], fbb = eq.fisher[1][1];
  const long double rd = eq.rho[0], rb = eq.rho[1];
  Reference best;  // empty model, Q = 0
  auto consider = [&](long double pd, long double pb) {
    if (!(pd >= 0 && pb >= 0)) return;
    const long double q = objective(eq, pd, pb);
    if (q > best.gain) best = Reference{{pd, pb}, q};
  };
  if (fdd > 0) consider(std::max(0.0L, rd / fdd), 0);
  if (fbb > 0) consider(0, std::max(0.0L, rb / fbb));
  const long double det = fdd * fbb - fdb * fdb;
  if (det > 0) consider((fbb * rd - fdb * rb) / det, (fdd * rb - fdb * rd) / det);
  return best;
}

/// Projected (Gauss–Seidel) coordinate descent on the same problem: converges to the NNLS
/// optimum for any positive-definite F without distinguishing cases.
Reference coordinate_descent(const FluxNormalEquations& eq) {
  const long double fdd = eq.fisher[0][0], fdb = eq.fisher[0][1], fbb = eq.fisher[1][1];
  long double pd = 0, pb = 0;
  for (int it = 0; it < 200000; ++it) {
    const long double od = pd, ob = pb;
    if (fdd > 0) pd = std::max(0.0L, (eq.rho[0] - fdb * pb) / fdd);
    if (fbb > 0) pb = std::max(0.0L, (eq.rho[1] - fdb * pd) / fbb);
    if (pd == od && pb == ob) break;
  }
  return Reference{{pd, pb}, objective(eq, pd, pb)};
}

/// A smooth positive "galaxy-like" blob on an n × n grid, plus optional noise.
Image blob(int n, double cx, double cy, double sx, double sy, double rho, Rng& rng,
           double noise = 0.0) {
  Image im(static_cast<std::size_t>(n) * n);
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < n; ++j) {
      const double x = (j - cx) / sx, y = (i - cy) / sy;
      im[i * n + j] =
          std::exp(-0.5 * (x * x + y * y - 2 * rho * x * y) / (1 - rho * rho)) + noise * rng.normal();
    }
  return im;
}

/// A random problem: two blobs of random shapes, data = a disc + b bulge + noise with a, b of
/// either sign (so every KKT case occurs), random weights with some zeros.
Problem random_problem(Rng& rng, int n = 12) {
  Problem p;
  auto u = [&](double lo, double hi) { return lo + (hi - lo) * rng.uniform(); };
  const double c = 0.5 * (n - 1);
  p.disc = blob(n, c + u(-1, 1), c + u(-1, 1), u(1.5, 4), u(1.5, 4), u(-0.5, 0.5), rng);
  p.bulge = blob(n, c + u(-1, 1), c + u(-1, 1), u(0.5, 3), u(0.5, 3), u(-0.5, 0.5), rng);
  const double a = u(-1, 4), b = u(-1, 4), sigma = std::pow(10.0, u(-3, 0));
  p.data.resize(p.disc.size());
  p.weight.resize(p.disc.size());
  for (std::size_t i = 0; i < p.data.size(); ++i) {
    p.data[i] = a * p.disc[i] + b * p.bulge[i] + sigma * rng.normal();
    p.weight[i] = rng.uniform() < 0.1 ? 0.0 : u(0.5, 2.0) / (sigma * sigma);
  }
  return p;
}

/// The checks every solution must pass against the independent references.
void expect_optimal(const Problem& p, const FluxNormalEquations& eq, const FluxSolution& s,
                    const char* what) {
  SCOPED_TRACE(what);
  const Reference e = enumerate(eq);
  const Reference cd = coordinate_descent(eq);
  ASSERT_TRUE(std::isfinite(s.flux[0]) && std::isfinite(s.flux[1]) && std::isfinite(s.gain));
  EXPECT_GE(s.flux[0], 0.0);
  EXPECT_GE(s.flux[1], 0.0);
  // Condition number of F (for the 2 × 2 case, fdd fbb / det ≥ 1, up to a factor 4).
  const long double det = (long double)eq.fisher[0][0] * eq.fisher[1][1] -
                          (long double)eq.fisher[0][1] * eq.fisher[0][1];
  const long double cond = det > 0 ? eq.fisher[0][0] * (long double)eq.fisher[1][1] / det : 1e300L;
  // The two references agree with each other (sanity of the test itself). Coordinate
  // descent contracts by 1 - 1/cond per sweep, so it is only a usable reference when F is
  // reasonably conditioned.
  const long double scale = std::max<long double>(e.gain, 1e-300L);
  if (cond < 1e4L) EXPECT_LE(std::abs(e.gain - cd.gain) / scale, 1e-9) << "references disagree";
  // The reported gain is the optimum ...
  EXPECT_LE(std::abs(s.gain - e.gain) / scale, 1e-10)
      << "gain " << s.gain << " reference " << static_cast<double>(e.gain);
  // ... and is what the returned fluxes actually achieve, by the explicit χ² of the images.
  const long double achieved = 0.5L * (chi2(p, 0, 0) - chi2(p, s.flux[0], s.flux[1]));
  EXPECT_LE(std::abs(achieved - e.gain) / std::max<long double>(scale, 1e-12L * chi2(p, 0, 0)),
            1e-8)
      << "achieved " << static_cast<double>(achieved) << " optimum " << static_cast<double>(e.gain);
  // Strong convexity: Q(φ*) - Q(φ) ≥ ½ ΔφᵀFΔφ, so the fluxes are close in the Fisher norm
  // (i.e. in units of their own errors).
  const long double dd = s.flux[0] - e.flux[0], db = s.flux[1] - e.flux[1];
  const long double fnorm = eq.fisher[0][0] * dd * dd + 2.0L * eq.fisher[0][1] * dd * db +
                            eq.fisher[1][1] * db * db;
  EXPECT_LE(fnorm, 1e-9L * std::max<long double>(1.0L, e.gain))
      << "fluxes (" << s.flux[0] << ", " << s.flux[1] << ") reference ("
      << static_cast<double>(e.flux[0]) << ", " << static_cast<double>(e.flux[1]) << ")";
  // The active set matches the non-zero fluxes.
  const int active = (s.flux[0] > 0 ? 1 : 0) | (s.flux[1] > 0 ? 2 : 0);
  EXPECT_EQ(s.active, active);
  // KKT: zero gradient along active fluxes; a non-positive one along the inactive ones.
  const double gd = eq.rho[0] - eq.fisher[0][0] * s.flux[0] - eq.fisher[0][1] * s.flux[1];
  const double gb = eq.rho[1] - eq.fisher[0][1] * s.flux[0] - eq.fisher[1][1] * s.flux[1];
  // Cramer's rule leaves a residual of ~ε cond |ρ| (harmless to the gain, see above).
  const double gscale = static_cast<double>(std::max(1e-8L, 1e-14L * cond)) * (std::abs(eq.rho[0]) + std::abs(eq.rho[1]) +
                                std::sqrt(eq.fisher[0][0] * std::max(e.gain, 1e-300L)) +
                                std::sqrt(eq.fisher[1][1] * std::max(e.gain, 1e-300L)));
  if (s.flux[0] > 0) {
    EXPECT_LE(std::abs(gd), gscale);
  } else {
    EXPECT_LE(gd, gscale);
  }
  if (s.flux[1] > 0) {
    EXPECT_LE(std::abs(gb), gscale);
  } else {
    EXPECT_LE(gb, gscale);
  }
}

}  // namespace

TEST(FluxFit, RandomProblemsMatchEnumerationAndCoordinateDescent) {
  Rng rng(20240611);
  int cases[4] = {0, 0, 0, 0};  // how often each active set was the answer
  for (int trial = 0; trial < 2000; ++trial) {
    const Problem p = random_problem(rng);
    const FluxNormalEquations eq = normal_equations(p);
    const FluxSolution s = solve_fluxes(eq);
    expect_optimal(p, eq, s, "random problem");
    ++cases[s.active];
    if (HasFailure()) {
      ADD_FAILURE() << "first failing trial " << trial;
      break;
    }
  }
  // The generator must actually exercise every branch.
  for (int a = 0; a < 4; ++a) EXPECT_GT(cases[a], 20) << "active set " << a << " rarely seen";
}

TEST(FluxFit, StronglyCorrelatedComponents) {
  // Bulge = disc + a small different image: correlation coefficients 0.9 … 1 - 1e-8, where
  // the interior solution is ill-conditioned and often infeasible.
  Rng rng(7);
  for (int trial = 0; trial < 500; ++trial) {
    Problem p = random_problem(rng);
    const double mix = std::pow(10.0, -4.0 * rng.uniform());
    for (std::size_t i = 0; i < p.bulge.size(); ++i) p.bulge[i] = p.disc[i] + mix * p.bulge[i];
    const FluxNormalEquations eq = normal_equations(p);
    expect_optimal(p, eq, solve_fluxes(eq), "strongly correlated");
    if (HasFailure()) {
      ADD_FAILURE() << "first failing trial " << trial << " mix " << mix;
      break;
    }
  }
}

TEST(FluxFit, PureDiscOrPureBulgeCollapsesToOneComponent) {
  Rng rng(11);
  for (int trial = 0; trial < 200; ++trial) {
    Problem p = random_problem(rng);
    const double amplitude = std::pow(10.0, 4.0 * rng.uniform() - 1.0);
    for (int which = 0; which < 2; ++which) {
      const Image& own = which == 0 ? p.disc : p.bulge;
      const Image& other = which == 0 ? p.bulge : p.disc;
      // Noiseless data made of one component only: its flux is the amplitude, the other's
      // is zero up to rounding, and the gain is the whole χ²₀ / 2.
      Problem q = p;
      for (std::size_t i = 0; i < q.data.size(); ++i) q.data[i] = amplitude * own[i];
      FluxNormalEquations eq = normal_equations(q);
      FluxSolution s = solve_fluxes(eq);
      EXPECT_NEAR(s.flux[which], amplitude, 1e-9 * amplitude);
      EXPECT_LE(s.flux[1 - which], 1e-9 * amplitude);
      EXPECT_NEAR(s.gain, 0.5 * eq.data_chi2, 1e-9 * eq.data_chi2);
      // Push the other component's unconstrained flux truly negative: exact collapse.
      for (std::size_t i = 0; i < q.data.size(); ++i) q.data[i] -= 0.05 * amplitude * other[i];
      eq = normal_equations(q);
      s = solve_fluxes(eq);
      EXPECT_EQ(s.flux[1 - which], 0.0);
      EXPECT_EQ(s.active, which == 0 ? 1 : 2);
      expect_optimal(q, eq, s, which == 0 ? "disc minus a little bulge" : "bulge minus a little disc");
    }
    if (HasFailure()) break;
  }
}

TEST(FluxFit, NegativeOrZeroCorrelationsGiveTheEmptyModel) {
  Rng rng(3);
  for (int trial = 0; trial < 200; ++trial) {
    Problem p = random_problem(rng);
    // Data anti-correlated with both (positive) components.
    for (std::size_t i = 0; i < p.data.size(); ++i)
      p.data[i] = -(1.0 + rng.uniform()) * (p.disc[i] + p.bulge[i]);
    const FluxNormalEquations eq = normal_equations(p);
    ASSERT_LT(eq.rho[0], 0.0);
    ASSERT_LT(eq.rho[1], 0.0);
    const FluxSolution s = solve_fluxes(eq);
    EXPECT_EQ(s.flux[0], 0.0);
    EXPECT_EQ(s.flux[1], 0.0);
    EXPECT_EQ(s.gain, 0.0);
    EXPECT_EQ(s.active, 0);
  }
  // Exactly zero, signed zero and denormal-tiny negative correlations.
  for (const double r : {0.0, -0.0, -1e-310, -std::numeric_limits<double>::min()}) {
    FluxNormalEquations eq;
    eq.rho[0] = r;
    eq.rho[1] = r;
    eq.fisher[0][0] = 2.0;
    eq.fisher[1][1] = 3.0;
    eq.fisher[0][1] = eq.fisher[1][0] = 1.0;
    eq.data_chi2 = 1.0;
    const FluxSolution s = solve_fluxes(eq);
    EXPECT_EQ(s.flux[0], 0.0) << r;
    EXPECT_EQ(s.flux[1], 0.0) << r;
    EXPECT_EQ(s.gain, 0.0) << r;
    EXPECT_EQ(s.active, 0) << r;
  }
  // All-zero normal equations (nothing rendered on unmasked pixels): empty, no NaN.
  const FluxSolution s = solve_fluxes(FluxNormalEquations{});
  EXPECT_EQ(s.flux[0], 0.0);
  EXPECT_EQ(s.flux[1], 0.0);
  EXPECT_EQ(s.gain, 0.0);
  EXPECT_EQ(s.active, 0);
}

TEST(FluxFit, IdenticalComponentsCollapseToOne) {
  Rng rng(5);
  for (int trial = 0; trial < 200; ++trial) {
    Problem p = random_problem(rng);
    p.bulge = p.disc;  // e.g. r_e → 0: both components are the PSF
    const FluxNormalEquations eq = normal_equations(p);
    const FluxSolution s = solve_fluxes(eq);
    ASSERT_TRUE(std::isfinite(s.flux[0]) && std::isfinite(s.flux[1]) && std::isfinite(s.gain));
    if (eq.rho[0] <= 0) {
      EXPECT_EQ(s.active, 0);
      EXPECT_EQ(s.gain, 0.0);
      continue;
    }
    // One component carries the whole single-component flux ρ/F.
    EXPECT_TRUE(s.active == 1 || s.active == 2) << s.active;
    EXPECT_TRUE(s.flux[0] == 0.0 || s.flux[1] == 0.0);
    const double single = eq.rho[0] / eq.fisher[0][0];
    EXPECT_NEAR(s.flux[0] + s.flux[1], single, 1e-12 * single);
    EXPECT_NEAR(s.gain, 0.5 * eq.rho[0] * single, 1e-12 * s.gain);
    expect_optimal(p, eq, s, "identical components");
  }
  // Nearly identical (relative difference 1e-9): the Fisher determinant is below the
  // degeneracy threshold; the collapsed fit must still be optimal to the gain's precision,
  // because non-negativity bounds what the tiny difference image can add.
  for (int trial = 0; trial < 200; ++trial) {
    Problem p = random_problem(rng);
    for (std::size_t i = 0; i < p.bulge.size(); ++i)
      p.bulge[i] = p.disc[i] * (1.0 + 1e-9 * rng.normal());
    const FluxNormalEquations eq = normal_equations(p);
    const FluxSolution s = solve_fluxes(eq);
    const Reference e = enumerate(eq);
    EXPECT_TRUE(s.active != 3);
    EXPECT_LE(e.gain - s.gain, 1e-8 * std::max<long double>(e.gain, 1e-300L));
  }
}

TEST(FluxFit, ZeroComponentImage) {
  // A component that renders to nothing on the unmasked pixels has F_ii = 0: the other
  // component alone is fitted, with no division by zero.
  Rng rng(9);
  for (int trial = 0; trial < 100; ++trial) {
    Problem p = random_problem(rng);
    const int dead = trial % 2;
    std::fill((dead == 0 ? p.disc : p.bulge).begin(), (dead == 0 ? p.disc : p.bulge).end(), 0.0);
    const FluxNormalEquations eq = normal_equations(p);
    const FluxSolution s = solve_fluxes(eq);
    EXPECT_EQ(s.flux[dead], 0.0);
    expect_optimal(p, eq, s, "zero component image");
  }
}

TEST(FluxFit, HugeDynamicRange) {
  Rng rng(13);
  // Flux ratios up to 1e8 between the components, data noiseless or with tiny noise.
  for (int trial = 0; trial < 300; ++trial) {
    Problem p = random_problem(rng);
    const double ratio = std::pow(10.0, 16.0 * rng.uniform() - 8.0);
    const double big = std::pow(10.0, 6.0 * rng.uniform());
    for (std::size_t i = 0; i < p.data.size(); ++i)
      p.data[i] = big * p.disc[i] + big * ratio * p.bulge[i] + 1e-6 * big * rng.normal();
    const FluxNormalEquations eq = normal_equations(p);
    expect_optimal(p, eq, solve_fluxes(eq), "flux ratio");
    if (HasFailure()) {
      ADD_FAILURE() << "trial " << trial << " ratio " << ratio;
      break;
    }
  }
  // Scale invariance over a wide range of units: weights × s scale ρ, F, χ²₀ and the gain
  // by s and leave the fluxes alone; data × a scales the fluxes by a and the gain by a².
  for (int trial = 0; trial < 100; ++trial) {
    const Problem p = random_problem(rng);
    const FluxNormalEquations eq = normal_equations(p);
    const FluxSolution s = solve_fluxes(eq);
    for (const double scale : {1e-100, 1e-30, 1e-8, 1e8, 1e30, 1e100}) {
      FluxNormalEquations w = eq;
      w.rho[0] *= scale;
      w.rho[1] *= scale;
      for (auto& row : w.fisher)
        for (double& f : row) f *= scale;
      w.data_chi2 *= scale;
      const FluxSolution t = solve_fluxes(w);
      EXPECT_EQ(t.active, s.active) << "weight scale " << scale;
      for (int c = 0; c < 2; ++c)
        EXPECT_NEAR(t.flux[c], s.flux[c], 1e-12 * (s.flux[0] + s.flux[1]) + 1e-300)
            << "weight scale " << scale;
      EXPECT_NEAR(t.gain / scale, s.gain, 1e-12 * s.gain) << "weight scale " << scale;

      FluxNormalEquations d = eq;  // data × a: ρ × a, χ²₀ × a²
      const double a = std::sqrt(scale);
      d.rho[0] *= a;
      d.rho[1] *= a;
      d.data_chi2 *= a * a;
      const FluxSolution v = solve_fluxes(d);
      EXPECT_EQ(v.active, s.active) << "data scale " << a;
      for (int c = 0; c < 2; ++c)
        EXPECT_NEAR(v.flux[c] / a, s.flux[c], 1e-12 * (s.flux[0] + s.flux[1]) + 1e-300)
            << "data scale " << a;
      EXPECT_NEAR(v.gain / (a * a), s.gain, 1e-12 * s.gain) << "data scale " << a;
    }
  }
}
