// Likelihood gradients: marginal_gradient and joint_gradient against Richardson-extrapolated
// central differences of the value paths (marginal, joint), over a grid of shapes (|e| to
// 0.8), sizes (0.1-1.5"), offsets, bulge fractions, 1 and 2 exposures with their own PSFs
// and Jacobians, uniform weights (Fourier sums) and masks (pixel sums), single objects and a
// pair; the collapsed one-component flux fits; the values being bit-identical to the value
// paths; and what happens at and near the prior bounds (finite where defined, NaN when not,
// never a silent garbage number).
#include <gtest/gtest.h>
#include <lensmc/errors.hpp>
#include <lensmc/galaxy_renderer.hpp>
#include <lensmc/likelihood.hpp>
#include <lensmc/rng.hpp>

#include <algorithm>
#include <array>
#include <cmath>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "test_support.hpp"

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

using Image = std::vector<double>;
constexpr int kStamp = 40;
constexpr int kOver = 3;
constexpr int kPsfSize = 45;
constexpr int kM = Likelihood::kMarginalParameters;
constexpr int kJ = Likelihood::kJointParameters;

std::shared_ptr<const TemplateBank> bank() {
  static const auto b = std::make_shared<const TemplateBank>();
  return b;
}

Image gaussian_psf(double sx, double sy, double rho) {
  Image g(kPsfSize * kPsfSize);
  const double c = (kPsfSize - 1) / 2;
  double sum = 0;
  for (int i = 0; i < kPsfSize; ++i)
    for (int j = 0; j < kPsfSize; ++j) {
      const double x = (j - c) / sx, y = (i - c) / sy;
      sum += g[i * kPsfSize + j] =
          std::exp(-0.5 * (x * x + y * y - 2 * rho * x * y) / (1 - rho * rho));
    }
  for (double& v : g) v /= sum;
  return g;
}

/// PSF 0 and 1 differ; PSF 2 is 1 for the disc with a separate, wider bulge PSF.
std::shared_ptr<const PSFConvolver> convolver(int which) {
  static const Image psfs[3] = {gaussian_psf(2.0, 2.4, 0.1), gaussian_psf(2.6, 2.2, -0.2),
                                gaussian_psf(3.2, 3.0, 0.05)};
  ConvolverConfig config;
  config.stamp_size = kStamp;
  config.oversampling = kOver;
  const PSFImage disc{psfs[which == 2 ? 1 : which].data(), kPsfSize, kPsfSize};
  if (which != 2) return std::make_shared<const PSFConvolver>(disc, config);
  const PSFImage bulge{psfs[2].data(), kPsfSize, kPsfSize};
  return std::make_shared<const PSFConvolver>(disc, config, &bulge);
}

Jacobian jacobian(int which) {
  if (which == 0) return Jacobian{0.1, 0.0, 0.0, 0.1};
  // Rotated, sheared, with a parity flip: every entry of J⁻¹ enters the position terms.
  return Jacobian{0.085, -0.052, 0.047, 0.094};
}

/// An exposure of `objects` galaxies: data = truth rendered + Gaussian noise, weight
/// 1/σ² with, if `masked`, a zeroed block and a zeroed column crossing the galaxy.
ExposureStamp exposure(Rng& rng, int psf, int wcs, const std::vector<GalaxyParams>& truth,
                       const std::vector<std::array<double, 2>>& flux,
                       const std::vector<std::array<double, 2>>& positions, bool masked,
                       double sigma = 1.0) {
  ExposureStamp x;
  x.convolver = convolver(psf);
  x.jacobian = jacobian(wcs);
  x.astrometric_du = 0.013;
  x.astrometric_dv = -0.021;
  x.positions = positions;
  const int n = kStamp;
  x.data.assign(n * n, 0.0);
  for (std::size_t k = 0; k < truth.size(); ++k) {
    const Jacobian& j = x.jacobian;
    const double dx = positions[k][0] - n / 2, dy = positions[k][1] - n / 2;
    const GalaxyRenderer r(bank(), x.convolver, j, j.dudx * dx + j.dudy * dy + x.astrometric_du,
                           j.dvdx * dx + j.dvdy * dy + x.astrometric_dv);
    RenderWorkspace ws(*x.convolver);
    Image d(n * n), b(n * n);
    r.render(truth[k], ws, d.data(), b.data());
    for (int i = 0; i < n * n; ++i) x.data[i] += flux[k][0] * d[i] + flux[k][1] * b[i];
  }
  for (double& v : x.data) v += sigma * rng.normal();
  x.weight.assign(n * n, 1.0 / (sigma * sigma));
  if (masked) {
    for (int i = 0; i < n; ++i)
      for (int j = 0; j < n; ++j)
        if ((i > 22 && i < 30 && j > 14 && j < 24) || j == 19) x.weight[i * n + j] = 0.0;
  }
  return x;
}

GalaxyParams from(const double* x) { return {x[0], x[1], x[2], x[3], x[4]}; }

/// Central difference with Richardson extrapolation, (4 D(h/2) - D(h)) / 3: O(h⁴).
double derivative(const std::function<double(double)>& f, double h) {
  const double d1 = (f(h) - f(-h)) / (2 * h);
  const double d2 = (f(0.5 * h) - f(-0.5 * h)) / h;
  return (4 * d2 - d1) / 3;
}

/// Steps: small against each parameter's scale, large against the values' rounding.
double step(int parameter, double value) {
  switch (parameter % kJ) {
    case 0:
    case 1:
      return 2e-4;
    case 2:
      return 2e-4 * value;
    case 3:
    case 4:
      return 2e-4;
    default:
      return 1e-3 * std::max(1.0, std::abs(value));
  }
}

/// |analytic - numerical| ≤ tol × max(|numerical|, 1e-3 ‖numerical‖∞) per entry: 1e-6
/// relative, with a floor for an entry that happens to be near zero at this point.
void expect_gradient_near(const std::vector<double>& analytic, const std::vector<double>& numerical,
                          double tol, const std::string& where) {
  ASSERT_EQ(analytic.size(), numerical.size());
  double scale = 0;
  for (double v : numerical) scale = std::max(scale, std::abs(v));
  ASSERT_GT(scale, 1.0) << where << ": a test point with no gradient tests nothing";
  for (std::size_t i = 0; i < analytic.size(); ++i) {
    const double allowed = tol * std::max(std::abs(numerical[i]), 1e-3 * scale);
    EXPECT_NEAR(analytic[i], numerical[i], allowed) << where << ", parameter " << i;
  }
}

std::vector<double> numerical_marginal(const Likelihood& l, LikelihoodWorkspace& ws,
                                       const GalaxyParams& p) {
  const double x0[kM] = {p.e1, p.e2, p.re, p.du, p.dv};
  std::vector<double> g(kM);
  for (int i = 0; i < kM; ++i) {
    g[i] = derivative(
        [&](double h) {
          double x[kM];
          std::copy(x0, x0 + kM, x);
          x[i] += h;
          return l.marginal(from(x), ws);
        },
        step(i, x0[i]));
  }
  return g;
}

std::vector<double> numerical_joint(const Likelihood& l, LikelihoodWorkspace& ws,
                                    const std::vector<double>& x0) {
  const int objects = l.objects();
  std::vector<double> g(x0.size());
  for (std::size_t i = 0; i < x0.size(); ++i) {
    g[i] = derivative(
        [&](double h) {
          std::vector<double> x = x0;
          x[i] += h;
          std::vector<GalaxyParams> p;
          std::vector<double> f;
          for (int k = 0; k < objects; ++k) {
            p.push_back(from(&x[kJ * k]));
            f.push_back(x[kJ * k + 5]);
            f.push_back(x[kJ * k + 6]);
          }
          return l.joint(p.data(), f.data(), ws);
        },
        step(static_cast<int>(i), x0[i]));
  }
  return g;
}

struct Case {
  GalaxyParams truth;
  double bulge_fraction;
  int exposures;
  bool masked;
};

TEST(LikelihoodGradient, MarginalMatchesCentralDifferencesOverTheGrid) {
  Rng rng(20261218);
  const double ellipticities[][2] = {{0.0, 0.0}, {0.3, -0.1}, {-0.45, 0.62}, {0.05, -0.79}};
  const double sizes[] = {0.1, 0.4, 1.5};
  const double bulge_fractions[] = {0.0, 0.4, 1.0};
  int tested = 0;
  for (int ie = 0; ie < 4; ++ie) {
    for (int is = 0; is < 3; ++is) {
      const int exposures = 1 + (ie + is) % 2;
      const bool masked = (ie + 2 * is) % 3 == 1;
      const double bf = bulge_fractions[(ie + is) % 3];
      const GalaxyParams truth{ellipticities[ie][0], ellipticities[ie][1], sizes[is], 0.04, -0.03};
      std::vector<ExposureStamp> xs;
      for (int e = 0; e < exposures; ++e)
        xs.push_back(exposure(rng, e == 0 ? 0 : 2, e, {truth}, {{400 * (1 - bf), 400 * bf}},
                              {{20.3 + e, 19.6 - 0.5 * e}}, masked && e == 0));
      const Likelihood l(bank(), xs);
      LikelihoodWorkspace ws(l);
      // Away from the truth (where the gradient is noise only), within the prior.
      const double scale = std::min(1.0, 0.78 / std::max(1e-9, std::hypot(truth.e1, truth.e2)));
      const GalaxyParams p{(truth.e1 + 0.04) * (ie ? scale : 1.0), truth.e2 - 0.03,
                           truth.re * 1.1, truth.du + 0.03, truth.dv - 0.05};
      std::vector<double> g(kM);
      FluxSolution s;
      const double value = l.marginal_gradient(p, ws, g.data(), &s);
      const std::string where = "e=(" + std::to_string(p.e1) + "," + std::to_string(p.e2) +
                                ") re=" + std::to_string(p.re) + " bf=" + std::to_string(bf) +
                                " exposures=" + std::to_string(exposures) +
                                (masked ? " masked" : " uniform");
      EXPECT_EQ(value, l.marginal(p, ws)) << where;
      ASSERT_NE(s.active, 0) << where;
      expect_gradient_near(g, numerical_marginal(l, ws, p), 1e-6, where);
      ++tested;
    }
  }
  EXPECT_EQ(tested, 12);
}

TEST(LikelihoodGradient, MarginalAtRoundGalaxyIsTheMeanOfTheOneSidedSlopes) {
  // |e| = 0 is a cone point of the q = 1 - |e| convention: ln L has different slopes on the
  // two sides along e1 or e2. The gradient reports their mean (the limit of central
  // differences); each slope is measured one-sidedly, Richardson-extrapolated to O(h²).
  Rng rng(7);
  const GalaxyParams truth{0.2, 0.1, 0.5, 0.0, 0.0};
  const Likelihood l(bank(), {exposure(rng, 0, 0, {truth}, {{300, 100}}, {{20, 20}}, false)});
  LikelihoodWorkspace ws(l);
  const GalaxyParams p{0.0, 0.0, 0.45, 0.02, 0.01};
  std::vector<double> g(kM);
  l.marginal_gradient(p, ws, g.data());
  std::vector<double> numerical = numerical_marginal(l, ws, p);
  const double f0 = l.marginal(p, ws);
  for (int i = 0; i < 2; ++i) {
    auto f = [&](double h) {
      GalaxyParams q = p;
      (i == 0 ? q.e1 : q.e2) += h;
      return l.marginal(q, ws);
    };
    const double h = 5e-5;  // the one-sided error is O(h²) with a large constant
    auto slope = [&](double sign) {
      const double d1 = (f(sign * h) - f0) / (sign * h);
      const double d2 = (f(sign * 0.5 * h) - f0) / (sign * 0.5 * h);
      return 2 * d2 - d1;
    };
    const double right = slope(1.0), left = slope(-1.0);
    EXPECT_GT(std::abs(right - left), 1e-3 * std::abs(right)) << "no cone point to test";
    numerical[i] = 0.5 * (right + left);
  }
  expect_gradient_near(g, numerical, 1e-6, "round galaxy");
}

TEST(LikelihoodGradient, CollapsedFluxFitsUseTheOneComponentEnvelope) {
  Rng rng(11);
  const GalaxyParams truth{0.25, -0.2, 0.6, 0.01, 0.02};
  // A pure disc with a bulge that correlates negatively (the data minus a bulge): the fit
  // keeps only the disc. And the mirror case.
  for (int keep = 1; keep <= 2; ++keep) {
    std::vector<double> flux = keep == 1 ? std::vector<double>{500, -150} : std::vector<double>{-150, 500};
    ExposureStamp x = exposure(rng, 1, 1, {truth}, {{flux[0], flux[1]}}, {{20, 20}}, keep == 2);
    const Likelihood l(bank(), {x});
    LikelihoodWorkspace ws(l);
    const GalaxyParams p{0.2, -0.15, 0.55, 0.03, -0.02};
    std::vector<double> g(kM);
    FluxSolution s;
    l.marginal_gradient(p, ws, g.data(), &s);
    ASSERT_EQ(s.active, keep) << "the fit should have collapsed onto one component";
    EXPECT_EQ(s.flux[2 - keep], 0.0);
    expect_gradient_near(g, numerical_marginal(l, ws, p), 1e-6,
                         keep == 1 ? "disc only" : "bulge only");
  }
}

TEST(LikelihoodGradient, EmptyFitHasZeroGradient) {
  Rng rng(3);
  const GalaxyParams truth{0.1, 0.1, 0.5, 0.0, 0.0};
  // Negative data everywhere near the galaxy: no flux is free, ln L is flat.
  const Likelihood l(bank(), {exposure(rng, 0, 0, {truth}, {{-800, -800}}, {{20, 20}}, false, 0.1)});
  LikelihoodWorkspace ws(l);
  std::vector<double> g(kM, 1.0);
  FluxSolution s;
  const double value = l.marginal_gradient({0.1, 0.1, 0.5, 0.0, 0.0}, ws, g.data(), &s);
  EXPECT_EQ(s.active, 0);
  EXPECT_EQ(value, -0.5 * l.data_chi2());
  for (double v : g) EXPECT_EQ(v, 0.0);
}

TEST(LikelihoodGradient, JointMatchesCentralDifferencesForAPair) {
  Rng rng(99);
  const std::vector<GalaxyParams> truth = {{0.3, 0.2, 0.45, 0.02, -0.01},
                                           {-0.5, 0.4, 0.8, -0.03, 0.05}};
  const std::vector<std::array<double, 2>> flux = {{300, 100}, {150, 250}};
  for (int variant = 0; variant < 3; ++variant) {
    const bool masked = variant == 1;
    const int exposures = variant == 2 ? 2 : 1;
    std::vector<ExposureStamp> xs;
    for (int e = 0; e < exposures; ++e)
      xs.push_back(exposure(rng, e == 0 ? 1 : 2, e == 0 ? 1 : 0, truth, flux,
                            {{15.2 + e, 17.8}, {25.6, 23.1 - e}}, masked || e == 1));
    const Likelihood l(bank(), xs);
    LikelihoodWorkspace ws(l);
    const std::vector<double> x0 = {0.25, 0.24, 0.5,  0.05, -0.04, 280, 120,
                                    -0.42, 0.5, 0.72, -0.01, 0.03, 170, 230};
    std::vector<GalaxyParams> p = {from(&x0[0]), from(&x0[kJ])};
    const double f[4] = {x0[5], x0[6], x0[12], x0[13]};
    std::vector<double> g(2 * kJ);
    const double value = l.joint_gradient(p.data(), f, ws, g.data());
    EXPECT_EQ(value, l.joint(p.data(), f, ws));
    expect_gradient_near(g, numerical_joint(l, ws, x0), 1e-6,
                         "joint variant " + std::to_string(variant));
  }
}

TEST(LikelihoodGradient, JointFluxGradientIsExactlyLinear) {
  // ln L is quadratic in the fluxes: the flux entries of the gradient must predict the
  // change of ln L along a flux step up to the known curvature, to rounding.
  Rng rng(5);
  const GalaxyParams truth{0.1, -0.3, 0.5, 0.0, 0.0};
  const Likelihood l(bank(), {exposure(rng, 0, 1, {truth}, {{200, 200}}, {{20, 21}}, true)});
  LikelihoodWorkspace ws(l);
  const double f0[2] = {150, 260}, f1[2] = {151, 260}, f2[2] = {149, 260};
  std::vector<double> g(kJ);
  l.joint_gradient(&truth, f0, ws, g.data());
  const double central = (l.joint(&truth, f1, ws) - l.joint(&truth, f2, ws)) / 2.0;
  EXPECT_NEAR(g[5], central, 1e-9 * std::abs(central) + 1e-9);
}

TEST(LikelihoodGradient, ValuesAndGradientsRepeatBitForBit) {
  Rng rng(17);
  const GalaxyParams truth{0.2, 0.2, 0.4, 0.0, 0.0};
  const Likelihood l(bank(), {exposure(rng, 0, 0, {truth}, {{300, 100}}, {{20, 20}}, true),
                              exposure(rng, 2, 1, {truth}, {{300, 100}}, {{21, 19}}, false)});
  LikelihoodWorkspace ws(l), other(l);
  const GalaxyParams p{0.25, 0.15, 0.42, 0.01, -0.02};
  std::vector<double> a(kM), b(kM), c(kM);
  const double va = l.marginal_gradient(p, ws, a.data());
  l.marginal({0.5, -0.5, 1.0, 0.1, 0.1}, ws);  // leave other state in the workspace
  const double vb = l.marginal_gradient(p, ws, b.data());
  const double vc = l.marginal_gradient(p, other, c.data());
  EXPECT_EQ(va, vb);
  EXPECT_EQ(va, vc);
  EXPECT_EQ(a, b);
  EXPECT_EQ(a, c);
}

TEST(LikelihoodGradient, NearThePriorBoundsGradientsStayFiniteAndRight) {
  Rng rng(23);
  const GalaxyParams truth{0.6, -0.5, 0.3, 0.0, 0.0};
  const Likelihood l(bank(), {exposure(rng, 0, 1, {truth}, {{400, 100}}, {{20, 20}}, true)});
  LikelihoodWorkspace ws(l);
  // |e| = 0.985 (just inside e_max = 0.99), a tiny and a large size, offsets at the bound.
  const GalaxyParams points[] = {{0.7, -0.69, 0.3, 0.0, 0.0},
                                 {0.5, -0.4, 0.02, 0.3, -0.3},
                                 {0.5, -0.4, 1.99, 0.1, 0.1}};
  for (const GalaxyParams& p : points) {
    std::vector<double> g(kM);
    l.marginal_gradient(p, ws, g.data());
    for (double v : g) EXPECT_TRUE(std::isfinite(v));
    expect_gradient_near(g, numerical_marginal(l, ws, p), 1e-6,
                         "near bound re=" + std::to_string(p.re));
  }
  // r_e = 0: every κ is 0 and the template is flat there, so ∂/∂r_e is 0, not 0/0.
  std::vector<double> g(kM);
  l.marginal_gradient({0.3, 0.1, 0.0, 0.0, 0.0}, ws, g.data());
  for (double v : g) EXPECT_TRUE(std::isfinite(v));
  EXPECT_EQ(g[2], 0.0);
}

TEST(LikelihoodGradient, NonFiniteValuesGiveNaNGradientsNeverGarbage) {
  // A data term that overflows: the value is not finite and neither may the gradient be
  // trusted, so every entry is NaN.
  Rng rng(29);
  const GalaxyParams truth{0.1, 0.1, 0.4, 0.0, 0.0};
  ExposureStamp x = exposure(rng, 0, 0, {truth}, {{100, 100}}, {{20, 20}}, true);
  for (double& v : x.data) v *= 1e160;
  for (double& w : x.weight) w *= 1e10;
  const Likelihood l(bank(), {x});
  LikelihoodWorkspace ws(l);
  std::vector<double> g(kM, 0.0);
  const double value = l.marginal_gradient(truth, ws, g.data());
  EXPECT_FALSE(std::isfinite(value));
  for (double v : g) EXPECT_TRUE(std::isnan(v));
  std::vector<double> gj(kJ, 0.0);
  const double f[2] = {1e160, 1e160};
  const double joint = l.joint_gradient(&truth, f, ws, gj.data());
  EXPECT_FALSE(std::isfinite(joint));
  for (double v : gj) EXPECT_TRUE(std::isnan(v));
}

TEST(LikelihoodGradient, RejectsWhatTheValuePathRejects) {
  Rng rng(31);
  const GalaxyParams truth{0.1, 0.1, 0.4, 0.0, 0.0};
  const Likelihood l(bank(), {exposure(rng, 0, 0, {truth}, {{100, 100}}, {{20, 20}}, false)});
  LikelihoodWorkspace ws(l);
  std::vector<double> g(kM);
  lensmc::testing::expect_invalid_argument_naming(
      [&] { l.marginal_gradient({0.8, 0.7, 0.4, 0.0, 0.0}, ws, g.data()); }, "params");
  lensmc::testing::expect_invalid_argument_naming(
      [&] { l.marginal_gradient({0.1, 0.1, -0.1, 0.0, 0.0}, ws, g.data()); }, "params");
  lensmc::testing::expect_invalid_argument_naming(
      [&] { l.marginal_gradient({0.1, 0.1, NAN, 0.0, 0.0}, ws, g.data()); }, "params");
}

TEST(LikelihoodGradient, KernelsAgree) {
  try {
    lensmc::detail::force_kernel(lensmc::detail::Kernel::avx2);
  } catch (const lensmc::InvalidArgument&) {
    GTEST_SKIP() << "no AVX2 on this CPU";
  }
  Rng rng(37);
  const GalaxyParams truth{0.3, -0.4, 0.7, 0.0, 0.0};
  const Likelihood l(bank(), {exposure(rng, 2, 1, {truth}, {{300, 200}}, {{20, 20}}, true)});
  LikelihoodWorkspace ws(l);
  const GalaxyParams p{0.35, -0.35, 0.6, 0.05, 0.02};
  std::vector<double> scalar(kM), avx(kM);
  lensmc::detail::force_kernel(lensmc::detail::Kernel::scalar);
  l.marginal_gradient(p, ws, scalar.data());
  lensmc::detail::force_kernel(lensmc::detail::Kernel::avx2);
  l.marginal_gradient(p, ws, avx.data());
  lensmc::detail::force_kernel(lensmc::detail::Kernel::automatic);
  double scale = 0;
  for (double v : scalar) scale = std::max(scale, std::abs(v));
  for (int i = 0; i < kM; ++i) EXPECT_NEAR(avx[i], scalar[i], 1e-12 * scale) << i;
}

}  // namespace
