// Likelihood: the flux-marginalised and joint forms against a brute-force χ² computed here
// from images rendered with GalaxyRenderer directly (1–3 exposures with their own Jacobians,
// PSFs, astrometric offsets, masks as zero weights, NaN data under zero weight), the model's
// position convention against image centroids, and the constructor's argument validation.
//
// The brute force renders every object centred on the stamp and moves it with the galaxy's
// own offset, du = J (position - N/2) + astrometric offset + params.du: a different path
// through the renderer from the Likelihood's (which bakes the nominal offset into the
// renderer). Fluxes are minimised explicitly: every KKT candidate of the non-negative fit
// (interior, disc only, bulge only, none) is evaluated by its pixel-by-pixel χ² and the
// smallest kept; the flux fit itself is tested exhaustively in test_flux_fit.cpp.
#include <gtest/gtest.h>
#include <lensmc/errors.hpp>
#include <lensmc/galaxy_renderer.hpp>
#include <lensmc/likelihood.hpp>
#include <lensmc/rng.hpp>

#include <algorithm>
#include <array>
#include <cmath>
#include <functional>
#include <limits>
#include <memory>
#include <string>
#include <vector>

#include "test_support.hpp"

using lensmc::Components;
using lensmc::ConvolverConfig;
using lensmc::ExposureStamp;
using lensmc::FluxSolution;
using lensmc::GalaxyParams;
using lensmc::GalaxyRenderer;
using lensmc::Jacobian;
using lensmc::Likelihood;
using lensmc::LikelihoodWorkspace;
using lensmc::PSFConvolver;
using lensmc::PSFImage;
using lensmc::RenderWorkspace;
using lensmc::Rng;
using lensmc::TemplateBank;

namespace {

using lensmc::testing::expect_invalid_argument_naming;

using Image = std::vector<double>;
constexpr int kStamp = 32;
constexpr int kOver = 3;
constexpr int kPsfSize = 45;  // odd: centred on its central pixel
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

std::shared_ptr<const TemplateBank> bank() {
  static const auto b = std::make_shared<const TemplateBank>();
  return b;
}

/// Unit-sum elliptical Gaussian PSF, oversampled ×3, widths in oversampled pixels.
Image gaussian_psf(double sx, double sy, double rho) {
  Image g(kPsfSize * kPsfSize);
  const double c = (kPsfSize - 1) / 2;
  double sum = 0;
  for (int i = 0; i < kPsfSize; ++i)
    for (int j = 0; j < kPsfSize; ++j) {
      const double x = (j - c) / sx, y = (i - c) / sy;
      sum += g[i * kPsfSize + j] = std::exp(-0.5 * (x * x + y * y - 2 * rho * x * y) / (1 - rho * rho));
    }
  for (double& v : g) v /= sum;
  return g;
}

std::shared_ptr<const PSFConvolver> convolver(int which, int stamp = kStamp) {
  // Three different PSFs, so exposures differ in their PSF too.
  static const Image psfs[3] = {gaussian_psf(2.0, 2.4, 0.1), gaussian_psf(2.6, 2.2, -0.2),
                                gaussian_psf(3.0, 3.0, 0.0)};
  ConvolverConfig config;
  config.stamp_size = stamp;
  config.oversampling = kOver;
  return std::make_shared<const PSFConvolver>(PSFImage{psfs[which].data(), kPsfSize, kPsfSize},
                                              config);
}

double uniform(Rng& rng, double lo, double hi) { return lo + (hi - lo) * rng.uniform(); }

/// A random local WCS: pixel scale 0.09–0.11", any rotation, a parity flip sometimes, and a
/// few per cent of shear.
Jacobian random_jacobian(Rng& rng) {
  const double s = uniform(rng, 0.09, 0.11), t = uniform(rng, -3.14159, 3.14159);
  const double g1 = uniform(rng, -0.05, 0.05), g2 = uniform(rng, -0.05, 0.05);
  const double flip = rng.uniform() < 0.25 ? -1.0 : 1.0;
  const double a = s * (1 + g1), b = s * g2, d = s * (1 - g1);
  const double c = std::cos(t), sn = std::sin(t);
  Jacobian j;  // R(t) × [[a, b], [b, d]] × diag(1, flip)
  j.dudx = c * a - sn * b;
  j.dudy = (c * b - sn * d) * flip;
  j.dvdx = sn * a + c * b;
  j.dvdy = (sn * b + c * d) * flip;
  return j;
}

/// One object's component images in one exposure, rendered independently of Likelihood.
struct Components2 {
  Image disc, bulge;
};

/// Render object params at pixel position `pos` in an exposure, the brute-force way.
Components2 render_at(const ExposureStamp& x, const GalaxyParams& params,
                      const std::array<double, 2>& pos) {
  const GalaxyRenderer renderer(bank(), x.convolver, x.jacobian);  // no baked-in offset
  RenderWorkspace ws(*x.convolver);
  const int n = x.convolver->stamp_size();
  const double dx = pos[0] - n / 2, dy = pos[1] - n / 2;
  GalaxyParams p = params;
  p.du += x.jacobian.dudx * dx + x.jacobian.dudy * dy + x.astrometric_du;
  p.dv += x.jacobian.dvdx * dx + x.jacobian.dvdy * dy + x.astrometric_dv;
  Components2 c{Image(n * n), Image(n * n)};
  renderer.render(p, ws, c.disc.data(), c.bulge.data());
  return c;
}

/// χ² of data against a model over the pixels with positive weight (NaN data elsewhere).
long double chi2(const ExposureStamp& x, const Image& model) {
  long double s = 0;
  for (std::size_t i = 0; i < model.size(); ++i) {
    if (x.weight[i] == 0.0) continue;
    const long double r = static_cast<long double>(x.data[i]) - model[i];
    s += x.weight[i] * r * r;
  }
  return s;
}

struct BruteForce {
  long double chi2 = 0;
  double flux[2] = {0, 0};
};

/// min over φ ≥ 0 of Σ_exposures χ²(D - φ_d I_d - φ_b I_b), by explicit χ² of every KKT
/// candidate; images[e] are object 0's components in exposure e.
BruteForce brute_force_marginal(const std::vector<ExposureStamp>& xs,
                                const std::vector<Components2>& images) {
  long double rd = 0, rb = 0, fdd = 0, fdb = 0, fbb = 0;
  for (std::size_t e = 0; e < xs.size(); ++e)
    for (std::size_t i = 0; i < xs[e].data.size(); ++i) {
      const long double w = xs[e].weight[i];
      if (w == 0) continue;
      const long double d = xs[e].data[i], a = images[e].disc[i], b = images[e].bulge[i];
      rd += w * d * a;
      rb += w * d * b;
      fdd += w * a * a;
      fdb += w * a * b;
      fbb += w * b * b;
    }
  std::vector<std::array<long double, 2>> candidates = {{0, 0}};
  if (fdd > 0 && rd > 0) candidates.push_back({rd / fdd, 0});
  if (fbb > 0 && rb > 0) candidates.push_back({0, rb / fbb});
  const long double det = fdd * fbb - fdb * fdb;
  if (det > 0) {
    const long double pd = (fbb * rd - fdb * rb) / det, pb = (fdd * rb - fdb * rd) / det;
    if (pd >= 0 && pb >= 0) candidates.push_back({pd, pb});
  }
  BruteForce best;
  best.chi2 = std::numeric_limits<long double>::infinity();
  for (const auto& c : candidates) {
    long double total = 0;
    for (std::size_t e = 0; e < xs.size(); ++e) {
      Image m(xs[e].data.size());
      for (std::size_t i = 0; i < m.size(); ++i)
        m[i] = static_cast<double>(c[0] * images[e].disc[i] + c[1] * images[e].bulge[i]);
      total += chi2(xs[e], m);
    }
    if (total < best.chi2) {
      best.chi2 = total;
      best.flux[0] = static_cast<double>(c[0]);
      best.flux[1] = static_cast<double>(c[1]);
    }
  }
  return best;
}

/// A random exposure of a stamp with `objects` galaxies near the centre, data = the truth
/// rendered with the brute-force renderer plus noise, a random mask, NaN under part of it.
ExposureStamp random_exposure(Rng& rng, int psf, const std::vector<GalaxyParams>& truth,
                              const std::vector<std::array<double, 2>>& truth_flux,
                              const std::vector<std::array<double, 2>>& nominal,
                              double sigma) {
  ExposureStamp x;
  x.convolver = convolver(psf);
  x.jacobian = random_jacobian(rng);
  x.astrometric_du = uniform(rng, -0.05, 0.05);
  x.astrometric_dv = uniform(rng, -0.05, 0.05);
  const int n = kStamp;
  x.data.assign(n * n, 0.0);
  x.weight.assign(n * n, 0.0);
  // Positions in this exposure: the same sky position mapped through this exposure's WCS
  // would be the realistic choice; any position works for the likelihood's algebra.
  for (const auto& p : nominal)
    x.positions.push_back({p[0] + uniform(rng, -1.5, 1.5), p[1] + uniform(rng, -1.5, 1.5)});
  for (std::size_t k = 0; k < truth.size(); ++k) {
    const Components2 c = render_at(x, truth[k], x.positions[k]);
    for (int i = 0; i < n * n; ++i)
      x.data[i] += truth_flux[k][0] * c.disc[i] + truth_flux[k][1] * c.bulge[i];
  }
  // Masked patch (a neighbour, a cosmic ray, an edge) and scattered bad pixels.
  const int r0 = static_cast<int>(uniform(rng, 0, n - 8)), c0 = static_cast<int>(uniform(rng, 0, n - 8));
  const int h = static_cast<int>(uniform(rng, 2, 8)), w = static_cast<int>(uniform(rng, 2, 8));
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < n; ++j) {
      const int p = i * n + j;
      const double s = sigma * uniform(rng, 0.8, 1.25);  // non-uniform noise
      x.data[p] += s * rng.normal();
      const bool masked = (i >= r0 && i < r0 + h && j >= c0 && j < c0 + w) || rng.uniform() < 0.03;
      x.weight[p] = masked ? 0.0 : 1.0 / (s * s);
      if (masked && rng.uniform() < 0.5) x.data[p] = kNaN;  // must be ignored
    }
  return x;
}

GalaxyParams random_params(Rng& rng) {
  const double e = uniform(rng, 0, 0.8), t = uniform(rng, 0, 3.14159);
  return {e * std::cos(2 * t), e * std::sin(2 * t), uniform(rng, 0.05, 0.8),
          uniform(rng, -0.2, 0.2), uniform(rng, -0.2, 0.2)};
}

/// A valid single-object, `exposures`-exposure set-up for the validation tests.
std::vector<ExposureStamp> valid_exposures(int exposures, int objects = 1) {
  Rng rng(99);
  std::vector<GalaxyParams> truth(objects, GalaxyParams{0.1, -0.2, 0.3, 0, 0});
  std::vector<std::array<double, 2>> flux(objects, {100.0, 20.0});
  std::vector<std::array<double, 2>> nominal;
  for (int k = 0; k < objects; ++k) nominal.push_back({16.0 + 4 * k, 16.0});
  std::vector<ExposureStamp> xs;
  for (int e = 0; e < exposures; ++e) xs.push_back(random_exposure(rng, e % 3, truth, flux, nominal, 1.0));
  return xs;
}

}  // namespace

TEST(Likelihood, MarginalEqualsBruteForceMinimumOverNonNegativeFluxes) {
  Rng rng(314159);
  int active_seen[4] = {0, 0, 0, 0};
  for (int trial = 0; trial < 60; ++trial) {
    const int exposures = 1 + trial % 3;
    const GalaxyParams truth = random_params(rng);
    // Fluxes of every kind: both, disc only, bulge only, and negative-looking data.
    std::array<double, 2> flux = {uniform(rng, 0, 300), uniform(rng, 0, 100)};
    if (trial % 5 == 1) flux[1] = 0;
    if (trial % 5 == 2) flux[0] = 0;
    if (trial % 5 == 3) flux = {-uniform(rng, 10, 100), 0};  // negative data: empty model
    const double sigma = uniform(rng, 0.1, 2.0);
    std::vector<ExposureStamp> xs;
    const std::array<double, 2> nominal = {uniform(rng, 14, 18), uniform(rng, 14, 18)};
    for (int e = 0; e < exposures; ++e)
      xs.push_back(random_exposure(rng, (trial + e) % 3, {truth}, {flux}, {nominal}, sigma));
    const Likelihood likelihood(bank(), xs);
    LikelihoodWorkspace ws(likelihood);

    long double chi2_0 = 0;
    long unmasked = 0;
    for (const auto& x : xs) {
      chi2_0 += chi2(x, Image(x.data.size(), 0.0));
      for (double w : x.weight) unmasked += w > 0;
    }
    EXPECT_EQ(likelihood.unmasked_pixels(), unmasked);
    EXPECT_NEAR(likelihood.data_chi2(), static_cast<double>(chi2_0), 1e-12 * chi2_0);

    // At the truth, near it, and far from it.
    for (int k = 0; k < 4; ++k) {
      GalaxyParams p = truth;
      if (k == 1) {
        p.e1 *= 0.9;
        p.re *= 1.1;
        p.du += 0.02;
      } else if (k >= 2) {
        p = random_params(rng);
      }
      std::vector<Components2> images;
      for (const auto& x : xs) images.push_back(render_at(x, p, x.positions[0]));
      const BruteForce bf = brute_force_marginal(xs, images);
      FluxSolution s;
      const double value = likelihood.marginal(p, ws, &s);
      ASSERT_TRUE(std::isfinite(value)) << "trial " << trial;
      const double expected = -0.5 * static_cast<double>(bf.chi2);
      // Rounding: the library works in double over ~1e3 pixels; relative to χ²₀.
      EXPECT_NEAR(value, expected, 1e-10 * static_cast<double>(chi2_0))
          << "trial " << trial << " point " << k << " exposures " << exposures;
      const double fscale = 1e-7 * (std::abs(bf.flux[0]) + std::abs(bf.flux[1]) + sigma);
      EXPECT_NEAR(s.flux[0], bf.flux[0], fscale) << "trial " << trial << " point " << k;
      EXPECT_NEAR(s.flux[1], bf.flux[1], fscale) << "trial " << trial << " point " << k;
      ++active_seen[s.active];
      // The Likelihood's normal equations agree with the brute-force ones (via the fit).
      const auto eq = likelihood.normal_equations(p, ws);
      EXPECT_NEAR(eq.data_chi2, likelihood.data_chi2(), 0.0);
    }
    if (HasFailure()) break;
  }
  for (int a = 0; a < 4; ++a) EXPECT_GT(active_seen[a], 0) << "active set " << a << " never seen";
}

TEST(Likelihood, NaNAndGarbageUnderZeroWeightAreIgnored) {
  Rng rng(2718);
  std::vector<ExposureStamp> xs;
  for (int e = 0; e < 2; ++e)
    xs.push_back(random_exposure(rng, e, {GalaxyParams{0.2, 0.1, 0.4, 0, 0}}, {{200.0, 50.0}},
                                 {{16.0, 16.0}}, 0.5));
  auto variant = [&](double fill) {
    std::vector<ExposureStamp> ys = xs;
    for (auto& y : ys)
      for (std::size_t i = 0; i < y.data.size(); ++i)
        if (y.weight[i] == 0.0) y.data[i] = fill;
    return ys;
  };
  const double fills[] = {kNaN, 0.0, 1e300, -1e300, std::numeric_limits<double>::infinity()};
  std::vector<double> values;
  for (double fill : fills) {
    const Likelihood likelihood(bank(), variant(fill));
    LikelihoodWorkspace ws(likelihood);
    const GalaxyParams p{0.15, 0.05, 0.35, 0.01, -0.02};
    const double v = likelihood.marginal(p, ws);
    const double fluxes[2] = {180.0, 40.0};
    const double j = likelihood.joint(&p, fluxes, ws);
    ASSERT_TRUE(std::isfinite(v) && std::isfinite(j)) << "fill " << fill;
    values.push_back(v);
    values.push_back(j);
    ASSERT_TRUE(std::isfinite(likelihood.data_chi2()));
  }
  // Bit-identical whatever sits under the zero weights.
  for (std::size_t i = 2; i < values.size(); ++i) EXPECT_EQ(values[i], values[i % 2]) << i;
}

TEST(Likelihood, FullyMaskedExposureContributesNothing) {
  Rng rng(1);
  std::vector<ExposureStamp> xs;
  for (int e = 0; e < 2; ++e)
    xs.push_back(random_exposure(rng, e, {GalaxyParams{0.2, 0.1, 0.4, 0, 0}}, {{200.0, 50.0}},
                                 {{16.0, 16.0}}, 0.5));
  std::vector<ExposureStamp> both = xs;
  std::fill(both[1].weight.begin(), both[1].weight.end(), 0.0);
  std::fill(both[1].data.begin(), both[1].data.end(), kNaN);
  const Likelihood one(bank(), {xs[0]}), two(bank(), both);
  LikelihoodWorkspace w1(one), w2(two);
  const GalaxyParams p{0.15, 0.05, 0.35, 0.01, -0.02};
  EXPECT_NEAR(one.marginal(p, w1), two.marginal(p, w2), 1e-12 * one.data_chi2());
  EXPECT_EQ(one.unmasked_pixels(), two.unmasked_pixels());
  // And everything masked: the empty model, ln L = 0.
  std::fill(both[0].weight.begin(), both[0].weight.end(), 0.0);
  const Likelihood none(bank(), both);
  LikelihoodWorkspace w0(none);
  FluxSolution s;
  EXPECT_EQ(none.unmasked_pixels(), 0);
  EXPECT_EQ(none.marginal(p, w0, &s), 0.0);
  EXPECT_EQ(s.active, 0);
}

TEST(Likelihood, JointEqualsExplicitChi2OfTheSumOfTwoModels) {
  Rng rng(161803);
  for (int trial = 0; trial < 30; ++trial) {
    const int exposures = 1 + trial % 3;
    const std::vector<GalaxyParams> truth = {random_params(rng), random_params(rng)};
    const std::vector<std::array<double, 2>> flux = {{uniform(rng, 50, 300), uniform(rng, 0, 80)},
                                                     {uniform(rng, 20, 200), uniform(rng, 0, 50)}};
    // Two objects 6–8 pixels apart (0.6–0.8").
    const double sep = uniform(rng, 6, 8), ang = uniform(rng, 0, 6.283);
    const std::vector<std::array<double, 2>> nominal = {
        {16 - 0.5 * sep * std::cos(ang), 16 - 0.5 * sep * std::sin(ang)},
        {16 + 0.5 * sep * std::cos(ang), 16 + 0.5 * sep * std::sin(ang)}};
    std::vector<ExposureStamp> xs;
    for (int e = 0; e < exposures; ++e)
      xs.push_back(random_exposure(rng, (trial + e) % 3, truth, flux, nominal, uniform(rng, 0.2, 2)));
    const Likelihood likelihood(bank(), xs);
    ASSERT_EQ(likelihood.objects(), 2);
    LikelihoodWorkspace ws(likelihood);

    for (int k = 0; k < 3; ++k) {
      const GalaxyParams params[2] = {k == 0 ? truth[0] : random_params(rng),
                                      k == 0 ? truth[1] : random_params(rng)};
      const double fluxes[4] = {uniform(rng, 0, 300), uniform(rng, 0, 80), uniform(rng, 0, 200),
                                k == 2 ? 0.0 : uniform(rng, 0, 50)};
      long double expected = 0;
      for (const auto& x : xs) {
        const Components2 a = render_at(x, params[0], x.positions[0]);
        const Components2 b = render_at(x, params[1], x.positions[1]);
        Image m(x.data.size());
        for (std::size_t i = 0; i < m.size(); ++i)
          m[i] = fluxes[0] * a.disc[i] + fluxes[1] * a.bulge[i] + fluxes[2] * b.disc[i] +
                 fluxes[3] * b.bulge[i];
        expected += chi2(x, m);
        // model() is that sum, pixel by pixel.
        Image out(x.data.size());
        const int e = static_cast<int>(&x - xs.data());
        likelihood.model(params, fluxes, e, ws, out.data());
        double worst = 0, peak = 0;
        for (std::size_t i = 0; i < m.size(); ++i) {
          worst = std::max(worst, std::abs(out[i] - m[i]));
          peak = std::max(peak, std::abs(m[i]));
        }
        EXPECT_LE(worst, 1e-12 * peak) << "model of exposure " << e;
      }
      const double value = likelihood.joint(params, fluxes, ws);
      const long double chi2_0 = likelihood.data_chi2();
      EXPECT_NEAR(value, -0.5 * static_cast<double>(expected),
                  1e-10 * static_cast<double>(chi2_0 + expected))
          << "trial " << trial << " point " << k;
      // Each object's normal equations are its own components against the data.
      for (int o = 0; o < 2; ++o) {
        long double rd = 0, fdb = 0;
        for (const auto& x : xs) {
          const Components2 c = render_at(x, params[o], x.positions[o]);
          for (std::size_t i = 0; i < x.data.size(); ++i) {
            if (x.weight[i] == 0) continue;
            rd += x.weight[i] * (long double)x.data[i] * c.disc[i];
            fdb += x.weight[i] * (long double)c.disc[i] * c.bulge[i];
          }
        }
        const auto eq = likelihood.normal_equations(params[o], ws, o);
        EXPECT_NEAR(eq.rho[0], static_cast<double>(rd), 1e-10 * (std::abs((double)rd) + 1));
        EXPECT_NEAR(eq.fisher[0][1], static_cast<double>(fdb), 1e-10 * std::abs((double)fdb) + 1e-300);
        EXPECT_EQ(eq.fisher[0][1], eq.fisher[1][0]);
      }
    }
    if (HasFailure()) break;
  }
}

TEST(Likelihood, ModelSitsAtTheGivenPixelPositions) {
  // Independent of the renderer's offset algebra: the centroid of a round galaxy's model,
  // convolved with a round PSF, is the object's pixel position plus J⁻¹ (offset).
  Rng rng(77);
  for (int trial = 0; trial < 10; ++trial) {
    ExposureStamp x;
    x.convolver = convolver(2, 48);
    x.jacobian = random_jacobian(rng);
    x.astrometric_du = uniform(rng, -0.1, 0.1);
    x.astrometric_dv = uniform(rng, -0.1, 0.1);
    const std::array<double, 2> pos = {uniform(rng, 20, 28), uniform(rng, 20, 28)};
    x.positions = {pos};
    x.data.assign(48 * 48, 0.0);
    x.weight.assign(48 * 48, 1.0);
    const Likelihood likelihood(bank(), {x});
    LikelihoodWorkspace ws(likelihood);
    const GalaxyParams p{0.0, 0.0, 0.15, uniform(rng, -0.1, 0.1), uniform(rng, -0.1, 0.1)};
    const double fluxes[2] = {1.0, 0.0};
    Image m(48 * 48);
    likelihood.model(&p, fluxes, 0, ws, m.data());
    double s = 0, sx = 0, sy = 0;
    for (int i = 0; i < 48; ++i)
      for (int j = 0; j < 48; ++j) {
        s += m[i * 48 + j];
        sx += j * m[i * 48 + j];
        sy += i * m[i * 48 + j];
      }
    const Jacobian& J = x.jacobian;
    const double du = p.du + x.astrometric_du, dv = p.dv + x.astrometric_dv;
    const double det = J.determinant();
    const double ex = pos[0] + (J.dvdy * du - J.dudy * dv) / det;
    const double ey = pos[1] + (-J.dvdx * du + J.dudx * dv) / det;
    EXPECT_NEAR(s, 1.0, 1e-4);
    // Truncated-disc flux beyond the stamp is negligible; the centroid is good to ~1e-3 px.
    EXPECT_NEAR(sx / s, ex, 2e-3) << "trial " << trial;
    EXPECT_NEAR(sy / s, ey, 2e-3) << "trial " << trial;
  }
}

TEST(Likelihood, ConstructorRejectsBadInputsNamingTheField) {
  // Each case breaks one thing in a valid 2-exposure set-up; the message names it.
  struct Case {
    const char* name;
    std::function<void(std::vector<ExposureStamp>&)> breaks;
  };
  const std::vector<Case> cases = {
      {"exposures[0].data", [](auto& xs) { xs[0].data.pop_back(); }},
      {"exposures[1].data", [](auto& xs) { xs[1].data.resize(33 * 33, 0.0); }},
      {"exposures[1].weight", [](auto& xs) { xs[1].weight.pop_back(); }},
      {"exposures[0].weight", [](auto& xs) { xs[0].weight.clear(); }},
      {"exposures[1].weight", [](auto& xs) { xs[1].weight[100] = -1e-3; }},
      {"exposures[0].weight", [](auto& xs) { xs[0].weight[5] = kNaN; }},
      {"exposures[1].weight",
       [](auto& xs) { xs[1].weight[7] = std::numeric_limits<double>::infinity(); }},
      {"exposures[1].data", [](auto& xs) {
         xs[1].weight[200] = 1.0;
         xs[1].data[200] = kNaN;
       }},
      {"exposures[0].data", [](auto& xs) {
         xs[0].weight[3] = 0.5;
         xs[0].data[3] = -std::numeric_limits<double>::infinity();
       }},
      {"exposures[1].positions", [](auto& xs) { xs[1].positions.push_back({10.0, 10.0}); }},
      {"exposures[1].positions", [](auto& xs) { xs[1].positions.clear(); }},
      {"exposures[0].positions", [](auto& xs) {
         xs[0].positions.clear();
         xs[1].positions.clear();
       }},
      {"exposures[1].positions", [](auto& xs) { xs[1].positions[0][1] = kNaN; }},
      {"exposures[1].convolver", [](auto& xs) { xs[1].convolver.reset(); }},
      // A convolver of another stamp size: the data no longer fit it.
      {"exposures[1].data", [](auto& xs) { xs[1].convolver = convolver(0, 48); }},
  };
  for (const Case& c : cases) {
    SCOPED_TRACE(c.name);
    std::vector<ExposureStamp> xs = valid_exposures(2);
    c.breaks(xs);
    expect_invalid_argument_naming([&] { Likelihood l(bank(), xs); }, c.name);
  }
  expect_invalid_argument_naming([&] { Likelihood l(nullptr, valid_exposures(1)); }, "bank");
  expect_invalid_argument_naming([&] { Likelihood l(bank(), {}); }, "exposures");
  lensmc::Prior bad;
  bad.e_max = 1.5;
  expect_invalid_argument_naming([&] { Likelihood l(bank(), valid_exposures(1), bad); },
                                 "prior.e_max");
  // The valid set-up itself constructs (the cases above fail for their own reason only).
  EXPECT_NO_THROW(Likelihood(bank(), valid_exposures(2)));
  EXPECT_NO_THROW(Likelihood(bank(), valid_exposures(3, 2)));
}

TEST(Likelihood, ConstructorRejectsBadGeometryNamingTheExposure) {
  // A singular Jacobian or a non-finite astrometric offset of one exposure.
  {
    std::vector<ExposureStamp> xs = valid_exposures(2);
    xs[1].jacobian = Jacobian{0.1, 0.2, 0.05, 0.1};  // det = 0
    expect_invalid_argument_naming([&] { Likelihood l(bank(), xs); }, "exposures[1].jacobian");
  }
  {
    std::vector<ExposureStamp> xs = valid_exposures(2);
    xs[1].astrometric_du = kNaN;
    expect_invalid_argument_naming([&] { Likelihood l(bank(), xs); }, "exposures[1].astrometric");
  }
}
