// SamplerConfig::importance_adapt_stages: when the Laplace proposal's weights fail, one more
// stage of draws from their weighted moments. On a skewed target (log-normal in x1 with a
// hard bound at 0, like a faint galaxy's size, and x2 following x1) the Laplace proposal at
// the mode misses the mean by more than a Laplace σ; the second stage recovers the moments
// without the MCMC, while a target the moments cannot describe still falls back.
#include <gtest/gtest.h>
#include <lensmc/errors.hpp>
#include <lensmc/rng.hpp>
#include <lensmc/tempered_sampler.hpp>

#include <cmath>

using lensmc::ChainResult;
using lensmc::LogTarget;
using lensmc::Rng;
using lensmc::SamplerConfig;
using lensmc::SamplerKind;
using lensmc::TemperedSampler;
namespace chain_flag = lensmc::chain_flag;

namespace {

/// ln x1 ~ N(0, s²) (x1 > 0), x2 | x1 ~ N(x1, 0.2²): mode x1 = exp(-s²), mean exp(s²/2).
class SkewedSize : public LogTarget {
 public:
  explicit SkewedSize(double s) : s_(s) {}
  int dimension() const override { return 2; }
  bool in_support(const double* x) const override { return x[0] > 0; }
  double log_likelihood(const double* x) override {
    const double l = std::log(x[0]), r = (x[1] - x[0]) / 0.2;
    return -0.5 * l * l / (s_ * s_) - l - 0.5 * r * r;
  }
  bool has_gradient() const override { return true; }
  double log_likelihood_gradient(const double* x, double* g) override {
    const double l = std::log(x[0]), r = (x[1] - x[0]) / 0.2;
    g[0] = -l / (s_ * s_ * x[0]) - 1.0 / x[0] + r / 0.2;
    g[1] = -r / 0.2;
    return log_likelihood(x);
  }
  Eigen::VectorXd mode() const {
    const double m = std::exp(-s_ * s_);
    return (Eigen::VectorXd(2) << m, m).finished();
  }
  double mean() const { return std::exp(0.5 * s_ * s_); }
  double variance() const { return (std::exp(s_ * s_) - 1.0) * std::exp(s_ * s_); }

 private:
  double s_;
};

SamplerConfig importance(int stages) {
  SamplerConfig c;
  c.kind = SamplerKind::laplace_importance;
  c.importance_adapt_stages = stages;
  c.initial_scale = 0.05;
  return c;
}

}  // namespace

TEST(ImportanceAdaptive, SecondStageRecoversASkewedPosteriorThatTheLaplaceProposalMisses) {
  SkewedSize target(0.5);
  int fallbacks_one_stage = 0, fallbacks_two_stages = 0, second_stage_used = 0;
  constexpr int kSeeds = 20;
  double variance_ratio = 0.0;
  int accepted = 0;
  for (int seed = 0; seed < kSeeds; ++seed) {
    Rng a(seed), b(seed);
    const ChainResult one = TemperedSampler(importance(0)).run(target, target.mode(), a);
    const ChainResult two = TemperedSampler(importance(1)).run(target, target.mode(), b);
    ASSERT_TRUE(one.ok() && two.ok()) << seed;
    if (one.flags & chain_flag::importance_fallback) ++fallbacks_one_stage;
    EXPECT_LE(one.importance_stages, 1);
    EXPECT_LE(two.importance_stages, 2);
    if (two.flags & chain_flag::importance_fallback) {
      ++fallbacks_two_stages;
      continue;
    }
    if (two.importance_stages == 2) {
      ++second_stage_used;
      // The calls of both stages are counted (draws at x1 <= 0 are not evaluated); the
      // statistics are the second stage's.
      EXPECT_GT(two.likelihood_calls, 200 + 100) << seed;
      EXPECT_LE(two.likelihood_calls, 2 * 200) << seed;
    } else {
      EXPECT_LE(two.likelihood_calls, 200) << seed;
    }
    const double sigma = std::sqrt(target.variance());
    EXPECT_NEAR(two.mean[0], target.mean(), 5.0 * sigma / std::sqrt(two.importance_ess)) << seed;
    EXPECT_NEAR(two.mean[1], target.mean(), 5.0 * sigma / std::sqrt(two.importance_ess)) << seed;
    // A log-normal's sample variance is noisy (heavy tail): checked on average below.
    variance_ratio += two.covariance(0, 0) / target.variance();
    ++accepted;
  }
  std::printf("fallbacks: one stage %d, two stages %d; second stage used %d of %d\n",
              fallbacks_one_stage, fallbacks_two_stages, second_stage_used, kSeeds);
  EXPECT_GE(fallbacks_one_stage, kSeeds / 4);
  EXPECT_LE(fallbacks_two_stages, fallbacks_one_stage / 3);
  EXPECT_EQ(second_stage_used, fallbacks_one_stage - fallbacks_two_stages);
  ASSERT_GT(accepted, 0);
  std::printf("mean variance ratio %.3f over %d\n", variance_ratio / accepted, accepted);
  EXPECT_NEAR(variance_ratio / accepted, 1.0, 0.2);
}

TEST(ImportanceAdaptive, StagesAreValidatedAndZeroIsTheSingleStageSampler) {
  SamplerConfig c = importance(-1);
  EXPECT_THROW(c.validate(), lensmc::InvalidArgument);
  c.importance_adapt_stages = 11;
  EXPECT_THROW(c.validate(), lensmc::InvalidArgument);
  // With no extra stage the draws are those of the Laplace proposal alone: 200 calls at most,
  // one stage, whatever the diagnostic says.
  SkewedSize target(0.5);
  for (int seed = 0; seed < 5; ++seed) {
    Rng rng(seed);
    const ChainResult r = TemperedSampler(importance(0)).run(target, target.mode(), rng);
    EXPECT_EQ(r.importance_stages, 1) << seed;
  }
}
