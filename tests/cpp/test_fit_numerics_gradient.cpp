// The gradient of the penalised objective (cpp/src/fit_numerics.hpp) against central finite
// differences, inside the ellipticity disc and in the projection region outside it; and the
// gradient pre-optimisation reaching the derivative-free optimum on simulated stamps.
#include <gtest/gtest.h>
#include <lensmc/galaxy_renderer.hpp>
#include <lensmc/likelihood.hpp>
#include <lensmc/measure.hpp>
#include <lensmc/parameters.hpp>
#include <lensmc/rng.hpp>

#include <array>
#include <cmath>
#include <memory>
#include <vector>

#include "../../cpp/src/measure_stages.hpp"
#include "test_support.hpp"

namespace d = lensmc::detail;
namespace param = lensmc::param;
using Eigen::VectorXd;
using lensmc::GalaxyParams;

namespace {

/// A smooth, non-quadratic target over objects of 5 parameters with its exact gradient:
/// ln L = -Σ c_i (x_i - a_i)² - 0.3 (Σ x_i)^4 + 5, so the value changes sign over the tests.
class Smooth : public lensmc::LogTarget {
 public:
  explicit Smooth(int n) : n_(n) {}
  int dimension() const override { return n_; }
  bool in_support(const double* x) const override { return x[param::re] > 0; }
  double log_likelihood(const double* x) override {
    double v = 5.0, s = 0.0;
    for (int i = 0; i < n_; ++i) {
      v -= (1.0 + i) * std::pow(x[i] - 0.1 * i, 2);
      s += x[i];
    }
    return v - 0.3 * std::pow(s, 4);
  }
  bool has_gradient() const override { return true; }
  double log_likelihood_gradient(const double* x, double* g) override {
    double s = 0.0;
    for (int i = 0; i < n_; ++i) s += x[i];
    for (int i = 0; i < n_; ++i) g[i] = -2.0 * (1.0 + i) * (x[i] - 0.1 * i) - 1.2 * s * s * s;
    return log_likelihood(x);
  }

 private:
  int n_;
};

void expect_gradient_matches(lensmc::LogTarget& target, VectorXd x, int stride, double e_max) {
  const int n = static_cast<int>(x.size());
  VectorXd scratch, g(n);
  const double value = d::penalised_gradient(target, x.data(), n, stride, e_max, scratch, g.data());
  EXPECT_EQ(value, d::penalised(target, x.data(), n, stride, e_max, scratch));
  for (int i = 0; i < n; ++i) {
    const double h = 1e-6;
    VectorXd up = x, down = x;
    up[i] += h;
    down[i] -= h;
    const double fd = (d::penalised(target, up.data(), n, stride, e_max, scratch) -
                       d::penalised(target, down.data(), n, stride, e_max, scratch)) /
                      (2 * h);
    EXPECT_NEAR(g[i], fd, 1e-6 * std::max(1.0, std::abs(fd))) << "parameter " << i;
  }
}

}  // namespace

TEST(PenalisedGradient, IsTheTargetsGradientInsideTheDisc) {
  Smooth target(10);
  VectorXd x(10);
  x << 0.2, -0.3, 0.4, 0.01, -0.02, -0.1, 0.5, 0.3, 0.0, 0.05;
  VectorXd scratch, g(10), plain(10);
  d::penalised_gradient(target, x.data(), 10, 5, 0.9, scratch, g.data());
  target.log_likelihood_gradient(x.data(), plain.data());
  EXPECT_EQ(g, plain);
  expect_gradient_matches(target, x, 5, 0.9);
}

TEST(PenalisedGradient, MatchesFiniteDifferencesInTheProjectionRegion) {
  Smooth target(10);
  VectorXd x(10);
  // Object 0 outside the disc |e| < 0.8 (|e| = 0.85), object 1 inside; then both outside.
  x << 0.6, -0.6 * std::sqrt(0.85 * 0.85 / 0.36 - 1.0), 0.4, 0.01, -0.02, -0.1, 0.5, 0.3, 0.0,
      0.05;
  expect_gradient_matches(target, x, 5, 0.8);
  x[5] = -0.7;
  x[6] = 0.7;
  expect_gradient_matches(target, x, 5, 0.8);
  // Near the origin of the value's sign change.
  x[0] = 0.9;
  x[1] = 0.0;
  expect_gradient_matches(target, x, 5, 0.8);
}

TEST(PenalisedGradient, IsNaNOutsideTheSupport) {
  Smooth target(5);
  VectorXd x(5), scratch, g(5);
  x << 0.1, 0.1, -0.2, 0.0, 0.0;  // r_e < 0
  EXPECT_EQ(d::penalised_gradient(target, x.data(), 5, 5, 0.9, scratch, g.data()), -INFINITY);
  for (int i = 0; i < 5; ++i) EXPECT_TRUE(std::isnan(g[i])) << i;
}

namespace {

constexpr int kStamp = 32;
constexpr double kPixel = 0.1;

/// A round Gaussian PSF of σ = 0.08" on the ×3 grid, built once.
std::shared_ptr<const lensmc::PSFConvolver> convolver() {
  static const auto c = lensmc::testing::round_gaussian_convolver(kStamp, kPixel);
  return c;
}

using Galaxy = lensmc::testing::StampGalaxy;

std::unique_ptr<lensmc::Likelihood> simulate(const std::vector<Galaxy>& galaxies,
                                             std::uint64_t seed) {
  return lensmc::testing::simulate_likelihood(galaxies, seed, convolver(), kPixel);
}

/// Pre-optimise `likelihood` with and without the gradient; expect the same optimum within
/// 0.1σ of the Laplace widths in every parameter, and fewer likelihood-equivalent calls.
void expect_same_optimum(const lensmc::Likelihood& likelihood) {
  lensmc::MeasureConfig plain, gradient;
  gradient.optimiser.gradient_algorithm = lensmc::GradientAlgorithm::slsqp;
  lensmc::LikelihoodWorkspace ws_a(likelihood), ws_b(likelihood);
  d::FitLayout a(likelihood, ws_a), b(likelihood, ws_b);
  const d::StartPoint start = d::start_point(a, plain);
  const d::PreOptimum pa = d::pre_optimise(a, start, plain, 17);
  const d::PreOptimum pb = d::pre_optimise(b, start, gradient, 17);
  ASSERT_TRUE(pa.best.ok);
  ASSERT_TRUE(pb.best.ok);
  EXPECT_FALSE(pb.gradient_fallback);
  EXPECT_EQ(a.gradient_calls(), 0);
  EXPECT_GT(b.gradient_calls(), 0);
  const Eigen::MatrixXd cov = d::laplace_covariance(a.target(), pa.best.x, 0.02 * start.box.step);
  ASSERT_EQ(cov.rows(), pa.best.x.size());
  // Shapes within 0.1σ. A flux whose truth is 0 sits on its bound flux_min, where the
  // posterior is one-sided and the derivative-free path (stopping at 1e-2 in ln L) ends up
  // to 0.15σ short of it: fluxes within 0.2σ.
  for (Eigen::Index i = 0; i < pa.best.x.size(); ++i) {
    const bool flux = likelihood.objects() > 1 && i % param::joint_stride >= param::flux_disc;
    EXPECT_LT(std::abs(pa.best.x[i] - pb.best.x[i]) / std::sqrt(cov(i, i)), flux ? 0.2 : 0.1)
        << i;
  }
  EXPECT_GE(pb.best.value, pa.best.value - 0.05);
  // value + gradient costs about 2.5 values (benchmarks/README.md).
  const double equivalent = b.calls() + 2.5 * b.gradient_calls();
  EXPECT_LT(equivalent, 0.5 * a.calls());
}

}  // namespace

TEST(GradientPreOptimisation, ReachesTheDerivativeFreeOptimumOfOneGalaxy) {
  for (std::uint64_t seed : {1u, 2u, 3u})
    expect_same_optimum(*simulate({{{0.2, -0.1, 0.35, 0.03, -0.02}, 1000.0, 100.0, {16, 16}}},
                                  seed));
}

TEST(GradientPreOptimisation, ReachesTheDerivativeFreeOptimumOfAPair) {
  expect_same_optimum(*simulate({{{0.1, 0.15, 0.3, 0.0, 0.0}, 1200.0, 100.0, {11.0, 16.0}},
                                 {{-0.2, 0.0, 0.25, 0.0, 0.0}, 1000.0, 0.0, {21.0, 16.5}}},
                                4));
}

TEST(GradientPreOptimisation, MeasureGroupReportsGradientCalls) {
  const auto likelihood =
      simulate({{{0.2, -0.1, 0.35, 0.03, -0.02}, 1000.0, 100.0, {16, 16}}}, 5);
  lensmc::MeasureConfig config;
  config.map_only = true;
  config.optimiser.gradient_algorithm = lensmc::GradientAlgorithm::slsqp;
  const auto r = lensmc::measure_group(*likelihood, {1}, config);
  EXPECT_GT(r[0].gradient_calls, 0);
  EXPECT_EQ(r[0].flags & lensmc::kFlagGradientFallback, 0u);
  config.optimiser.gradient_algorithm = lensmc::GradientAlgorithm::none;
  EXPECT_EQ(lensmc::measure_group(*likelihood, {1}, config)[0].gradient_calls, 0);
}

TEST(LaplaceImportance, MeasuresAGalaxyInFewerCallsThanTheChain) {
  const auto likelihood =
      simulate({{{0.2, -0.1, 0.35, 0.03, -0.02}, 1000.0, 100.0, {16, 16}}}, 6);
  lensmc::MeasureConfig mcmc, fast;
  fast.sampler.kind = lensmc::SamplerKind::laplace_importance;
  // The reference: the tempered chain 10x longer; the default chain has its own Monte Carlo
  // error (ESS of a few tens), so both are compared with the reference.
  mcmc.sampler.burn_in *= 10;
  mcmc.sampler.samples *= 10;
  mcmc.sampler.cool_steps *= 10;
  mcmc.sampler.adapt_every *= 10;
  const auto a = lensmc::measure_group(*likelihood, {1}, mcmc)[0];
  const auto b = lensmc::measure_group(*likelihood, {1}, fast)[0];
  EXPECT_EQ(b.flags & lensmc::kFlagImportanceFallback, 0u);
  EXPECT_EQ(b.flags & lensmc::kFlagSamplerFailed, 0u);
    // Fewer likelihood-equivalent calls than the default chain (a tenth of the reference's).
  EXPECT_LT(b.likelihood_calls + 2.5 * b.gradient_calls, 0.1 * a.likelihood_calls);
  const double s1 = std::sqrt(a.e_covariance(0, 0)), s2 = std::sqrt(a.e_covariance(1, 1));
  EXPECT_LT(std::abs(a.e1 - b.e1) / s1, 0.5);
  EXPECT_LT(std::abs(a.e2 - b.e2) / s2, 0.5);
  EXPECT_NEAR(b.e_covariance(0, 0) / a.e_covariance(0, 0), 1.0, 0.3);
  EXPECT_NEAR(b.e_covariance(1, 1) / a.e_covariance(1, 1), 1.0, 0.3);
}
