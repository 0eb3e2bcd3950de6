// The stages of measure_group one at a time (cpp/src/measure_stages.hpp): the fit layout,
// the start point, the pre-optimisation and its bulge-mode swap, the sampling stage and the
// summary, each from explicit inputs. Simulations: a Gaussian PSF, 32-pixel stamps of 0.1"
// pixels, Gaussian noise from lensmc::Rng; the likelihood is this library's (matched model).
#include <gtest/gtest.h>
#include <lensmc/galaxy_renderer.hpp>
#include <lensmc/likelihood.hpp>
#include <lensmc/measure.hpp>
#include <lensmc/parameters.hpp>
#include <lensmc/rng.hpp>

#include <algorithm>
#include <cmath>
#include <memory>
#include <vector>

#include "../../cpp/src/measure_stages.hpp"
#include "test_support.hpp"

namespace d = lensmc::detail;
namespace param = lensmc::param;
using lensmc::GalaxyParams;
using lensmc::Likelihood;
using lensmc::MeasureConfig;
using lensmc::ObjectMeasurement;
using Eigen::VectorXd;

namespace {

constexpr int kStamp = 32;
constexpr double kPixel = 0.1;  // arcsec
constexpr double kSigma = 1.0;  // pixel noise

std::shared_ptr<const lensmc::TemplateBank> bank() { return lensmc::testing::shared_bank(); }

/// A round Gaussian PSF of σ = 0.08" on the ×3 grid, built once.
std::shared_ptr<const lensmc::PSFConvolver> convolver() {
  static const auto c = lensmc::testing::round_gaussian_convolver(kStamp, kPixel);
  return c;
}


using Galaxy = lensmc::testing::StampGalaxy;

/// A likelihood of one noisy exposure of `galaxies`.
std::unique_ptr<Likelihood> simulate(const std::vector<Galaxy>& galaxies, std::uint64_t seed) {
  return lensmc::testing::simulate_likelihood(galaxies, seed, convolver(), kPixel, kSigma);
}

const Galaxy kDisc{{0.2, -0.1, 0.35, 0.03, -0.02}, 1000.0, 100.0, {kStamp / 2, kStamp / 2}};

std::vector<Galaxy> pair() {
  // 1" apart: the wings overlap.
  Galaxy a{{0.1, 0.15, 0.3, 0.0, 0.0}, 1200.0, 100.0, {11.0, 16.0}};
  Galaxy b{{-0.2, 0.0, 0.25, 0.0, 0.0}, 1000.0, 0.0, {21.0, 16.5}};
  return {a, b};
}

void expect_inside(const d::ParameterBox& box, const VectorXd& x, int stride, double e_max) {
  for (Eigen::Index i = 0; i < x.size(); ++i) {
    EXPECT_GE(x[i], box.lower[i]) << i;
    EXPECT_LE(x[i], box.upper[i]) << i;
  }
  for (Eigen::Index o = 0; o < x.size(); o += stride)
    EXPECT_LT(std::hypot(x[o + param::e1], x[o + param::e2]), e_max);
}

}  // namespace

TEST(MeasureStages, LayoutOfOneObjectAndOfAGroup) {
  auto one = simulate({kDisc}, 1);
  lensmc::LikelihoodWorkspace ws1(*one);
  const d::FitLayout single(*one, ws1);
  EXPECT_EQ(single.stride(), param::marginal_stride);
  EXPECT_EQ(single.size(), 5);
  EXPECT_FALSE(single.samples_fluxes());

  auto two = simulate(pair(), 2);
  lensmc::LikelihoodWorkspace ws2(*two);
  d::FitLayout joint(*two, ws2);
  EXPECT_EQ(joint.stride(), param::joint_stride);
  EXPECT_EQ(joint.size(), 14);
  EXPECT_TRUE(joint.samples_fluxes());
  EXPECT_EQ(joint.target().dimension(), 14);
  const std::vector<bool> free = joint.offsets_and_fluxes();
  for (int k = 0; k < 2; ++k)
    for (int i = 0; i < param::joint_stride; ++i)
      EXPECT_EQ(free[k * 7 + i], i == param::du || i == param::dv || i == param::flux_disc ||
                                     i == param::flux_bulge)
          << k << " " << i;
}

TEST(MeasureStages, StartIsCircularAtNominalSizeAndPosition) {
  MeasureConfig config;
  config.initial_re = 0.45;
  auto one = simulate({kDisc}, 3);
  lensmc::LikelihoodWorkspace ws(*one);
  const d::FitLayout layout(*one, ws);
  const d::StartPoint start = d::start_point(layout, config);
  VectorXd expected(5);
  expected << 0.0, 0.0, 0.45, 0.0, 0.0;
  EXPECT_EQ(start.x, expected);
  const lensmc::Prior& p = one->prior();
  VectorXd lower(5), upper(5);
  lower << -p.e_max, -p.e_max, p.re_min, -p.offset_max, -p.offset_max;
  upper << p.e_max, p.e_max, p.re_max, p.offset_max, p.offset_max;
  EXPECT_EQ(start.box.lower, lower);
  EXPECT_EQ(start.box.upper, upper);
  EXPECT_TRUE((start.box.step.array() > 0).all());
}

TEST(MeasureStages, GroupStartHasEachObjectsLinearFluxes) {
  MeasureConfig config;
  auto two = simulate(pair(), 4);
  lensmc::LikelihoodWorkspace ws(*two);
  const d::FitLayout layout(*two, ws);
  const d::StartPoint start = d::start_point(layout, config);
  ASSERT_EQ(start.x.size(), 14);
  const std::vector<Galaxy> truth = pair();
  for (int k = 0; k < 2; ++k) {
    const int o = 7 * k;
    EXPECT_EQ(start.x[o + param::e1], 0.0);
    EXPECT_EQ(start.x[o + param::e2], 0.0);
    EXPECT_EQ(start.x[o + param::re], config.initial_re);
    EXPECT_EQ(start.x[o + param::du], 0.0);
    EXPECT_EQ(start.x[o + param::dv], 0.0);
    // Each object's own linear fit of the circular start model, nudged up by half its 1σ
    // flux error (so that neither component starts on the flux_min bound).
    const GalaxyParams circular{0.0, 0.0, config.initial_re, 0.0, 0.0};
    const lensmc::FluxNormalEquations eq = two->normal_equations(circular, ws, k);
    const lensmc::FluxSolution alone = lensmc::solve_fluxes(eq);
    const double sigma = 1.0 / std::sqrt(eq.fisher[0][0]);
    EXPECT_DOUBLE_EQ(start.x[o + param::flux_disc], std::max(alone.flux[0], 0.0) + 0.5 * sigma);
    EXPECT_DOUBLE_EQ(start.x[o + param::flux_bulge], std::max(alone.flux[1], 0.0) + 0.5 * sigma);
    // A rough total: the fit alone takes in some of the neighbour's light.
    const double total = start.x[o + param::flux_disc] + start.x[o + param::flux_bulge];
    const double true_total = truth[k].flux_disc + truth[k].flux_bulge;
    EXPECT_GT(total, 0.5 * true_total) << k;
    EXPECT_LT(total, 2.0 * true_total) << k;
    for (int i : {param::flux_disc, param::flux_bulge}) {
      EXPECT_EQ(start.box.lower[o + i], two->prior().flux_min);
      EXPECT_EQ(start.box.upper[o + i], HUGE_VAL);
      EXPECT_GT(start.box.step[o + i], 0.05 * true_total);
      EXPECT_GT(start.x[o + i], two->prior().flux_min);
    }
  }
}

TEST(MeasureStages, PreOptimisationImprovesTheStartAndStaysInTheBox) {
  MeasureConfig config;
  for (const auto& galaxies : {std::vector<Galaxy>{kDisc}, pair()}) {
    auto likelihood = simulate(galaxies, 5);
    lensmc::LikelihoodWorkspace ws(*likelihood);
    d::FitLayout layout(*likelihood, ws);
    const d::StartPoint start = d::start_point(layout, config);
    const double at_start = layout.target().log_likelihood(start.x.data());
    const d::PreOptimum pre = d::pre_optimise(layout, start, config, 77);
    ASSERT_TRUE(pre.best.ok);
    EXPECT_FALSE(pre.swapped);
    // At SNR ≳ 100 the start (circular, wrong size) is many units of ln L below the optimum.
    EXPECT_GT(pre.best.value, at_start + 10.0);
    EXPECT_DOUBLE_EQ(pre.best.value, layout.target().log_likelihood(pre.best.x.data()));
    expect_inside(start.box, pre.best.x, layout.stride(), likelihood->prior().e_max);
    for (std::size_t k = 0; k < galaxies.size(); ++k) {
      const double* x = pre.best.x.data() + k * layout.stride();
      EXPECT_NEAR(x[param::e1], galaxies[k].params.e1, 0.1) << k;
      EXPECT_NEAR(x[param::e2], galaxies[k].params.e2, 0.1) << k;
      EXPECT_NEAR(x[param::re], galaxies[k].params.re, 0.1) << k;
    }
    // Same inputs and seed: the same optimum, bit for bit.
    d::FitLayout again(*likelihood, ws);
    EXPECT_EQ(d::pre_optimise(again, start, config, 77).best.x, pre.best.x);
  }
}

TEST(MeasureStages, BulgeSwapReplacesABulgeDominatedOptimumByTheDisc) {
  // A pure disc of r_e = 0.15"; the bulge-only model of r_e / ratio mimics it.
  const lensmc::ProfileConfig& profile = bank()->config();
  const double ratio = profile.bulge_size_ratio / profile.bulge_sersic_b();
  const Galaxy disc{{0.25, 0.05, 0.15, 0.0, 0.0}, 500.0, 0.0};
  auto likelihood = simulate({disc}, 6);
  lensmc::LikelihoodWorkspace ws(*likelihood);
  d::FitLayout layout(*likelihood, ws);
  MeasureConfig config;
  const d::StartPoint start = d::start_point(layout, config);
  lensmc::OptimiserResult bulge;
  bulge.x = VectorXd(5);
  bulge.x << 0.25, 0.05, 0.15 / ratio, 0.0, 0.0;
  ASSERT_LE(bulge.x[param::re], likelihood->prior().re_max);
  bulge.value = layout.target().log_likelihood(bulge.x.data());
  bulge.ok = true;
  lensmc::FluxSolution s;
  likelihood->marginal(d::shape_at(bulge.x.data()), ws, &s);
  ASSERT_GT(s.flux[1], s.flux[0]) << "the mimic should be bulge-dominated";

  config.resolve_bulge_mode = false;
  lensmc::OptimiserResult kept = bulge;
  EXPECT_FALSE(d::swap_bulge_mode(layout, start.box, config.optimiser, config, 9, kept));
  EXPECT_EQ(kept.x, bulge.x);

  config.resolve_bulge_mode = true;
  lensmc::OptimiserResult best = bulge;
  ASSERT_TRUE(d::swap_bulge_mode(layout, start.box, config.optimiser, config, 9, best));
  EXPECT_NEAR(best.x[param::re], 0.15, 0.03);
  EXPECT_NEAR(best.x[param::e1], 0.25, 0.1);
  EXPECT_GE(best.value, bulge.value - 1.0);
  EXPECT_GT(best.evaluations, 0);
  likelihood->marginal(d::shape_at(best.x.data()), ws, &s);
  EXPECT_GE(s.flux[0], s.flux[1]);

}

TEST(MeasureStages, BulgeSwapOfAGroupMemberFreesItsNeighbour) {
  // A joint fit has no flux marginalisation: a member left in the bulge mimic of its disc
  // (found on simulated pairs: a bright compact disc fitted as a large bulge, its
  // neighbour then absorbing the wings) must be swapped member by member.
  const lensmc::ProfileConfig& profile = bank()->config();
  const double ratio = profile.bulge_size_ratio / profile.bulge_sersic_b();
  const Galaxy a{{0.1, 0.15, 0.3, 0.0, 0.0}, 1200.0, 100.0, {11.0, 16.0}};
  const Galaxy b{{0.25, 0.05, 0.15, 0.0, 0.0}, 1000.0, 0.0, {21.0, 16.5}};
  auto two = simulate({a, b}, 7);
  lensmc::LikelihoodWorkspace ws(*two);
  d::FitLayout joint(*two, ws);
  MeasureConfig config;
  const d::StartPoint start = d::start_point(joint, config);
  auto at = [&](const Galaxy& g, double re, double disc, double bulge, VectorXd& x, int k) {
    const int o = k * joint.stride();
    x[o + param::e1] = g.params.e1;
    x[o + param::e2] = g.params.e2;
    x[o + param::re] = re;
    x[o + param::du] = x[o + param::dv] = 0.0;
    x[o + param::flux_disc] = disc;
    x[o + param::flux_bulge] = bulge;
  };
  const double flux_min = two->prior().flux_min;
  lensmc::OptimiserResult truth;
  truth.x = VectorXd(14);
  at(a, 0.3, 1200.0, 100.0, truth.x, 0);
  at(b, 0.15, 1000.0, std::max(flux_min, 0.0), truth.x, 1);
  truth.value = joint.target().log_likelihood(truth.x.data());
  truth.ok = true;
  lensmc::OptimiserResult bulge = truth;
  at(b, 0.15 / ratio, std::max(flux_min, 0.0), 1000.0, bulge.x, 1);
  ASSERT_LE(bulge.x[7 + param::re], two->prior().re_max);
  bulge.value = joint.target().log_likelihood(bulge.x.data());
  ASSERT_TRUE(std::isfinite(bulge.value));

  // Disc-dominated members are left alone, and so is everything when the check is off.
  lensmc::OptimiserResult kept = truth;
  EXPECT_FALSE(d::swap_bulge_mode(joint, start.box, config.optimiser, config, 9, kept));
  EXPECT_EQ(kept.x, truth.x);
  config.resolve_bulge_mode = false;
  kept = bulge;
  EXPECT_FALSE(d::swap_bulge_mode(joint, start.box, config.optimiser, config, 9, kept));
  EXPECT_EQ(kept.x, bulge.x);

  config.resolve_bulge_mode = true;
  lensmc::OptimiserResult best = bulge;
  ASSERT_TRUE(d::swap_bulge_mode(joint, start.box, config.optimiser, config, 9, best));
  EXPECT_NEAR(best.x[7 + param::re], 0.15, 0.03);
  EXPECT_NEAR(best.x[7 + param::e1], 0.25, 0.1);
  EXPECT_GE(best.x[7 + param::flux_disc], best.x[7 + param::flux_bulge]);
  EXPECT_NEAR(best.x[param::re], 0.3, 0.1);  // the neighbour stays where it was
  EXPECT_GE(best.value, bulge.value - 1.0);
  EXPECT_GT(best.evaluations, bulge.evaluations);
}

TEST(MeasureStages, SamplingFromTheOptimum) {
  MeasureConfig config;
  config.sampler.burn_in = 200;
  config.sampler.cool_steps = 50;
  config.sampler.samples = 100;
  auto likelihood = simulate({kDisc}, 8);
  lensmc::LikelihoodWorkspace ws(*likelihood);
  d::FitLayout layout(*likelihood, ws);
  const d::StartPoint start = d::start_point(layout, config);
  const d::PreOptimum pre = d::pre_optimise(layout, start, config, 3);
  ASSERT_TRUE(pre.best.ok);

  // The proposal starts from the Laplace covariance, its widths capped at the steps.
  const lensmc::SamplerConfig sc =
      d::proposal_from_optimum(layout.target(), pre.best, start.box, config);
  ASSERT_EQ(sc.initial_covariance.rows(), 5);
  EXPECT_TRUE(sc.initial_covariance.isApprox(sc.initial_covariance.transpose()));
  EXPECT_TRUE((sc.initial_scales.array() <= start.box.step.array()).all());
  EXPECT_TRUE((sc.initial_scales.array() > 0).all());

  config.map_only = true;
  lensmc::Rng unused(1);
  const d::Sampling map = d::sample(layout, pre.best, start.box, config, unused);
  EXPECT_EQ(map.estimate, pre.best.x);
  EXPECT_EQ(map.map_point, pre.best.x);
  ASSERT_EQ(map.covariance.rows(), 5);
  EXPECT_TRUE((map.covariance.diagonal().array() > 0).all());
  EXPECT_EQ(map.chain.mean.size(), 0);

  config.map_only = false;
  lensmc::Rng rng(11), same(11);
  const d::Sampling chain = d::sample(layout, pre.best, start.box, config, rng);
  ASSERT_TRUE(chain.chain.ok());
  EXPECT_EQ(chain.estimate, chain.chain.mean);
  EXPECT_GE(layout.target().log_likelihood(chain.map_point.data()), pre.best.value);
  // The chain's ellipticity errors agree with the Laplace ones within a factor 2.
  for (int i : {param::e1, param::e2}) {
    const double ratio = chain.covariance(i, i) / map.covariance(i, i);
    EXPECT_GT(ratio, 0.25) << i;
    EXPECT_LT(ratio, 4.0) << i;
    EXPECT_NEAR(chain.estimate[i], pre.best.x[i], 4 * std::sqrt(map.covariance(i, i)));
  }
  EXPECT_EQ(d::sample(layout, pre.best, start.box, config, same).estimate, chain.estimate);
}

namespace {

/// Summary inputs of a two-object group (stride 7) with hand-set values.
d::SummaryInputs group_inputs() {
  d::SummaryInputs in;
  in.stride = param::joint_stride;
  in.sampling.estimate = VectorXd::LinSpaced(14, 0.01, 0.14);
  in.sampling.estimate[7 + param::re] = 0.5;
  in.sampling.map_point = in.sampling.estimate * 1.1;
  in.sampling.covariance = Eigen::MatrixXd::Identity(14, 14) * 0.01;
  in.sampling.covariance(7, 7) = 0.02;
  in.sampling.covariance(8, 8) = 0.04;
  in.sampling.chain.mean = in.sampling.estimate;
  in.sampling.chain.acceptance_rate = 0.3;
  in.sampling.chain.autocorrelation_time = VectorXd::Constant(14, 5.0);
  in.sampling.chain.effective_sample_size = VectorXd::LinSpaced(14, 1, 14);
  for (int k = 0; k < 2; ++k) {
    d::ObjectFit f;
    f.flux_disc = 100 + k;
    f.flux_bulge = 25;
    f.map_flux_disc = 90;
    f.map_flux_bulge = 20 + k;
    f.snr = 30 + k;
    in.fits.push_back(f);
  }
  in.fit.chi2 = 1000;
  in.fit.dof = 990;
  in.fit.chi2_background = 500;
  in.fit.dof_background = 480;
  in.fit.pvalue = 0.5;
  in.optimiser_calls = 123;
  in.likelihood_calls = 456;
  return in;
}

}  // namespace

TEST(MeasureStages, SummarySetsEstimatesWeightsAndFlagsFromItsInputs) {
  MeasureConfig config;
  const lensmc::Prior prior;
  d::SummaryInputs in = group_inputs();
  ObjectMeasurement r;
  r.id = 42;
  d::summarise_object(in, 1, prior, config, r);
  EXPECT_EQ(r.id, 42u);
  EXPECT_EQ(r.flags, 0u);
  EXPECT_EQ(r.e1, in.sampling.estimate[7]);
  EXPECT_EQ(r.re, 0.5);
  EXPECT_EQ(r.flux, 126.0);
  EXPECT_DOUBLE_EQ(r.bulge_fraction, 25.0 / 126.0);
  EXPECT_EQ(r.map[param::e2], in.sampling.map_point[7 + param::e2]);
  EXPECT_EQ(r.map[param::flux_bulge], 21.0);
  // Sample variances 0.02 and 0.04 of correlated chains (ESS 8, 9): the posterior variance
  // C / (1 - 1/E), plus the chain mean's Monte Carlo variance C / E on top of it.
  const double e_var = 0.5 * (0.02 * (1 + 1.0 / 8) / (1 - 1.0 / 8) +
                              0.04 * (1 + 1.0 / 9) / (1 - 1.0 / 9));
  EXPECT_DOUBLE_EQ(r.e_var, e_var);
  EXPECT_DOUBLE_EQ(r.weight, 1.0 / (e_var + config.shape_noise * config.shape_noise));
  EXPECT_GT(r.weight_kids, 0.0);
  EXPECT_EQ(r.snr, 31.0);
  EXPECT_EQ(r.chi2, 1000.0);
  EXPECT_EQ(r.dof_background, 480);
  EXPECT_EQ(r.acceptance, 0.3);
  ASSERT_EQ(r.effective_samples.size(), 7);
  EXPECT_EQ(r.effective_samples[0], 8.0);
  EXPECT_EQ(r.chain.size(), 0);  // keep_chain off
  EXPECT_EQ(r.optimiser_calls, 123);
  EXPECT_EQ(r.likelihood_calls, 456);

  // Object 0 has r_e = 0.03" < star_size_cut: a star, weight 0.
  ObjectMeasurement star;
  d::summarise_object(in, 0, prior, config, star);
  EXPECT_EQ(star.weight, 0.0);
  EXPECT_EQ(star.weight_kids, 0.0);

  // Bad fit, no background, bulge swap, low acceptance, at the e bound.
  in.fit.pvalue = 0.001;
  in.fit.no_background = true;
  in.swapped = true;
  in.sampling.chain.acceptance_rate = 0.01;
  in.sampling.estimate[7 + param::e1] = 0.985;
  in.sampling.estimate[7 + param::e2] = 0.0;
  ObjectMeasurement flagged;
  d::summarise_object(in, 1, prior, config, flagged);
  EXPECT_EQ(flagged.flags, lensmc::kFlagBadFit | lensmc::kFlagNoBackground |
                               lensmc::kFlagBulgeModeSwapped | lensmc::kFlagLowAcceptance |
                               lensmc::kFlagAtPriorBound);

  // No covariance: a sampler failure, or in MAP mode NO_COVARIANCE; no chain statistics.
  in = group_inputs();
  in.sampling.covariance.resize(0, 0);
  ObjectMeasurement failed;
  d::summarise_object(in, 1, prior, config, failed);
  EXPECT_EQ(failed.flags, lensmc::kFlagSamplerFailed);
  EXPECT_TRUE(std::isnan(failed.e_var));
  EXPECT_EQ(failed.weight, 0.0);
  in.map_only = true;
  ObjectMeasurement map;
  d::summarise_object(in, 1, prior, config, map);
  EXPECT_EQ(map.flags, lensmc::kFlagNoCovariance);
  EXPECT_TRUE(std::isnan(map.acceptance));
  EXPECT_EQ(map.effective_samples.size(), 0);

  // An infinite estimate becomes NaN and NON_FINITE.
  in = group_inputs();
  in.sampling.estimate[7 + param::e1] = HUGE_VAL;
  ObjectMeasurement inf;
  d::summarise_object(in, 1, prior, config, inf);
  EXPECT_TRUE(std::isnan(inf.e1));
  EXPECT_TRUE(inf.flags & lensmc::kFlagNonFinite);
  EXPECT_EQ(inf.weight, 0.0);
}
