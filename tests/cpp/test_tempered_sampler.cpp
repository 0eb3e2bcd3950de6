// The MCMC engine on analytic targets: the tempering schedule, recovery of known means and
// covariances within Monte-Carlo error (tolerances from the sampler's own effective sample
// size), hard-bound priors, failure flags, determinism, and an allocation-free hot loop.
// (The generator itself, lensmc::Rng, is tested in test_rng.cpp.)
//
// The statistical tests use fixed seeds, so they are deterministic; set
// LENSMC_SAMPLER_TEST_SEED=<n> to rerun them with other streams (the tolerances are meant to
// hold for any seed).
#include <gtest/gtest.h>
#include <lensmc/chain_statistics.hpp>
#include <lensmc/errors.hpp>
#include <lensmc/rng.hpp>
#include <lensmc/tempered_sampler.hpp>

#include <atomic>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <functional>
#include <limits>
#include <string>
#include <vector>

#include <Eigen/Cholesky>

#include "test_support.hpp"

// --- allocation counter -------------------------------------------------------------------
// glibc lets a program interpose malloc; everything (operator new, Eigen) goes through it.
// (Not under AddressSanitizer, which owns malloc itself.)
#if defined(__GLIBC__) && !defined(__SANITIZE_ADDRESS__)
#define LENSMC_COUNT_MALLOC 1
extern "C" void* __libc_malloc(std::size_t size);
namespace {
std::atomic<long> g_malloc_calls{0};
}
extern "C" void* malloc(std::size_t size) {
  g_malloc_calls.fetch_add(1, std::memory_order_relaxed);
  return __libc_malloc(size);
}
#endif

namespace {

using lensmc::ChainResult;
using lensmc::testing::expect_invalid_argument_naming;
using lensmc::Rng;
using lensmc::SamplerConfig;
using lensmc::SamplerKind;
using lensmc::TemperedSampler;
namespace chain_flag = lensmc::chain_flag;

constexpr double kInf = std::numeric_limits<double>::infinity();
const SamplerKind kAllKinds[] = {SamplerKind::tempered_metropolis, SamplerKind::affine_ensemble,
                                 SamplerKind::parallel_tempering};

std::uint64_t test_seed() {
  const char* text = std::getenv("LENSMC_SAMPLER_TEST_SEED");
  return text ? std::strtoull(text, nullptr, 10) : 0;
}

Rng rng_for(std::uint64_t object_id) { return Rng::for_object(1000 + test_seed(), object_id); }

/// A Gaussian log-likelihood with mean μ and covariance Σ, optionally inside box bounds.
/// It counts its calls, checks every evaluated point against its own support, and notes the
/// allocation counter at each call. Allocation-free itself.
class GaussianTarget : public lensmc::LogTarget {
 public:
  GaussianTarget(const Eigen::VectorXd& mean, const Eigen::MatrixXd& covariance)
      : mean_(mean),
        precision_(covariance.llt().solve(Eigen::MatrixXd::Identity(mean.size(), mean.size()))),
        lower_(Eigen::VectorXd::Constant(mean.size(), -kInf)),
        upper_(Eigen::VectorXd::Constant(mean.size(), kInf)),
        d_(mean.size()) {}

  void set_bounds(const Eigen::VectorXd& lower, const Eigen::VectorXd& upper) {
    lower_ = lower;
    upper_ = upper;
  }

  int dimension() const override { return static_cast<int>(mean_.size()); }
  bool in_support(const double* x) const override {
    for (int i = 0; i < dimension(); ++i)
      if (!(x[i] >= lower_[i] && x[i] <= upper_[i])) return false;
    return true;
  }
  double log_likelihood(const double* x) override {
#ifdef LENSMC_COUNT_MALLOC
    const long now = g_malloc_calls.load(std::memory_order_relaxed);
    if (calls == 0) malloc_at_first_call = now;
    malloc_at_last_call = now;
#endif
    ++calls;
    if (!in_support(x)) ++calls_outside_support;
    return gaussian(x);
  }
  /// The log-density itself, without the bookkeeping.
  double gaussian(const double* x) {
    const int n = dimension();
    for (int i = 0; i < n; ++i) d_[i] = x[i] - mean_[i];
    double q = 0.0;
    for (int i = 0; i < n; ++i) {
      double row = 0.0;
      for (int j = 0; j < n; ++j) row += precision_(i, j) * d_[j];
      q += d_[i] * row;
    }
    return -0.5 * q;
  }

  std::int64_t calls = 0;
  std::int64_t calls_outside_support = 0;
  long malloc_at_first_call = 0;
  long malloc_at_last_call = 0;

 private:
  Eigen::VectorXd mean_;
  Eigen::MatrixXd precision_;
  Eigen::VectorXd lower_, upper_;
  Eigen::VectorXd d_;
};

/// A target whose log-likelihood is replaced where `override_value` says so.
class PatchedGaussian : public GaussianTarget {
 public:
  PatchedGaussian(const Eigen::VectorXd& mean, const Eigen::MatrixXd& covariance,
                  std::function<bool(const double*)> patched, double value)
      : GaussianTarget(mean, covariance), patched_(std::move(patched)), value_(value) {}
  double log_likelihood(const double* x) override {
    const double normal = GaussianTarget::log_likelihood(x);
    return patched_(x) ? value_ : normal;
  }

 private:
  std::function<bool(const double*)> patched_;
  double value_;
};

/// A correlated 5-D Gaussian: standard deviations 0.005 … 0.3 (ellipticity- and size-like
/// posteriors, the scales the paper's 0.01 initial proposal is made for) and correlations
/// ±0.7^|i-j|, negative for every pair involving parameter 2.
struct Gaussian5D {
  Eigen::VectorXd mean = (Eigen::VectorXd(5) << 0.1, -0.2, 0.3, 1.0, -1.0).finished();
  Eigen::VectorXd sigma = (Eigen::VectorXd(5) << 0.05, 0.1, 0.2, 0.005, 0.3).finished();
  Eigen::MatrixXd covariance() const {
    Eigen::MatrixXd c(5, 5);
    for (int i = 0; i < 5; ++i)
      for (int j = 0; j < 5; ++j)
        c(i, j) = sigma[i] * sigma[j] * std::pow(0.7, std::abs(i - j)) *
                  (((i == 2) != (j == 2)) ? -1 : 1);
    return c;
  }
};

/// Check a result against a known mean and covariance within Monte-Carlo error: the mean of
/// parameter i within 4.5 σ_i / √ESS_i; the covariance within 5 standard errors of a sample
/// covariance, √((Σ_ii Σ_jj + Σ_ij²) / ESS), with the smallest ESS of the two parameters.
/// (Both use the sampler's own ESS: if it overstates the ESS the test gets stricter.)
void expect_recovers(const ChainResult& r, const Eigen::VectorXd& mean,
                     const Eigen::MatrixXd& cov, double min_ess, const std::string& label) {
  ASSERT_TRUE(r.ok()) << label << ": " << lensmc::describe_chain_flags(r.flags);
  const int n = static_cast<int>(mean.size());
  for (int i = 0; i < n; ++i) {
    const double ess = r.effective_sample_size[i];
    EXPECT_GT(ess, min_ess) << label << ": ESS of parameter " << i;
    EXPECT_NEAR(r.mean[i], mean[i], 4.5 * std::sqrt(cov(i, i) / ess)) << label << ": mean " << i;
    for (int j = 0; j < n; ++j) {
      const double ess_ij = std::min(ess, r.effective_sample_size[j]);
      const double se = std::sqrt((cov(i, i) * cov(j, j) + cov(i, j) * cov(i, j)) / ess_ij);
      EXPECT_NEAR(r.covariance(i, j), cov(i, j), 5.0 * se) << label << ": covariance " << i << j;
    }
  }
}

bool same_bits(const Eigen::MatrixXd& a, const Eigen::MatrixXd& b) {
  // An empty matrix has a null data(), which memcmp must not be given even for 0 bytes.
  return a.rows() == b.rows() && a.cols() == b.cols() &&
         (a.size() == 0 || std::memcmp(a.data(), b.data(), sizeof(double) * a.size()) == 0);
}
bool same_bits(double a, double b) { return std::memcmp(&a, &b, sizeof a) == 0; }

void expect_bit_identical(const ChainResult& a, const ChainResult& b) {
  EXPECT_EQ(a.flags, b.flags);
  EXPECT_TRUE(same_bits(a.chain, b.chain));
  EXPECT_TRUE(same_bits(a.chain_log_likelihood, b.chain_log_likelihood));
  EXPECT_TRUE(same_bits(a.mean, b.mean));
  EXPECT_TRUE(same_bits(a.covariance, b.covariance));
  EXPECT_TRUE(same_bits(a.autocorrelation_time, b.autocorrelation_time));
  EXPECT_TRUE(same_bits(a.effective_sample_size, b.effective_sample_size));
  EXPECT_TRUE(same_bits(a.best_point, b.best_point));
  EXPECT_TRUE(same_bits(a.best_log_likelihood, b.best_log_likelihood));
  EXPECT_TRUE(same_bits(a.proposal_covariance, b.proposal_covariance));
  EXPECT_TRUE(same_bits(a.acceptance_rate, b.acceptance_rate));
  EXPECT_TRUE(same_bits(a.overall_acceptance_rate, b.overall_acceptance_rate));
  EXPECT_TRUE(same_bits(a.swap_acceptance_rate, b.swap_acceptance_rate));
  EXPECT_EQ(a.likelihood_calls, b.likelihood_calls);
  EXPECT_EQ(a.invalid_likelihood_calls, b.invalid_likelihood_calls);
}

double normal_pdf(double x) { return std::exp(-0.5 * x * x) / std::sqrt(2.0 * M_PI); }
double normal_cdf(double x) { return 0.5 * std::erfc(-x / std::sqrt(2.0)); }

// ============================================================================================
// Configuration

TEST(TemperedSampler, DefaultsAreThePapers) {
  const SamplerConfig c;
  EXPECT_EQ(c.kind, SamplerKind::tempered_metropolis);
  EXPECT_EQ(c.burn_in, 500);
  EXPECT_EQ(c.samples, 200);
  EXPECT_EQ(c.heat, 10.0);
  EXPECT_EQ(c.cool_steps, 100);
  EXPECT_EQ(c.adapt_every, 100);
  EXPECT_EQ(c.initial_scale, 0.01);
  EXPECT_EQ(c.proposal_scale, 2.4);
  EXPECT_EQ(c.ensemble_stretch, 2.0);
  EXPECT_NO_THROW(c.validate());
  EXPECT_STREQ(lensmc::to_string(SamplerKind::parallel_tempering), "parallel_tempering");
}

TEST(TemperedSampler, TemperingScheduleIsThePapers) {
  const SamplerConfig c;
  EXPECT_EQ(c.temperature(0), 1e10);  // T_0 = 10^f_heat
  EXPECT_EQ(c.temperature(50), 1e5);
  EXPECT_DOUBLE_EQ(c.temperature(99), std::pow(10.0, 0.1));
  EXPECT_EQ(c.temperature(100), 1.0);  // T_{t_cool} = 1
  EXPECT_EQ(c.temperature(499), 1.0);
  for (int t = 1; t <= 100; ++t) EXPECT_LT(c.temperature(t), c.temperature(t - 1)) << t;
  SamplerConfig cold;
  cold.heat = 0.0;
  EXPECT_EQ(cold.temperature(0), 1.0);
}

TEST(TemperedSampler, InvalidConfigThrowsNamingTheField) {
  const std::vector<std::pair<std::function<void(SamplerConfig&)>, std::string>> cases = {
      {[](SamplerConfig& c) { c.kind = static_cast<SamplerKind>(7); }, "kind"},
      {[](SamplerConfig& c) { c.burn_in = -1; }, "burn_in"},
      {[](SamplerConfig& c) { c.samples = 1; }, "samples"},
      {[](SamplerConfig& c) { c.heat = -1; }, "heat"},
      {[](SamplerConfig& c) { c.heat = std::nan(""); }, "heat"},
      {[](SamplerConfig& c) { c.cool_steps = 501; }, "cool_steps"},
      {[](SamplerConfig& c) { c.adapt_every = 1; }, "adapt_every"},
      {[](SamplerConfig& c) { c.initial_scale = 0; }, "initial_scale"},
      {[](SamplerConfig& c) { c.initial_scales = Eigen::Vector2d(0.1, -0.1); }, "initial_scales"},
      {[](SamplerConfig& c) { c.proposal_scale = 0; }, "proposal_scale"},
      {[](SamplerConfig& c) { c.min_scale_fraction = 0; }, "min_scale_fraction"},
      {[](SamplerConfig& c) { c.ensemble_walkers = 1; }, "ensemble_walkers"},
      {[](SamplerConfig& c) { c.ensemble_stretch = 1.0; }, "ensemble_stretch"},
      {[](SamplerConfig& c) { c.pt_temperatures = 0; }, "pt_temperatures"},
      {[](SamplerConfig& c) { c.pt_ladder_ratio = 1.0; }, "pt_ladder_ratio"},
      {[](SamplerConfig& c) { c.pt_swap_interval = 0; }, "pt_swap_interval"},
  };
  for (const auto& [mutate, name] : cases) {
    SamplerConfig c;
    mutate(c);
    expect_invalid_argument_naming([&] { TemperedSampler sampler(c); }, name);
  }
  // cool_steps > burn_in matters only for the tempered kind.
  SamplerConfig ensemble;
  ensemble.kind = SamplerKind::affine_ensemble;
  ensemble.burn_in = 50;
  EXPECT_NO_THROW(TemperedSampler{ensemble});
}

TEST(TemperedSampler, BadRunArgumentsThrowNamingTheArgument) {
  const Gaussian5D g;
  GaussianTarget target(g.mean, g.covariance());
  Rng rng = rng_for(2);
  expect_invalid_argument_naming(
      [&] { TemperedSampler().run(target, Eigen::VectorXd::Zero(4), rng); }, "start");
  SamplerConfig scales;
  scales.initial_scales = Eigen::VectorXd::Constant(3, 0.01);
  expect_invalid_argument_naming([&] { TemperedSampler(scales).run(target, g.mean, rng); },
                                 "initial_scales");
  SamplerConfig few;
  few.kind = SamplerKind::affine_ensemble;
  few.ensemble_walkers = 5;  // must exceed the 5 parameters
  expect_invalid_argument_naming([&] { TemperedSampler(few).run(target, g.mean, rng); },
                                 "ensemble_walkers");
  EXPECT_EQ(target.calls, 0);
}

// ============================================================================================
// Recovery of known distributions

// The widths span a factor 60 with strong correlations: the paper's 500 burn-in steps leave
// the proposal only partly adapted to that (ESS 6 … 560 of 20000 over seeds: unbiased but
// too noisy to test tightly), 1000 are enough; 2000 make the test robust.
TEST(TemperedSampler, RecoversCorrelatedGaussian5D) {
  const Gaussian5D g;
  GaussianTarget target(g.mean, g.covariance());
  SamplerConfig c;
  c.samples = 20000;
  c.burn_in = 2000;
  Rng rng = rng_for(3);
  const ChainResult r = TemperedSampler(c).run(target, g.mean, rng);
  expect_recovers(r, g.mean, g.covariance(), 50, "tempered_metropolis");
  // The adapted proposal gives a healthy random walk, neither frozen nor reckless.
  EXPECT_GT(r.acceptance_rate, 0.15);
  EXPECT_LT(r.acceptance_rate, 0.6);
  EXPECT_EQ(r.likelihood_calls, 1 + c.burn_in + c.samples);  // unbounded: every proposal evaluated
}

// The burn-in really is hot: at T ≥ 10^5 (the first 50 steps) a 20-D Gaussian of width 1e-3
// is flat on the scale of the 0.01 proposal, so every move is accepted and the 50th proposal
// lies a random walk of 50 steps away, 0.01 √50 χ_20 ≈ 0.3 from the start. At T = 1 the same
// moves (ΔlnL ≈ -1000) are all rejected and proposals stay 0.01 χ_20 ≈ 0.045 away.
TEST(TemperedSampler, BurnInStartsHot) {
  class Recorder : public GaussianTarget {
   public:
    using GaussianTarget::GaussianTarget;
    double log_likelihood(const double* x) override {
      if (calls == 50) point_51.assign(x, x + dimension());  // call 1 is the start
      return GaussianTarget::log_likelihood(x);
    }
    std::vector<double> point_51;
  };
  auto distance_of_51st_evaluation = [](double heat) {
    Recorder target(Eigen::VectorXd::Zero(20), Eigen::MatrixXd::Identity(20, 20) * 1e-6);
    SamplerConfig c;
    c.heat = heat;
    Rng rng = rng_for(20);
    TemperedSampler(c).run(target, Eigen::VectorXd::Zero(20), rng);
    return Eigen::Map<const Eigen::VectorXd>(target.point_51.data(), 20).norm();
  };
  EXPECT_GT(distance_of_51st_evaluation(10.0), 0.15);
  EXPECT_LT(distance_of_51st_evaluation(0.0), 0.1);
}

// Standard deviations 1e-3 and 10 with correlation 0.5: the 0.01 initial proposal is 10× too
// wide for one and 1000× too narrow for the other. The adaptation has to grow one direction
// by orders of magnitude (about ×4 per re-estimate), so this needs a longer burn-in than the
// paper's 500 (whose posteriors are within a factor of a few of the initial scale).
TEST(TemperedSampler, RecoversGaussianWithVeryDifferentScales) {
  const Eigen::Vector2d mean(0.0, 5.0);
  Eigen::Matrix2d cov;
  cov << 1e-6, 0.5 * 1e-3 * 10, 0.5 * 1e-3 * 10, 100.0;
  GaussianTarget target(mean, cov);
  SamplerConfig c;
  c.samples = 20000;
  c.burn_in = 2000;
  Rng rng = rng_for(4);
  expect_recovers(TemperedSampler(c).run(target, mean, rng), mean, cov, 200, "metropolis");
  // The affine-invariant ensemble needs no tuning for this at all.
  c.kind = SamplerKind::affine_ensemble;
  c.burn_in = 500;
  Rng rng2 = rng_for(5);
  expect_recovers(TemperedSampler(c).run(target, mean, rng2), mean, cov, 200, "ensemble");
}

TEST(AffineEnsembleSampler, RecoversCorrelatedGaussian5D) {
  const Gaussian5D g;
  GaussianTarget target(g.mean, g.covariance());
  SamplerConfig c;
  c.kind = SamplerKind::affine_ensemble;
  c.samples = 20000;
  Rng rng = rng_for(6);
  const ChainResult r = TemperedSampler(c).run(target, g.mean, rng);
  expect_recovers(r, g.mean, g.covariance(), 50, "affine_ensemble");
  EXPECT_TRUE(r.proposal_covariance.size() == 0);
  // 12 walkers (2λ + 2); burn-in of 500 sweeps plus ceil(20000 / 12) kept sweeps, plus
  // one evaluation for each walker's start.
  EXPECT_EQ(r.likelihood_calls, 12 + 12 * (500 + (20000 + 11) / 12));
}

TEST(ParallelTemperingSampler, RecoversCorrelatedGaussian5D) {
  const Gaussian5D g;
  GaussianTarget target(g.mean, g.covariance());
  SamplerConfig c;
  c.kind = SamplerKind::parallel_tempering;
  c.samples = 20000;
  Rng rng = rng_for(7);
  const ChainResult r = TemperedSampler(c).run(target, g.mean, rng);
  expect_recovers(r, g.mean, g.covariance(), 100, "parallel_tempering");
  EXPECT_GT(r.swap_acceptance_rate, 0.1);
  EXPECT_EQ(r.likelihood_calls, 1 + 4 * (500 + 20000));
}

// Two well separated modes, 0.5 N(-8, 1) + 0.5 N(8, 1): the barrier between them is 31 in
// ln L. A T = 1 random walk started in one mode stays there; at the ladder's T = 8 rung the
// barrier is 4, which it crosses freely, and swaps bring the other mode down, so the T = 1
// chain holds both in equal shares.
TEST(ParallelTemperingSampler, MixesBetweenSeparatedModes) {
  class Bimodal : public lensmc::LogTarget {
   public:
    int dimension() const override { return 1; }
    bool in_support(const double*) const override { return true; }
    double log_likelihood(const double* x) override {
      const double a = -0.5 * (x[0] + 8) * (x[0] + 8), b = -0.5 * (x[0] - 8) * (x[0] - 8);
      const double top = std::max(a, b);
      return top + std::log(std::exp(a - top) + std::exp(b - top));
    }
  } target;
  SamplerConfig c;
  c.kind = SamplerKind::parallel_tempering;
  c.samples = 20000;
  c.keep_chain = true;
  Rng rng = rng_for(8);
  const ChainResult r = TemperedSampler(c).run(target, Eigen::VectorXd::Constant(1, -8.0), rng);
  ASSERT_TRUE(r.ok());
  int crossings = 0;
  for (int s = 1; s < c.samples; ++s) crossings += (r.chain(s, 0) > 0) != (r.chain(s - 1, 0) > 0);
  EXPECT_GT(crossings, 1000);  // about 8000 in practice
  // The mode indicator's share, within 4.5 of its own Monte-Carlo errors √(1/4 / ESS).
  const Eigen::VectorXd in_right_mode = (r.chain.col(0).array() > 0).cast<double>();
  const double ess = c.samples / lensmc::autocorrelation_time(in_right_mode);
  EXPECT_GT(ess, 100);
  EXPECT_NEAR(in_right_mode.mean(), 0.5, 4.5 * std::sqrt(0.25 / ess));
  EXPECT_NEAR(r.covariance(0, 0), 65.0, 5.0);  // 1 + 8²
  EXPECT_GT(r.swap_acceptance_rate, 0.3);

  c.kind = SamplerKind::tempered_metropolis;
  c.heat = 0.0;  // no tempering: the plain adaptive random walk does not cross
  Rng rng2 = rng_for(8);
  const ChainResult stuck =
      TemperedSampler(c).run(target, Eigen::VectorXd::Constant(1, -8.0), rng2);
  int plain_crossings = 0;
  for (int s = 1; s < c.samples; ++s)
    plain_crossings += (stuck.chain(s, 0) > 0) != (stuck.chain(s - 1, 0) > 0);
  EXPECT_LT(plain_crossings, 10);  // 0 for almost every seed; a rare long jump makes 1
}

// N(0, 1) truncated to [0.5, 3] by hard bounds: mean (φ(α) - φ(β)) / Z and variance
// 1 + (α φ(α) - β φ(β)) / Z - mean², Z = Φ(β) - Φ(α).
TEST(TemperedSampler, HardBoundsGiveTheTruncatedGaussian) {
  const double alpha = 0.5, beta = 3.0;
  const double z = normal_cdf(beta) - normal_cdf(alpha);
  const double mean = (normal_pdf(alpha) - normal_pdf(beta)) / z;
  const double var = 1.0 + (alpha * normal_pdf(alpha) - beta * normal_pdf(beta)) / z - mean * mean;
  for (SamplerKind kind : kAllKinds) {
    const std::string label = lensmc::to_string(kind);
    GaussianTarget target(Eigen::VectorXd::Zero(1), Eigen::MatrixXd::Identity(1, 1));
    target.set_bounds(Eigen::VectorXd::Constant(1, alpha), Eigen::VectorXd::Constant(1, beta));
    SamplerConfig c;
    c.kind = kind;
    c.samples = 20000;
    c.keep_chain = true;
    Rng rng = rng_for(9);
    const ChainResult r = TemperedSampler(c).run(target, Eigen::VectorXd::Constant(1, 1.0), rng);
    ASSERT_TRUE(r.ok()) << label;
    EXPECT_GE(r.chain.minCoeff(), alpha) << label;
    EXPECT_LE(r.chain.maxCoeff(), beta) << label;
    const double ess = r.effective_sample_size[0];
    EXPECT_GT(ess, 200) << label;
    EXPECT_NEAR(r.mean[0], mean, 4.5 * std::sqrt(var / ess)) << label;
    // Var of a sample variance ≈ (μ4 - σ⁴)/N; μ4 of this truncated normal is below 3σ⁴.
    EXPECT_NEAR(r.covariance(0, 0), var, 5.0 * std::sqrt(2.0 * var * var / ess)) << label;
    EXPECT_EQ(target.calls_outside_support, 0) << label;
  }
}

// ============================================================================================
// Support, invalid likelihoods and failure flags

TEST(TemperedSampler, NeverEvaluatesOutsideTheSupport) {
  for (SamplerKind kind : kAllKinds) {
    const std::string label = lensmc::to_string(kind);
    // Half of N(0, 1) cut off at 0: near the edge, many proposals fall outside.
    GaussianTarget target(Eigen::VectorXd::Zero(2), Eigen::MatrixXd::Identity(2, 2));
    target.set_bounds(Eigen::Vector2d(0.0, -kInf), Eigen::Vector2d(kInf, kInf));
    SamplerConfig c;
    c.kind = kind;
    Rng rng = rng_for(10);
    const ChainResult r = TemperedSampler(c).run(target, Eigen::Vector2d(0.05, 0.0), rng);
    ASSERT_TRUE(r.ok()) << label;
    EXPECT_EQ(target.calls_outside_support, 0) << label;
    EXPECT_EQ(r.likelihood_calls, target.calls) << label;
    if (kind == SamplerKind::tempered_metropolis) {
      // Fewer evaluations than the 1 + 500 + 200 proposals: the others were outside.
      EXPECT_LT(r.likelihood_calls, 1 + c.burn_in + c.samples);
      EXPECT_GT(r.likelihood_calls, (1 + c.burn_in + c.samples) / 3);
    }
  }
}

TEST(TemperedSampler, MinusInfinityLikelihoodIsRejected) {
  // ln L = -inf for x > 0.5 although the prior allows it: the chain is N(0, 1) cut at 0.5,
  // whose mean is -φ(0.5) / Φ(0.5).
  const double mean = -normal_pdf(0.5) / normal_cdf(0.5);
  for (SamplerKind kind : kAllKinds) {
    const std::string label = lensmc::to_string(kind);
    PatchedGaussian target(Eigen::VectorXd::Zero(1), Eigen::MatrixXd::Identity(1, 1),
                           [](const double* x) { return x[0] > 0.5; }, -kInf);
    SamplerConfig c;
    c.kind = kind;
    c.samples = 20000;
    c.keep_chain = true;
    Rng rng = rng_for(11);
    const ChainResult r = TemperedSampler(c).run(target, Eigen::VectorXd::Zero(1), rng);
    ASSERT_TRUE(r.ok()) << label << ": " << lensmc::describe_chain_flags(r.flags);
    EXPECT_EQ(r.flags & chain_flag::likelihood_not_finite, 0u) << label;
    EXPECT_LE(r.chain.maxCoeff(), 0.5) << label;
    EXPECT_GT(r.invalid_likelihood_calls, 0) << label;
    EXPECT_TRUE(std::isfinite(r.best_log_likelihood));
    EXPECT_NEAR(r.mean[0], mean, 4.5 * std::sqrt(1.0 / r.effective_sample_size[0])) << label;
  }
}

TEST(TemperedSampler, NaNLikelihoodIsRejectedAndFlagged) {
  for (SamplerKind kind : kAllKinds) {
    const std::string label = lensmc::to_string(kind);
    PatchedGaussian target(Eigen::VectorXd::Zero(1), Eigen::MatrixXd::Identity(1, 1),
                           [](const double* x) { return x[0] > 0.5; }, std::nan(""));
    SamplerConfig c;
    c.kind = kind;
    c.keep_chain = true;
    Rng rng = rng_for(12);
    const ChainResult r = TemperedSampler(c).run(target, Eigen::VectorXd::Zero(1), rng);
    EXPECT_TRUE(r.ok()) << label;
    EXPECT_NE(r.flags & chain_flag::likelihood_not_finite, 0u) << label;
    EXPECT_LE(r.chain.maxCoeff(), 0.5) << label;
    EXPECT_TRUE(r.chain_log_likelihood.allFinite()) << label;
    EXPECT_TRUE(r.mean.allFinite() && r.covariance.allFinite()) << label;
    EXPECT_TRUE(r.autocorrelation_time.allFinite()) << label;
  }
}

TEST(TemperedSampler, AllInvalidLikelihoodIsAFlaggedFailureNotAnException) {
  for (SamplerKind kind : kAllKinds) {
    const std::string label = lensmc::to_string(kind);
    PatchedGaussian target(Eigen::VectorXd::Zero(2), Eigen::MatrixXd::Identity(2, 2),
                           [](const double*) { return true; }, -kInf);
    SamplerConfig c;
    c.kind = kind;
    Rng rng = rng_for(13);
    ChainResult r;
    ASSERT_NO_THROW(r = TemperedSampler(c).run(target, Eigen::Vector2d(0.1, 0.2), rng));
    EXPECT_FALSE(r.ok()) << label;
    EXPECT_NE(r.flags & chain_flag::no_finite_likelihood, 0u) << label;
    EXPECT_NE(r.flags & chain_flag::start_likelihood_invalid, 0u) << label;
    EXPECT_EQ(r.likelihood_calls, target.calls) << label;
    EXPECT_EQ(r.invalid_likelihood_calls, r.likelihood_calls) << label;
    EXPECT_EQ(r.best_log_likelihood, -kInf) << label;
    EXPECT_TRUE(r.mean.array().isNaN().all()) << label;  // NaN, but flagged
    EXPECT_EQ(r.best_point, Eigen::Vector2d(0.1, 0.2)) << label;
  }
}

TEST(TemperedSampler, StartOutsideSupportOrNotFiniteIsFlaggedWithoutEvaluation) {
  for (SamplerKind kind : kAllKinds) {
    const std::string label = lensmc::to_string(kind);
    GaussianTarget target(Eigen::VectorXd::Zero(2), Eigen::MatrixXd::Identity(2, 2));
    target.set_bounds(Eigen::Vector2d(-1, -1), Eigen::Vector2d(1, 1));
    SamplerConfig c;
    c.kind = kind;
    Rng rng = rng_for(14);
    const ChainResult outside = TemperedSampler(c).run(target, Eigen::Vector2d(1.5, 0.0), rng);
    EXPECT_EQ(outside.flags, chain_flag::start_outside_support) << label;
    EXPECT_FALSE(outside.ok());
    EXPECT_EQ(outside.likelihood_calls, 0);
    const ChainResult nan = TemperedSampler(c).run(target, Eigen::Vector2d(std::nan(""), 0.0), rng);
    EXPECT_EQ(nan.flags, chain_flag::start_not_finite) << label;
    EXPECT_EQ(target.calls, 0) << label;
    EXPECT_EQ(lensmc::describe_chain_flags(outside.flags | chain_flag::stuck),
              "start_outside_support,stuck");
  }
}

// The optimiser handed over a point where the model failed: the chain moves off it.
TEST(TemperedSampler, InvalidStartLikelihoodIsAWarningAndTheChainRecovers) {
  const Eigen::Vector2d start(0.3, -0.2);
  for (SamplerKind kind : kAllKinds) {
    const std::string label = lensmc::to_string(kind);
    PatchedGaussian target(Eigen::VectorXd::Zero(2), Eigen::MatrixXd::Identity(2, 2) * 0.01,
                           [start](const double* x) {
                             return x[0] == start[0] && x[1] == start[1];
                           },
                           -kInf);
    SamplerConfig c;
    c.kind = kind;
    c.samples = 5000;
    Rng rng = rng_for(15);
    const ChainResult r = TemperedSampler(c).run(target, start, rng);
    EXPECT_TRUE(r.ok()) << label;
    EXPECT_NE(r.flags & chain_flag::start_likelihood_invalid, 0u) << label;
    for (int i = 0; i < 2; ++i)
      EXPECT_NEAR(r.mean[i], 0.0, 4.5 * 0.1 / std::sqrt(r.effective_sample_size[i])) << label;
  }
}

// A chain that cannot move is flagged "stuck" rather than returning a zero covariance
// (which would give an infinite shear weight).
TEST(TemperedSampler, ChainThatNeverMovesIsFlaggedStuck) {
  // Only the start itself has a finite likelihood.
  PatchedGaussian target(Eigen::VectorXd::Zero(1), Eigen::MatrixXd::Identity(1, 1),
                         [](const double* x) { return x[0] != 0.25; }, -kInf);
  Rng rng = rng_for(16);
  const ChainResult r = TemperedSampler().run(target, Eigen::VectorXd::Constant(1, 0.25), rng);
  EXPECT_FALSE(r.ok());
  EXPECT_NE(r.flags & chain_flag::stuck, 0u);
  EXPECT_NE(r.flags & chain_flag::proposal_fallback, 0u);
  EXPECT_EQ(r.mean[0], 0.25);
  EXPECT_EQ(r.acceptance_rate, 0.0);
  EXPECT_EQ(r.effective_sample_size[0], 1.0);
}

// ============================================================================================
// Outputs, determinism, allocation

TEST(TemperedSampler, BestPointIsTheMaximumEvaluated) {
  const Gaussian5D g;
  for (SamplerKind kind : kAllKinds) {
    const std::string label = lensmc::to_string(kind);
    GaussianTarget target(g.mean, g.covariance());
    const Eigen::VectorXd start = g.mean + 2.0 * g.sigma;
    SamplerConfig c;
    c.kind = kind;
    c.keep_chain = true;
    Rng rng = rng_for(17);
    const ChainResult r = TemperedSampler(c).run(target, start, rng);
    ASSERT_TRUE(r.ok()) << label;
    EXPECT_EQ(r.best_log_likelihood, target.gaussian(r.best_point.data())) << label;
    EXPECT_GE(r.best_log_likelihood, target.gaussian(start.data())) << label;
    EXPECT_GE(r.best_log_likelihood, r.chain_log_likelihood.maxCoeff()) << label;
    EXPECT_LE(r.best_log_likelihood, 0.0) << label;
  }
}

TEST(TemperedSampler, KeptChainIsConsistentWithTheStatistics) {
  const Gaussian5D g;
  for (SamplerKind kind : kAllKinds) {
    const std::string label = lensmc::to_string(kind);
    GaussianTarget target(g.mean, g.covariance());
    SamplerConfig c;
    c.kind = kind;
    c.keep_chain = true;
    Rng rng = rng_for(18);
    const ChainResult r = TemperedSampler(c).run(target, g.mean, rng);
    ASSERT_EQ(r.chain.rows(), c.samples) << label;
    ASSERT_EQ(r.chain.cols(), 5) << label;
    for (int s = 0; s < c.samples; ++s)
      ASSERT_EQ(r.chain_log_likelihood[s], target.gaussian(r.chain.row(s).eval().data())) << label;
    EXPECT_TRUE(same_bits(r.mean, lensmc::chain_mean(r.chain))) << label;
    EXPECT_TRUE(same_bits(r.covariance, lensmc::chain_covariance(r.chain))) << label;
    const int stride = kind == SamplerKind::affine_ensemble ? 12 : 1;
    EXPECT_TRUE(same_bits(r.autocorrelation_time, lensmc::autocorrelation_times(r.chain, stride)));
    EXPECT_GT(r.acceptance_rate, 0.0) << label;
    EXPECT_GT(r.overall_acceptance_rate, 0.0) << label;

    // Without keep_chain the same run gives the same statistics and no chain.
    c.keep_chain = false;
    Rng again = rng_for(18);
    const ChainResult lean = TemperedSampler(c).run(target, g.mean, again);
    EXPECT_EQ(lean.chain.size(), 0) << label;
    EXPECT_EQ(lean.chain_log_likelihood.size(), 0) << label;
    EXPECT_TRUE(same_bits(lean.mean, r.mean)) << label;
  }
}

TEST(TemperedSampler, SameSeedIsBitIdenticalOtherObjectsDiffer) {
  const Gaussian5D g;
  for (SamplerKind kind : kAllKinds) {
    SCOPED_TRACE(lensmc::to_string(kind));
    SamplerConfig c;
    c.kind = kind;
    c.keep_chain = true;
    const TemperedSampler sampler(c);
    const Eigen::MatrixXd cov = g.covariance();
    GaussianTarget t1(g.mean, cov), t2(g.mean, cov), t3(g.mean, cov);
    Rng a = Rng::for_object(42, 7), b = Rng::for_object(42, 7), other = Rng::for_object(42, 8);
    const ChainResult ra = sampler.run(t1, g.mean, a);
    const ChainResult rb = sampler.run(t2, g.mean, b);
    expect_bit_identical(ra, rb);
    EXPECT_TRUE(a == b);  // and the streams were consumed identically
    const ChainResult rc = sampler.run(t3, g.mean, other);
    EXPECT_FALSE(same_bits(ra.chain, rc.chain));
    EXPECT_FALSE(same_bits(ra.mean, rc.mean));
  }
}

TEST(TemperedSampler, HotLoopDoesNotAllocate) {
#ifndef LENSMC_COUNT_MALLOC
  GTEST_SKIP() << "malloc interposition needs glibc";
#else
  const Gaussian5D g;
  for (SamplerKind kind : kAllKinds) {
    const std::string label = lensmc::to_string(kind);
    GaussianTarget target(g.mean, g.covariance());
    SamplerConfig c;
    c.kind = kind;
    c.keep_chain = true;
    Rng rng = rng_for(19);
    const long before = g_malloc_calls.load();
    const ChainResult r = TemperedSampler(c).run(target, g.mean, rng);
    ASSERT_TRUE(r.ok()) << label;
    // Nothing is allocated between the first likelihood call and the last (burn-in,
    // re-estimates of the proposal, swaps, kept phase) ...
    EXPECT_EQ(target.malloc_at_last_call, target.malloc_at_first_call) << label;
    // ... and the counter does work: the set-up before the first call allocates.
    EXPECT_GT(target.malloc_at_first_call, before) << label;
  }
#endif
}

}  // namespace
