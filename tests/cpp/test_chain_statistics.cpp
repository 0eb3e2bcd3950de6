// chain_statistics: moments against hand computation, autocorrelation against its definition,
// Geyer's τ against AR(1) chains whose τ is known in closed form.
#include <gtest/gtest.h>
#include <lensmc/chain_statistics.hpp>
#include <lensmc/errors.hpp>
#include <lensmc/rng.hpp>

#include <cmath>
#include <string>
#include <vector>

#include "test_support.hpp"

namespace {

using lensmc::testing::expect_invalid_argument_naming;

using lensmc::autocorrelation_function;
using lensmc::autocorrelation_time;

/// A stationary AR(1) series x_t = ρ x_{t-1} + √(1-ρ²) ε_t with unit variance; its
/// integrated autocorrelation time is (1 + ρ) / (1 - ρ).
Eigen::VectorXd ar1(int n, double rho, lensmc::Rng& rng) {
  Eigen::VectorXd x(n);
  const double innovation = std::sqrt(1.0 - rho * rho);
  x[0] = rng.normal();
  for (int t = 1; t < n; ++t) x[t] = rho * x[t - 1] + innovation * rng.normal();
  return x;
}

double ar1_tau(double rho) { return (1.0 + rho) / (1.0 - rho); }

TEST(ChainStatistics, MeanAndCovarianceMatchHandComputation) {
  Eigen::MatrixXd chain(4, 2);
  chain << 1, 2,
           3, 6,
           5, 4,
           7, 8;
  const Eigen::VectorXd mean = lensmc::chain_mean(chain);
  EXPECT_DOUBLE_EQ(mean[0], 4.0);
  EXPECT_DOUBLE_EQ(mean[1], 5.0);
  // Deviations (-3,-3), (-1,1), (1,-1), (3,3): sums of products 20, 16, 20 over N - 1 = 3.
  const Eigen::MatrixXd cov = lensmc::chain_covariance(chain);
  EXPECT_DOUBLE_EQ(cov(0, 0), 20.0 / 3);
  EXPECT_DOUBLE_EQ(cov(1, 1), 20.0 / 3);
  EXPECT_DOUBLE_EQ(cov(0, 1), 16.0 / 3);
  EXPECT_DOUBLE_EQ(cov(1, 0), 16.0 / 3);
}

// R_k with the paper's normalisation: 1 / (σ̂² (N - k)), σ̂² the 1/N variance.
TEST(ChainStatistics, AutocorrelationFunctionMatchesDefinition) {
  const Eigen::VectorXd x = (Eigen::VectorXd(7) << 0.3, -1.2, 2.5, 0.7, -0.4, 1.9, -2.2).finished();
  const int n = static_cast<int>(x.size());
  const double mean = x.mean();
  double var = 0.0;
  for (int t = 0; t < n; ++t) var += (x[t] - mean) * (x[t] - mean);
  var /= n;
  const Eigen::VectorXd r = autocorrelation_function(x, n - 1);
  ASSERT_EQ(r.size(), n);
  EXPECT_DOUBLE_EQ(r[0], 1.0);
  for (int k = 1; k < n; ++k) {
    double sum = 0.0;
    for (int t = 0; t + k < n; ++t) sum += (x[t + k] - mean) * (x[t] - mean);
    EXPECT_NEAR(r[k], sum / (var * (n - k)), 1e-14) << "lag " << k;
  }
  // With stride 2, lag k is k·2 rows.
  const Eigen::VectorXd r2 = autocorrelation_function(x, 3, 2);
  for (int k = 1; k <= 3; ++k) EXPECT_NEAR(r2[k], r[2 * k], 1e-14);
}

// τ of AR(1) chains: the average over independent replicates must agree with (1+ρ)/(1-ρ)
// within 4 standard errors (plus 2 % for the truncation bias, which is a few ρ^M/(1-ρ)).
// ρ = -0.5 (τ = 1/3) tells Geyer's pairs Γ_m = R_2m + R_2m+1 from the overlapping-pair
// reading, which would stop after R_1 = -0.5 and give τ ≈ 0.
TEST(ChainStatistics, GeyerTimeOfAR1ChainsMatchesClosedForm) {
  const int n = 50000, replicates = 12;
  lensmc::Rng rng(20240607);
  for (double rho : {0.0, 0.5, 0.8, 0.9, -0.5}) {
    std::vector<double> taus;
    for (int r = 0; r < replicates; ++r) taus.push_back(autocorrelation_time(ar1(n, rho, rng)));
    double mean = 0.0, var = 0.0;
    for (double t : taus) mean += t / replicates;
    for (double t : taus) var += (t - mean) * (t - mean) / (replicates - 1);
    const double standard_error = std::sqrt(var / replicates);
    const double truth = ar1_tau(rho);
    EXPECT_NEAR(mean, truth, 4.0 * standard_error + 0.02 * truth) << "rho = " << rho;
    // The scatter itself is what Sokal's formula predicts, var(τ̂) ≈ 2 (2M + 1) τ² / N with
    // M ≈ a few τ: a sanity bound, so the standard error above is not vacuous.
    EXPECT_LT(std::sqrt(var), 0.25 * truth) << "rho = " << rho;
  }
}

TEST(ChainStatistics, EffectiveSampleSizeIsSamplesOverTau) {
  EXPECT_DOUBLE_EQ(lensmc::effective_sample_size(200, 4.0), 50.0);
  lensmc::Rng rng(7);
  Eigen::MatrixXd chain(20000, 2);
  chain.col(0) = ar1(20000, 0.7, rng);
  chain.col(1) = ar1(20000, 0.2, rng);
  const Eigen::VectorXd tau = lensmc::autocorrelation_times(chain);
  const Eigen::VectorXd ess = lensmc::effective_sample_sizes(chain);
  for (int j = 0; j < 2; ++j) {
    EXPECT_DOUBLE_EQ(tau[j], autocorrelation_time(chain.col(j)));
    EXPECT_DOUBLE_EQ(ess[j], 20000 / tau[j]);
  }
  EXPECT_NEAR(ess[0], 20000 / ar1_tau(0.7), 0.2 * 20000 / ar1_tau(0.7));
  EXPECT_NEAR(ess[1], 20000 / ar1_tau(0.2), 0.2 * 20000 / ar1_tau(0.2));
}

// A chain that never moved: one effective sample, no NaN.
TEST(ChainStatistics, ConstantChainHasOneEffectiveSample) {
  const Eigen::MatrixXd chain = Eigen::MatrixXd::Constant(200, 3, 0.25);
  const Eigen::VectorXd tau = lensmc::autocorrelation_times(chain);
  const Eigen::VectorXd ess = lensmc::effective_sample_sizes(chain);
  for (int j = 0; j < 3; ++j) {
    EXPECT_EQ(tau[j], 200.0);
    EXPECT_EQ(ess[j], 1.0);
  }
  const Eigen::VectorXd r = autocorrelation_function(chain.col(0), 10);
  EXPECT_TRUE((r.array() == 1.0).all());
  EXPECT_TRUE(lensmc::chain_covariance(chain).isZero(0.0));
}

// W independent AR(1) chains interleaved row by row (an ensemble's sweep-major output):
// stride W recovers the per-chain τ; stride 1 would see mostly the uncorrelated neighbours.
TEST(ChainStatistics, StrideRecoversPerChainTimeOfInterleavedChains) {
  const int walkers = 8, steps = 10000;
  const double rho = 0.8;
  lensmc::Rng rng(99);
  Eigen::VectorXd flat(walkers * steps);
  for (int w = 0; w < walkers; ++w) {
    const Eigen::VectorXd x = ar1(steps, rho, rng);
    for (int t = 0; t < steps; ++t) flat[t * walkers + w] = x[t];
  }
  EXPECT_NEAR(autocorrelation_time(flat, walkers), ar1_tau(rho), 0.1 * ar1_tau(rho));
  EXPECT_LT(autocorrelation_time(flat, 1), 0.5 * ar1_tau(rho));
}

TEST(ChainStatistics, BadArgumentsThrowNamingTheArgument) {
  const Eigen::MatrixXd one_row = Eigen::MatrixXd::Zero(1, 2);
  const Eigen::VectorXd series = Eigen::VectorXd::LinSpaced(10, 0.0, 1.0);
  expect_invalid_argument_naming([&] { lensmc::chain_mean(one_row); }, "chain");
  expect_invalid_argument_naming([&] { lensmc::chain_covariance(one_row); }, "chain");
  expect_invalid_argument_naming([&] { lensmc::autocorrelation_times(one_row); }, "chain");
  expect_invalid_argument_naming([&] { autocorrelation_time(series, 0); }, "stride");
  expect_invalid_argument_naming([&] { autocorrelation_function(series, 10); }, "max_lag");
  expect_invalid_argument_naming([&] { autocorrelation_function(series, 5, 2); }, "max_lag");
  EXPECT_NO_THROW(autocorrelation_function(series, 4, 2));
}

}  // namespace
