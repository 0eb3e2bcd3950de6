// The sampling stage with SamplerKind::laplace_importance: for a group, an importance run
// forced to fall back (an unreachable ESS threshold) runs the tempered chain from the same
// proposal as the default path, so its ellipticity variances agree with the default chain's;
// for one object the draws are accepted and the variances agree with the default chain's too.
// Simulations as test_measure_stages.cpp (Gaussian PSF, 32-pixel stamps, matched model).
#include <gtest/gtest.h>
#include <lensmc/likelihood.hpp>
#include <lensmc/measure.hpp>
#include <lensmc/parameters.hpp>
#include <lensmc/rng.hpp>

#include <cmath>
#include <memory>
#include <vector>

#include "../../cpp/src/measure_stages.hpp"
#include "test_support.hpp"

namespace d = lensmc::detail;
namespace param = lensmc::param;
using lensmc::MeasureConfig;
using lensmc::SamplerKind;

namespace {

constexpr int kStamp = 32;
constexpr double kPixel = 0.1;

using Galaxy = lensmc::testing::StampGalaxy;

std::unique_ptr<lensmc::Likelihood> simulate(const std::vector<Galaxy>& galaxies,
                                             std::uint64_t seed) {
  static const auto convolver = lensmc::testing::round_gaussian_convolver(kStamp, kPixel);
  return lensmc::testing::simulate_likelihood(galaxies, seed, convolver, kPixel, 1.0);
}

/// Sample the posterior of `galaxies` from its optimum with `config` (seeded).
d::Sampling sample(const lensmc::Likelihood& likelihood, const MeasureConfig& config) {
  lensmc::LikelihoodWorkspace ws(likelihood);
  d::FitLayout layout(likelihood, ws);
  const d::StartPoint start = d::start_point(layout, config);
  const d::PreOptimum pre = d::pre_optimise(layout, start, config, 3);
  EXPECT_TRUE(pre.best.ok);
  lensmc::Rng rng(17);
  return d::sample(layout, pre.best, start.box, config, rng);
}

void expect_similar_e_variances(const d::Sampling& a, const d::Sampling& b, int objects,
                                int stride) {
  for (int k = 0; k < objects; ++k)
    for (int i : {param::e1, param::e2}) {
      const int j = k * stride + i;
      const double ratio = a.covariance(j, j) / b.covariance(j, j);
      EXPECT_GT(ratio, 0.4) << j;
      EXPECT_LT(ratio, 2.5) << j;
    }
}

}  // namespace

TEST(MeasureStagesImportance, GroupFallbackRunsTheDefaultChainsProposal) {
  const Galaxy a{{0.1, 0.15, 0.3, 0.0, 0.0}, 1200.0, 100.0, {11.0, 16.0}};
  const Galaxy b{{-0.2, 0.0, 0.25, 0.0, 0.0}, 1000.0, 0.0, {21.0, 16.5}};
  auto likelihood = simulate({a, b}, 4);
  MeasureConfig tempered;
  const d::Sampling chain = sample(*likelihood, tempered);
  ASSERT_TRUE(chain.chain.ok());
  MeasureConfig importance;
  importance.sampler.kind = SamplerKind::laplace_importance;
  importance.sampler.importance_min_ess = 1e9;  // every stage fails: the fallback runs
  const d::Sampling fallback = sample(*likelihood, importance);
  ASSERT_TRUE(fallback.chain.ok());
  EXPECT_NE(fallback.chain.flags & lensmc::chain_flag::importance_fallback, 0u);
  EXPECT_EQ(fallback.chain.importance_stages, 2);
  expect_similar_e_variances(fallback, chain, 2, param::joint_stride);
}

TEST(MeasureStagesImportance, OneObjectsDrawsAgreeWithTheDefaultChain) {
  const Galaxy disc{{0.2, -0.1, 0.35, 0.03, -0.02}, 1000.0, 100.0, {kStamp / 2, kStamp / 2}};
  auto likelihood = simulate({disc}, 8);
  const d::Sampling chain = sample(*likelihood, MeasureConfig{});
  MeasureConfig importance;
  importance.optimiser.gradient_algorithm = lensmc::GradientAlgorithm::slsqp;
  importance.sampler.kind = SamplerKind::laplace_importance;
  const d::Sampling draws = sample(*likelihood, importance);
  ASSERT_TRUE(draws.chain.ok());
  EXPECT_EQ(draws.chain.flags & lensmc::chain_flag::importance_fallback, 0u);
  expect_similar_e_variances(draws, chain, 1, param::marginal_stride);
  for (int i : {param::e1, param::e2})
    EXPECT_NEAR(draws.estimate[i], chain.estimate[i], 1.0 * std::sqrt(chain.covariance(i, i)));
}
