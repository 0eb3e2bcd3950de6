// SamplerKind::laplace_importance on targets with known answers: a correlated Gaussian (the
// Laplace proposal is exact up to its Student-t tails, so the weights pass and the moments are
// recovered) and a banana (the Laplace proposal misses the curved ridge, so the weights fail
// their diagnostic and the tempered MCMC runs instead); and the Pareto k̂ on weights of known
// tail shape.
#include <gtest/gtest.h>
#include <Eigen/LU>
#include <lensmc/rng.hpp>
#include <lensmc/tempered_sampler.hpp>

#include <cmath>
#include <vector>

#include "../../cpp/src/importance_sampler.hpp"

using lensmc::ChainResult;
using lensmc::LogTarget;
using lensmc::Rng;
using lensmc::SamplerConfig;
using lensmc::SamplerKind;
using lensmc::TemperedSampler;
namespace chain_flag = lensmc::chain_flag;

namespace {

/// ln L = -½ (x - μ)ᵀ P (x - μ), with its gradient.
class Gaussian : public LogTarget {
 public:
  Gaussian() : mean(3), covariance(3, 3) {
    mean << 0.2, -0.1, 1.0;
    covariance << 0.04, 0.018, 0.0, 0.018, 0.09, -0.01, 0.0, -0.01, 0.01;
    precision = covariance.inverse();
  }
  int dimension() const override { return 3; }
  bool in_support(const double*) const override { return true; }
  double log_likelihood(const double* x) override {
    const Eigen::VectorXd d = Eigen::Map<const Eigen::VectorXd>(x, 3) - mean;
    return -0.5 * d.dot(precision * d);
  }
  bool has_gradient() const override { return true; }
  double log_likelihood_gradient(const double* x, double* g) override {
    const Eigen::VectorXd d = Eigen::Map<const Eigen::VectorXd>(x, 3) - mean;
    Eigen::Map<Eigen::VectorXd>(g, 3) = -(precision * d);
    return -0.5 * d.dot(precision * d);
  }
  Eigen::VectorXd mean;
  Eigen::MatrixXd covariance, precision;
};

/// A banana: x1 ~ N(0, 3²), x2 | x1 ~ N(x1², 0.3²). Its mode is at the origin, where the
/// curvature says nothing of the ridge that bends up to x2 ≈ 9 at x1 = ±3.
class Banana : public LogTarget {
 public:
  int dimension() const override { return 2; }
  bool in_support(const double*) const override { return true; }
  double log_likelihood(const double* x) override {
    const double r = (x[1] - x[0] * x[0]) / 0.3;
    return -0.5 * (x[0] * x[0] / 9.0 + r * r);
  }
  bool has_gradient() const override { return true; }
  double log_likelihood_gradient(const double* x, double* g) override {
    const double r = (x[1] - x[0] * x[0]) / 0.3;
    g[0] = -x[0] / 9.0 + r * 2.0 * x[0] / 0.3;
    g[1] = -r / 0.3;
    return log_likelihood(x);
  }
};

SamplerConfig importance(int draws = 400) {
  SamplerConfig c;
  c.kind = SamplerKind::laplace_importance;
  c.importance_draws = draws;
  c.initial_scale = 0.05;
  return c;
}

}  // namespace

TEST(ImportanceSampler, GradientLaplaceCovarianceIsExactOnAGaussian) {
  Gaussian target;
  std::int64_t calls = 0;
  const Eigen::MatrixXd c = lensmc::detail::gradient_laplace_covariance(
      target, target.mean, Eigen::VectorXd::Constant(3, 0.01), calls);
  ASSERT_EQ(c.rows(), 3);
  EXPECT_EQ(calls, 6);  // 2n gradient calls
  EXPECT_LT((c - target.covariance).cwiseAbs().maxCoeff(), 1e-9);
}

TEST(ImportanceSampler, RecoversTheMomentsOfAGaussianWithoutFallingBack) {
  Gaussian target;
  for (int dof : {0, 5}) {
    SamplerConfig c = importance();
    c.importance_dof = dof;
    Rng rng(42);
    const ChainResult r = TemperedSampler(c).run(target, target.mean, rng);
    ASSERT_TRUE(r.ok()) << dof;
    EXPECT_EQ(r.flags & chain_flag::importance_fallback, 0u) << dof;
    EXPECT_LT(r.importance_khat, 0.5) << dof;
    // Exact proposal (Gaussian): every weight equal; Student-t: most of the draws count.
    EXPECT_GT(r.importance_ess, dof == 0 ? 399.0 : 200.0) << dof;
    EXPECT_EQ(r.likelihood_calls, 400);
    EXPECT_EQ(r.gradient_calls, 6);
    for (int i = 0; i < 3; ++i) {
      const double sigma = std::sqrt(target.covariance(i, i));
      EXPECT_NEAR(r.mean[i], target.mean[i], 4.0 * sigma / std::sqrt(r.importance_ess)) << i;
      EXPECT_NEAR(r.covariance(i, i) / target.covariance(i, i), 1.0, 0.25) << i;
    }
  }
}

TEST(ImportanceSampler, KeptChainIsAnEquallyWeightedResample) {
  Gaussian target;
  SamplerConfig c = importance();
  c.keep_chain = true;
  c.samples = 300;
  Rng rng(3);
  const ChainResult r = TemperedSampler(c).run(target, target.mean, rng);
  ASSERT_EQ(r.chain.rows(), 300);
  const Eigen::VectorXd m = r.chain.colwise().mean();
  for (int i = 0; i < 3; ++i)
    EXPECT_NEAR(m[i], r.mean[i], 3.0 * std::sqrt(target.covariance(i, i) / 100.0)) << i;
}

TEST(ImportanceSampler, BananaFailsTheDiagnosticAndFallsBackToTheTemperedChain) {
  Banana target;
  SamplerConfig c = importance();
  c.importance_adapt_stages = 0;  // the Laplace proposal alone (test_importance_adaptive.cpp)
  Rng rng(7);
  const Eigen::VectorXd start = Eigen::VectorXd::Zero(2);
  const ChainResult r = TemperedSampler(c).run(target, start, rng);
  EXPECT_NE(r.flags & chain_flag::importance_fallback, 0u);
  EXPECT_TRUE(r.ok());
  EXPECT_TRUE(!(r.importance_khat <= 0.7) || !(r.importance_ess >= 50.0))
      << r.importance_khat << " " << r.importance_ess;
  // The fallback is the tempered chain: it ran its burn-in and kept phase on top of the draws.
  EXPECT_GE(r.likelihood_calls, 400 + c.burn_in + c.samples - 50);
  EXPECT_GT(r.acceptance_rate, 0.0);
  EXPECT_LT(r.acceptance_rate, 1.0);
}

TEST(ImportanceSampler, TargetWithoutGradientFallsBack) {
  class Flat : public LogTarget {
   public:
    int dimension() const override { return 1; }
    bool in_support(const double* x) const override { return std::abs(x[0]) < 1; }
    double log_likelihood(const double* x) override { return -0.5 * x[0] * x[0] / 0.01; }
  } target;
  Rng rng(1);
  const ChainResult r = TemperedSampler(importance()).run(target, Eigen::VectorXd::Zero(1), rng);
  EXPECT_NE(r.flags & chain_flag::importance_fallback, 0u);
  EXPECT_TRUE(r.ok());
  EXPECT_NEAR(r.covariance(0, 0), 0.01, 0.004);
}

TEST(ImportanceSampler, ParetoShapeOfKnownTails) {
  // Weights w = U^(-ξ) have a Pareto tail of shape ξ.
  for (double xi : {0.2, 1.0}) {
    Rng rng(11);
    std::vector<double> log_w(4000);
    for (double& v : log_w) v = -xi * std::log(1.0 - rng.uniform());
    const double k = lensmc::detail::pareto_smooth(log_w);
    EXPECT_NEAR(k, xi, 0.2) << xi;
  }
  std::vector<double> equal(100, 0.0);
  EXPECT_LT(lensmc::detail::pareto_smooth(equal), 0.7);
}

TEST(ImportanceSampler, SameSeedSameResult) {
  Gaussian target;
  Rng a(5), b(5);
  const ChainResult x = TemperedSampler(importance()).run(target, target.mean, a);
  const ChainResult y = TemperedSampler(importance()).run(target, target.mean, b);
  EXPECT_EQ(x.mean, y.mean);
  EXPECT_EQ(x.covariance, y.covariance);
}
