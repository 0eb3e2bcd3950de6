// measure_group end to end on simulations made with our own renderer (matched model):
// an Airy PSF (Euclid-like λ/D = 0.125", oversampled ×3, no pixel response in the image),
// 64-pixel stamps of 0.1" pixels, Gaussian noise from lensmc::Rng.
//  (a) isolated galaxies at high SNR: the MCMC posterior mean against the truth in units of
//      the reported errors (pull distribution), the chain covariance against the MAP mode's
//      Laplace covariance, sampler health (acceptance, ESS, ln L deficit of the kept
//      samples), the optimum against ln L of the truth, fluxes, r_e, bulge fraction; plus a
//      control run with tempering off, to tell sampler problems from the rest;
//  (b) a joint fit of two overlapping galaxies 0.6–0.8" apart (same checks, 14 parameters);
//  (c) determinism: same input and seed give bit-identical results, other seeds other chains;
//  (d) damaged data become flags, never exceptions or NaN;
//  (e) MeasureConfig validation names the field.
// The statistics printed by (a) and (b) ("[ stats ]" lines) are the evidence to read when a
// threshold fails: thresholds are set from what a healthy sampler must achieve, not from what
// this one happens to do.
#include <gtest/gtest.h>
#include <lensmc/errors.hpp>
#include <lensmc/galaxy_renderer.hpp>
#include <lensmc/likelihood.hpp>
#include <lensmc/measure.hpp>
#include <lensmc/rng.hpp>

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <functional>
#include <limits>
#include <memory>
#include <numeric>
#include <string>
#include <vector>

#include "test_support.hpp"

using lensmc::ConvolverConfig;
using lensmc::ExposureStamp;
using lensmc::GalaxyParams;
using lensmc::GalaxyRenderer;
using lensmc::Jacobian;
using lensmc::Likelihood;
using lensmc::MeasureConfig;
using lensmc::ObjectMeasurement;
using lensmc::PSFConvolver;
using lensmc::PSFImage;
using lensmc::RenderWorkspace;
using lensmc::Rng;
using lensmc::TemplateBank;

namespace {

using lensmc::testing::expect_invalid_argument_naming;

using Image = std::vector<double>;
constexpr int kStamp = 64;
constexpr int kOver = 3;
constexpr double kPixel = 0.1;  // arcsec
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kPi = 3.14159265358979323846;

std::shared_ptr<const TemplateBank> bank() {
  static const auto b = std::make_shared<const TemplateBank>();
  return b;
}

/// Airy pattern (2 J1(x)/x)², x = π r / (λ/D), sampled on the ×3 grid, odd size, unit sum.
/// λ/D = 0.125" (730 nm on a 1.2 m aperture, roughly Euclid VIS): FWHM ≈ 0.13", so the PSF is
/// undersampled by the 0.1" pixels, as in the survey.
std::shared_ptr<const PSFConvolver> airy_convolver() {
  static const std::shared_ptr<const PSFConvolver> c = [] {
    const int size = 3 * 21;  // 2.1" on a side
    const double centre = (size - 1) / 2, step = kPixel / kOver, lambda_over_d = 0.125;
    Image psf(size * size);
    for (int i = 0; i < size; ++i)
      for (int j = 0; j < size; ++j) {
        const double r = std::hypot(i - centre, j - centre) * step;
        const double x = kPi * r / lambda_over_d;
        const double a = x < 1e-8 ? 1.0 : 2.0 * std::cyl_bessel_j(1.0, x) / x;
        psf[i * size + j] = a * a;
      }
    ConvolverConfig config;
    config.stamp_size = kStamp;
    config.oversampling = kOver;
    return std::make_shared<const PSFConvolver>(PSFImage{psf.data(), size, size}, config);
  }();
  return c;
}

const Jacobian kJacobian{kPixel, 0.0, 0.0, kPixel};

struct Truth {
  GalaxyParams params;
  double flux_disc = 0, flux_bulge = 0;
  std::array<double, 2> position = {kStamp / 2, kStamp / 2};  // nominal pixel position
};

/// The noiseless image of the galaxies, rendered with our renderer (params.du/dv are the
/// offsets from each nominal position).
Image render_truth(const std::vector<Truth>& truths) {
  const GalaxyRenderer renderer(bank(), airy_convolver(), kJacobian);
  RenderWorkspace ws(*airy_convolver());
  Image image(kStamp * kStamp, 0.0), disc(kStamp * kStamp), bulge(kStamp * kStamp);
  for (const Truth& t : truths) {
    GalaxyParams p = t.params;
    p.du += kPixel * (t.position[0] - kStamp / 2);
    p.dv += kPixel * (t.position[1] - kStamp / 2);
    renderer.render(p, ws, disc.data(), bulge.data());
    for (int i = 0; i < kStamp * kStamp; ++i)
      image[i] += t.flux_disc * disc[i] + t.flux_bulge * bulge[i];
  }
  return image;
}

/// Total flux that gives an object of this shape and bulge fraction the requested SNR,
/// sqrt(Σ model² / σ²), at noise σ.
double flux_for_snr(const GalaxyParams& params, double bulge_fraction, double snr, double sigma) {
  Truth t;
  t.params = params;
  t.flux_disc = 1.0 - bulge_fraction;
  t.flux_bulge = bulge_fraction;
  const Image m = render_truth({t});
  double s = 0;
  for (double v : m) s += v * v;
  return snr * sigma / std::sqrt(s);
}

/// One exposure: image + N(0, σ²) noise, uniform weight 1/σ², positions given.
ExposureStamp exposure(const Image& image, double sigma, Rng& rng,
                       const std::vector<std::array<double, 2>>& positions) {
  ExposureStamp x;
  x.convolver = airy_convolver();
  x.jacobian = kJacobian;
  x.positions = positions;
  x.data = image;
  for (double& v : x.data) v += sigma * rng.normal();
  x.weight.assign(image.size(), 1.0 / (sigma * sigma));
  return x;
}

/// A random isolated galaxy: |e| ≤ 0.5, r_e 0.25–0.6" (resolved: above star_size_cut), a
/// small offset from the nominal position, bulge fraction 0–0.3.
Truth random_galaxy(Rng& rng, double snr, double sigma) {
  Truth t;
  const double e = 0.5 * std::sqrt(rng.uniform()), angle = kPi * rng.uniform();
  t.params = {e * std::cos(2 * angle), e * std::sin(2 * angle), 0.25 + 0.35 * rng.uniform(),
              0.06 * (rng.uniform() - 0.5), 0.06 * (rng.uniform() - 0.5)};
  const double bf = 0.3 * rng.uniform();
  const double flux = flux_for_snr(t.params, bf, snr, sigma);
  t.flux_disc = (1 - bf) * flux;
  t.flux_bulge = bf * flux;
  return t;
}

double seconds_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

double median(std::vector<double> v) {
  if (v.empty()) return kNaN;
  std::sort(v.begin(), v.end());
  const std::size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

struct Summary {
  double mean = 0, rms = 0, max_abs = 0;
  int beyond2 = 0, beyond3 = 0, beyond4 = 0;
};
Summary summarise(const std::vector<double>& pulls) {
  Summary s;
  for (double p : pulls) {
    s.mean += p;
    s.rms += p * p;
    s.max_abs = std::max(s.max_abs, std::abs(p));
    s.beyond2 += std::abs(p) > 2;
    s.beyond3 += std::abs(p) > 3;
    s.beyond4 += std::abs(p) > 4;
  }
  s.mean /= pulls.size();
  s.rms = std::sqrt(s.rms / pulls.size());
  return s;
}

void print(const char* label, const std::vector<double>& pulls) {
  const Summary s = summarise(pulls);
  std::printf("[ stats ] %s: n %zu mean %+.3f rms %.3f max|p| %.2f  >2σ %d  >3σ %d  >4σ %d\n",
              label, pulls.size(), s.mean, s.rms, s.max_abs, s.beyond2, s.beyond3, s.beyond4);
}

/// Bit-exact equality of two doubles (NaN equal to NaN of the same bits).
bool same_bits(double a, double b) { return std::memcmp(&a, &b, sizeof a) == 0; }
bool same_bits(const Eigen::MatrixXd& a, const Eigen::MatrixXd& b) {
  return a.rows() == b.rows() && a.cols() == b.cols() &&
         (a.size() == 0 || std::memcmp(a.data(), b.data(), sizeof(double) * a.size()) == 0);
}

void expect_identical(const ObjectMeasurement& a, const ObjectMeasurement& b) {
  EXPECT_EQ(a.id, b.id);
  const double* fa[] = {&a.e1, &a.e2, &a.re, &a.du, &a.dv, &a.flux_disc, &a.flux_bulge, &a.flux,
                        &a.bulge_fraction, &a.e_var, &a.weight, &a.weight_kids, &a.snr, &a.chi2,
                        &a.chi2_background, &a.ftest_pvalue, &a.acceptance};
  const double* fb[] = {&b.e1, &b.e2, &b.re, &b.du, &b.dv, &b.flux_disc, &b.flux_bulge, &b.flux,
                        &b.bulge_fraction, &b.e_var, &b.weight, &b.weight_kids, &b.snr, &b.chi2,
                        &b.chi2_background, &b.ftest_pvalue, &b.acceptance};
  for (std::size_t i = 0; i < sizeof fa / sizeof fa[0]; ++i)
    EXPECT_TRUE(same_bits(*fa[i], *fb[i])) << "field " << i << ": " << *fa[i] << " vs " << *fb[i];
  for (int i = 0; i < 7; ++i) EXPECT_TRUE(same_bits(a.map[i], b.map[i])) << "map[" << i << "]";
  EXPECT_TRUE(same_bits(Eigen::MatrixXd(a.e_covariance), Eigen::MatrixXd(b.e_covariance)));
  EXPECT_TRUE(same_bits(Eigen::MatrixXd(a.autocorrelation_time), Eigen::MatrixXd(b.autocorrelation_time)));
  EXPECT_TRUE(same_bits(Eigen::MatrixXd(a.effective_samples), Eigen::MatrixXd(b.effective_samples)));
  EXPECT_TRUE(same_bits(a.chain, b.chain));
  EXPECT_EQ(a.dof, b.dof);
  EXPECT_EQ(a.dof_background, b.dof_background);
  EXPECT_EQ(a.likelihood_calls, b.likelihood_calls);
  EXPECT_EQ(a.optimiser_calls, b.optimiser_calls);
  EXPECT_EQ(a.flags, b.flags);
}

/// The fields that must never be an unflagged NaN for a measured object.
void expect_finite_estimate(const ObjectMeasurement& m) {
  for (double v : {m.e1, m.e2, m.re, m.du, m.dv, m.flux, m.e_var, m.weight, m.snr, m.chi2})
    EXPECT_TRUE(std::isfinite(v)) << "flags " << m.flags;
}

}  // namespace

// ---------------------------------------------------------------------------------------
// (a) Isolated galaxies at high SNR: MCMC and MAP-only against the truth.
//
// What a healthy sampler must give with the paper's 500 + 200 steps, and why:
//  - an optimally tuned random-walk Metropolis in λ = 5 dimensions accepts ~0.25–0.4 and
//    has τ ≈ λ / 0.3 ≈ 17, so 200 kept samples hold ESS ≈ 10: the chain's σ is then itself
//    uncertain (like a Student t with ~ESS degrees of freedom) and its mean carries a Monte
//    Carlo error σ/√ESS, so even an ideal chain gives pull rms ≈ 1.2–1.3 and a few pulls
//    beyond 3σ among 120. Thresholds: rms < 1.5, ≤ 5 beyond 3σ, ≤ 2 beyond 4σ.
//  - at SNR ≥ 200 the posterior is nearly Gaussian, so the chain covariance must match the
//    Laplace covariance of the MAP-only mode (median ratio within 0.6–1.4), and
//    2 (ln L_max - ln L) over the kept samples is χ²₅: mean ln L deficit λ/2 = 2.5.
// The control test runs the same with tempering off (heat = 0) and the paper's chain
// lengths; it passes with this library's likelihood and optimiser, so a failure of the
// default test that the control does not share is the tempered burn-in's.
namespace {

struct IsolatedStats {
  std::vector<double> pulls_mcmc, pulls_map, variance_ratio, acceptance, ess_e, re_error,
      flux_error, bf_error, depth, time_mcmc, time_map, map_gain;
  int objects = 0, flagged = 0, sampler_failed = 0, low_acceptance = 0;
};

constexpr std::uint32_t kSerious = lensmc::kFlagOptimiserFailed | lensmc::kFlagSamplerFailed |
                                   lensmc::kFlagNonFinite | lensmc::kFlagNoData;

void print_range(const std::vector<double>& v, const char* what) {
  if (v.empty()) {
    std::printf("[ stats ] %s: none\n", what);
    return;
  }
  std::printf("[ stats ] %s: median %.3f min %.3f max %.3f\n", what, median(v),
              *std::min_element(v.begin(), v.end()), *std::max_element(v.begin(), v.end()));
}

/// Measure `objects` random isolated galaxies with `mcmc` and in MAP-only mode; per-object
/// checks inline, the distributions returned (and printed under `label`).
IsolatedStats run_isolated(const MeasureConfig& mcmc, int objects, const char* label) {
  constexpr double kSigma = 1.0;
  Rng truth_rng(2024);
  IsolatedStats st;
  st.objects = objects;
  MeasureConfig with_chain = mcmc;
  with_chain.keep_chain = true;
  MeasureConfig map = mcmc;
  map.map_only = true;
  for (int k = 0; k < objects; ++k) {
    const double snr = k % 3 == 0 ? 400.0 : 200.0;
    const Truth t = random_galaxy(truth_rng, snr, kSigma);
    Rng noise(1000 + k);
    const Likelihood likelihood(bank(), {exposure(render_truth({t}), kSigma, noise, {t.position})});
    const std::vector<std::uint64_t> ids = {static_cast<std::uint64_t>(k + 1)};
    auto t0 = std::chrono::steady_clock::now();
    const ObjectMeasurement m = measure_group(likelihood, ids, with_chain)[0];
    st.time_mcmc.push_back(seconds_since(t0));
    t0 = std::chrono::steady_clock::now();
    const ObjectMeasurement l = measure_group(likelihood, ids, map)[0];
    st.time_map.push_back(seconds_since(t0));

    SCOPED_TRACE(std::string(label) + ", object " + std::to_string(k));
    // The MAP-only mode is the reference: it must always work on such clean data.
    expect_finite_estimate(l);
    EXPECT_EQ(l.flags & kSerious, 0u) << l.flags;
    const double truth_e[2] = {t.params.e1, t.params.e2};
    const double est_map[2] = {l.e1, l.e2};
    for (int c = 0; c < 2; ++c)
      st.pulls_map.push_back((est_map[c] - truth_e[c]) / std::sqrt(l.e_covariance(c, c)));
    {
      // The optimum is a maximum: never below the likelihood of the truth itself.
      lensmc::LikelihoodWorkspace ws(likelihood);
      const double at_map =
          likelihood.marginal(GalaxyParams{l.map[0], l.map[1], l.map[2], l.map[3], l.map[4]}, ws);
      const double at_truth = likelihood.marginal(t.params, ws);
      st.map_gain.push_back(at_map - at_truth);
      EXPECT_GE(at_map, at_truth - 0.5) << "optimiser stopped short of the maximum";
    }
    st.flagged += m.flags != 0;
    st.low_acceptance += (m.flags & lensmc::kFlagLowAcceptance) != 0;
    st.acceptance.push_back(m.acceptance);
    if (m.flags & kSerious) {  // counted and asserted by the caller; no statistics from it
      ++st.sampler_failed;
      continue;
    }
    expect_finite_estimate(m);
    const double est_mcmc[2] = {m.e1, m.e2};
    for (int c = 0; c < 2; ++c) {
      const double sm = std::sqrt(m.e_covariance(c, c)), sl = std::sqrt(l.e_covariance(c, c));
      st.pulls_mcmc.push_back((est_mcmc[c] - truth_e[c]) / sm);
      st.variance_ratio.push_back(m.e_covariance(c, c) / l.e_covariance(c, c));
      // The MAP reported by the MCMC run is at least as good as the optimiser's optimum.
      EXPECT_NEAR(m.map[c], est_map[c], 0.5 * sl) << "component " << c;
    }
    st.ess_e.push_back(std::min(m.effective_samples[0], m.effective_samples[1]));
    st.re_error.push_back(m.re / t.params.re - 1.0);
    st.flux_error.push_back(m.flux / (t.flux_disc + t.flux_bulge) - 1.0);
    st.bf_error.push_back(m.bulge_fraction - t.flux_bulge / (t.flux_disc + t.flux_bulge));
    EXPECT_NEAR(m.snr, snr, 0.05 * snr);
    EXPECT_GE(m.bulge_fraction, 0.0);
    EXPECT_LE(m.bulge_fraction, 1.0);
    EXPECT_GT(m.weight, 0.0);  // resolved galaxies: weight 1/(C_ε + σ_ε²)
    EXPECT_NEAR(m.weight, 1.0 / (m.e_var + 0.09), 1e-12);
    EXPECT_NEAR(m.e_var, 0.5 * (m.e_covariance(0, 0) + m.e_covariance(1, 1)), 1e-15);
    EXPECT_EQ(m.dof, kStamp * kStamp - 7);
    // Independent of the sampler's own statistics: the ln L deficit of the kept samples
    // below the maximum, recomputed here from the chain (every other object, for time).
    if (k % 2 == 0 && m.chain.rows() > 0) {
      lensmc::LikelihoodWorkspace ws(likelihood);
      const double best = std::max(
          likelihood.marginal(GalaxyParams{l.map[0], l.map[1], l.map[2], l.map[3], l.map[4]}, ws),
          likelihood.marginal(GalaxyParams{m.map[0], m.map[1], m.map[2], m.map[3], m.map[4]}, ws));
      double mean_depth = 0;
      for (Eigen::Index i = 0; i < m.chain.rows(); ++i) {
        const GalaxyParams p{m.chain(i, 0), m.chain(i, 1), m.chain(i, 2), m.chain(i, 3),
                             m.chain(i, 4)};
        mean_depth += best - likelihood.marginal(p, ws);
      }
      st.depth.push_back(mean_depth / m.chain.rows());
    }
  }
  std::printf("[ stats ] ---- %s ----\n", label);
  print("pulls, MCMC chain mean / chain σ", st.pulls_mcmc);
  print("pulls, MAP / Laplace σ", st.pulls_map);
  std::printf("[ stats ] objects %d: sampler failures %d, low-acceptance flags %d, any flag %d\n",
              objects, st.sampler_failed, st.low_acceptance, st.flagged);
  print_range(st.map_gain, "ln L(MAP) - ln L(truth) (≥ 0; ~2.5 expected)");
  print_range(st.variance_ratio, "chain var / Laplace var of e1, e2");
  print_range(st.acceptance, "kept-phase acceptance");
  print_range(st.ess_e, "ESS, min of e1 and e2");
  print_range(st.depth, "mean ln L_max - ln L over the kept samples (2.5 expected)");
  std::printf("[ stats ] re/re_true - 1: median %+.4f; flux/flux_true - 1: median %+.4f; "
              "bulge fraction - truth: median %+.3f\n",
              median(st.re_error), median(st.flux_error), median(st.bf_error));
  std::printf("[ stats ] time per object: MCMC %.1f ms, MAP-only %.1f ms\n",
              1e3 * median(st.time_mcmc), 1e3 * median(st.time_map));
  return st;
}

void check_isolated(const IsolatedStats& st) {
  // The MAP with its Laplace errors: the reference the chain must match.
  const Summary map_summary = summarise(st.pulls_map);
  // Means within 3 standard errors of 0 (e1 and e2 of one object are nearly independent).
  EXPECT_LT(std::abs(map_summary.mean), 3.0 / std::sqrt(st.pulls_map.size()));
  EXPECT_GT(map_summary.rms, 0.75);
  EXPECT_LT(map_summary.rms, 1.3);
  EXPECT_EQ(map_summary.beyond4, 0);
  // Clean, bright, isolated galaxies: the sampler must not fail on any.
  EXPECT_EQ(st.sampler_failed, 0) << "MCMC failures on clean data";
  ASSERT_GE(st.pulls_mcmc.size(), 20u) << "too few successful chains for statistics";
  const Summary s = summarise(st.pulls_mcmc);
  EXPECT_LT(std::abs(s.mean), 3.0 * s.rms / std::sqrt(st.pulls_mcmc.size()))
      << "posterior mean biased";
  EXPECT_GT(s.rms, 0.75) << "chain errors overestimated";
  EXPECT_LT(s.rms, 1.5) << "chain errors underestimated (or chain mean off)";
  EXPECT_LE(s.beyond3, 5);
  EXPECT_LE(s.beyond4, 2);
  EXPECT_GT(median(st.variance_ratio), 0.6) << "chain covariance much smaller than Laplace";
  EXPECT_LT(median(st.variance_ratio), 1.4) << "chain covariance much larger than Laplace";
  EXPECT_GT(median(st.depth), 1.5) << "kept samples too close to the mode: chain too narrow";
  EXPECT_LT(median(st.depth), 4.0) << "kept samples too deep: chain not sampling the posterior";
  EXPECT_GT(median(st.acceptance), 0.1) << "low acceptance";
  EXPECT_GT(median(st.ess_e), 5.0) << "few effective samples";
  // Size, flux and bulge fraction: sensible at these SNRs.
  EXPECT_LT(std::abs(median(st.re_error)), 0.05);
  EXPECT_LT(std::abs(median(st.flux_error)), 0.03);
  EXPECT_LT(std::abs(median(st.bf_error)), 0.15);
}

}  // namespace

TEST(Measure, IsolatedGalaxiesPosteriorMeanWithinErrors) {
  MeasureConfig config;  // the paper's defaults
  config.seed = 17;
  check_isolated(run_isolated(config, 60, "isolated, default sampler"));
}

TEST(Measure, IsolatedGalaxiesControlWithoutTempering) {
  MeasureConfig config;
  config.seed = 17;
  config.sampler.heat = 0.0;  // the only change: no tempered burn-in
  check_isolated(run_isolated(config, 30, "isolated, control: heat = 0"));
}

// ---------------------------------------------------------------------------------------
// (b) Two overlapping galaxies fitted jointly (fluxes free, 14 parameters).
//
// With 14 parameters a random-walk chain of 200 kept samples has ESS of only a few even when
// ideally tuned (τ ≈ 14 / 0.3), so the chain's own σ is a poor yardstick. The chain mean is
// therefore also compared with the truth in units of the Laplace σ of the joint MAP-only
// fit (posterior width ⊕ Monte Carlo error ≈ 1.1–1.3 σ), and the kept samples' ln L deficit
// below the maximum must be near its χ²₁₄ expectation λ/2 = 7.
namespace {

void run_joint(const MeasureConfig& config, int realisations, const char* label) {
  constexpr double kSigma = 1.0;
  Rng rng(99);
  std::vector<double> pulls_chain, pulls_laplace, pulls_map, ratio, depth, acceptance, times,
      map_gain;
  int failures = 0;
  MeasureConfig with_chain = config;
  with_chain.keep_chain = true;
  MeasureConfig map = config;
  map.map_only = true;
  for (int r = 0; r < realisations; ++r) {
    const double separation = 6.0 + 2.0 * rng.uniform();  // pixels: 0.6–0.8"
    const double angle = 2 * kPi * rng.uniform();
    const double dx = 0.5 * separation * std::cos(angle), dy = 0.5 * separation * std::sin(angle);
    std::vector<Truth> truths(2);
    for (int k = 0; k < 2; ++k) {
      Truth& t = truths[k];
      const double e = 0.2 + 0.25 * rng.uniform(), a = kPi * rng.uniform();
      t.params = {e * std::cos(2 * a), e * std::sin(2 * a), 0.25 + 0.15 * rng.uniform(),
                  0.02 * (rng.uniform() - 0.5), 0.02 * (rng.uniform() - 0.5)};
      const double flux = flux_for_snr(t.params, 0.1, 250.0, kSigma);
      t.flux_disc = 0.9 * flux;
      t.flux_bulge = 0.1 * flux;
      t.position = {kStamp / 2 + (k == 0 ? -dx : dx), kStamp / 2 + (k == 0 ? -dy : dy)};
    }
    Rng noise(500 + r);
    const Likelihood likelihood(
        bank(), {exposure(render_truth(truths), kSigma, noise,
                          {truths[0].position, truths[1].position})});
    ASSERT_EQ(likelihood.objects(), 2);
    const auto t0 = std::chrono::steady_clock::now();
    // Distinct ids per group: the same (seed, id) would give every realisation the same
    // random stream, i.e. Monte Carlo errors common to all of them.
    const std::vector<std::uint64_t> ids = {11u + 2u * r, 12u + 2u * r};
    const std::vector<ObjectMeasurement> ms = measure_group(likelihood, ids, with_chain);
    times.push_back(seconds_since(t0));
    const std::vector<ObjectMeasurement> ls = measure_group(likelihood, ids, map);
    ASSERT_EQ(ms.size(), 2u);
    ASSERT_EQ(ls.size(), 2u);
    {
      lensmc::LikelihoodWorkspace ws(likelihood);
      const GalaxyParams tp[2] = {truths[0].params, truths[1].params};
      const double tf[4] = {truths[0].flux_disc, truths[0].flux_bulge, truths[1].flux_disc,
                            truths[1].flux_bulge};
      const GalaxyParams mp[2] = {{ls[0].map[0], ls[0].map[1], ls[0].map[2], ls[0].map[3], ls[0].map[4]},
                                  {ls[1].map[0], ls[1].map[1], ls[1].map[2], ls[1].map[3], ls[1].map[4]}};
      const double mf[4] = {ls[0].map[5], ls[0].map[6], ls[1].map[5], ls[1].map[6]};
      const double gain = likelihood.joint(mp, mf, ws) - likelihood.joint(tp, tf, ws);
      map_gain.push_back(gain);
      EXPECT_GE(gain, -0.5) << "joint optimiser stopped short of the maximum, realisation " << r;
    }
    bool failed = false;
    for (int k = 0; k < 2; ++k) {
      const ObjectMeasurement &m = ms[k], &l = ls[k];
      SCOPED_TRACE(std::string(label) + ", realisation " + std::to_string(r) + " object " +
                   std::to_string(k));
      EXPECT_EQ(m.id, ids[k]);
      expect_finite_estimate(l);
      EXPECT_EQ(l.flags & kSerious, 0u) << l.flags;
      EXPECT_EQ(l.dof, kStamp * kStamp - 14);
      const double truth_e[2] = {truths[k].params.e1, truths[k].params.e2};
      const double flux_true = truths[k].flux_disc + truths[k].flux_bulge;
      for (int c = 0; c < 2; ++c)
        pulls_map.push_back(((c ? l.e2 : l.e1) - truth_e[c]) / std::sqrt(l.e_covariance(c, c)));
      EXPECT_NEAR(l.flux, flux_true, 0.1 * flux_true);
      acceptance.push_back(m.acceptance);
      if (m.flags & kSerious) {
        failed = true;
        continue;
      }
      expect_finite_estimate(m);
      const double est[2] = {m.e1, m.e2};
      for (int c = 0; c < 2; ++c) {
        const double sl = std::sqrt(l.e_covariance(c, c));
        pulls_chain.push_back((est[c] - truth_e[c]) / std::sqrt(m.e_covariance(c, c)));
        pulls_laplace.push_back((est[c] - truth_e[c]) / sl);
        ratio.push_back(m.e_covariance(c, c) / l.e_covariance(c, c));
        EXPECT_LT(std::abs(est[c] - truth_e[c]), 4 * sl)
            << "e" << c + 1 << " = " << est[c] << " truth " << truth_e[c] << " Laplace σ " << sl
            << " chain σ " << std::sqrt(m.e_covariance(c, c));
      }
      EXPECT_NEAR(m.flux, flux_true, 0.1 * flux_true);
      EXPECT_NEAR(m.re, truths[k].params.re, 0.2 * truths[k].params.re);
      EXPECT_EQ(m.dof, kStamp * kStamp - 14);
    }
    failures += failed;
    if (!failed && ms[0].chain.rows() > 0) {
      lensmc::LikelihoodWorkspace ws(likelihood);
      auto joint_at = [&](const double* a, const double* b) {
        const GalaxyParams p[2] = {{a[0], a[1], a[2], a[3], a[4]}, {b[0], b[1], b[2], b[3], b[4]}};
        const double f[4] = {a[5], a[6], b[5], b[6]};
        return likelihood.joint(p, f, ws);
      };
      const double best = std::max(joint_at(ls[0].map, ls[1].map), joint_at(ms[0].map, ms[1].map));
      double d = 0;
      for (Eigen::Index i = 0; i < ms[0].chain.rows(); ++i) {
        double a[7], b[7];
        for (int j = 0; j < 7; ++j) {
          a[j] = ms[0].chain(i, j);
          b[j] = ms[1].chain(i, j);
        }
        d += best - joint_at(a, b);
      }
      depth.push_back(d / ms[0].chain.rows());
    }
  }
  std::printf("[ stats ] ---- %s ----\n", label);
  print("joint pulls, MAP / Laplace σ", pulls_map);
  print("joint pulls, chain mean / chain σ", pulls_chain);
  print("joint pulls, chain mean / Laplace σ", pulls_laplace);
  std::printf("[ stats ] joint groups %d: sampler failures %d; %.0f ms per group (MCMC)\n",
              realisations, failures, 1e3 * median(times));
  print_range(map_gain, "joint ln L(MAP) - ln L(truth) (≥ 0; ~7 expected)");
  print_range(acceptance, "joint kept-phase acceptance");
  print_range(ratio, "joint chain var / Laplace var of e1, e2");
  print_range(depth, "joint mean ln L_max - ln L over the kept samples (7 expected)");

  const Summary m = summarise(pulls_map);
  EXPECT_LT(m.rms, 1.5) << "joint MAP off the truth";
  EXPECT_EQ(failures, 0) << "MCMC failures on clean data";
  if (!pulls_laplace.empty()) {
    const Summary s = summarise(pulls_laplace);
    EXPECT_LT(s.rms, 1.6) << "joint chain mean off the truth";
    EXPECT_GT(median(ratio), 0.3) << "joint chain much narrower than the posterior";
    EXPECT_LT(median(ratio), 3.0) << "joint chain much wider than the posterior";
    EXPECT_LT(median(depth), 14.0) << "joint chain not sampling the posterior (too deep)";
  }
  EXPECT_GT(median(acceptance), 0.05) << "low acceptance in the joint fit";
}

}  // namespace

TEST(Measure, JointFitOfTwoOverlappingGalaxies) {
  MeasureConfig config;
  config.seed = 5;
  run_joint(config, 6, "joint, default sampler");
}

// ---------------------------------------------------------------------------------------
// (c) Determinism.
TEST(Measure, SameInputAndSeedAreBitIdenticalOtherSeedsDiffer) {
  Rng truth_rng(7);
  const Truth t = random_galaxy(truth_rng, 100.0, 1.0);
  Rng noise(8);
  const ExposureStamp x = exposure(render_truth({t}), 1.0, noise, {t.position});
  MeasureConfig config;
  config.seed = 123;
  config.keep_chain = true;
  const Likelihood a(bank(), {x}), b(bank(), {x});  // separately constructed, same input
  const ObjectMeasurement first = measure_group(a, {42}, config)[0];
  const ObjectMeasurement again = measure_group(a, {42}, config)[0];
  const ObjectMeasurement other = measure_group(b, {42}, config)[0];
  ASSERT_EQ(first.chain.rows(), config.sampler.samples);
  ASSERT_EQ(first.chain.cols(), 5);
  expect_identical(first, again);
  expect_identical(first, other);
  // MAP-only is deterministic too.
  MeasureConfig map = config;
  map.map_only = true;
  expect_identical(measure_group(a, {42}, map)[0], measure_group(b, {42}, map)[0]);

  // Another run seed, or another object id (the per-object stream), gives another chain.
  MeasureConfig reseeded = config;
  reseeded.seed = 124;
  const ObjectMeasurement s2 = measure_group(a, {42}, reseeded)[0];
  const ObjectMeasurement id2 = measure_group(a, {43}, config)[0];
  for (const ObjectMeasurement* m : {&s2, &id2}) {
    ASSERT_EQ(m->chain.rows(), first.chain.rows());
    EXPECT_FALSE(same_bits(m->chain, first.chain)) << "chain did not change";
    EXPECT_FALSE(same_bits(m->e1, first.e1));
  }
}

TEST(Measure, DifferentSeedsDescribeTheSamePosterior) {
  // Chains from different seeds on the same data may differ only by their Monte Carlo error,
  // σ / √ESS (≈ 0.3 σ for ESS ≈ 10): their spread must be well below the posterior width σ,
  // measured by the Laplace σ of the MAP-only mode.
  Rng truth_rng(7);
  const Truth t = random_galaxy(truth_rng, 100.0, 1.0);
  Rng noise(8);
  const Likelihood likelihood(bank(), {exposure(render_truth({t}), 1.0, noise, {t.position})});
  MeasureConfig map;
  map.map_only = true;
  const ObjectMeasurement l = measure_group(likelihood, {42}, map)[0];
  const double sigma[2] = {std::sqrt(l.e_covariance(0, 0)), std::sqrt(l.e_covariance(1, 1))};
  std::vector<double> e[2];
  for (std::uint64_t seed = 0; seed < 8; ++seed) {
    MeasureConfig config;
    config.seed = seed;
    const ObjectMeasurement m = measure_group(likelihood, {42}, config)[0];
    e[0].push_back(m.e1);
    e[1].push_back(m.e2);
    EXPECT_NEAR(m.e1, l.e1, 3 * sigma[0]) << "seed " << seed;
    EXPECT_NEAR(m.e2, l.e2, 3 * sigma[1]) << "seed " << seed;
  }
  for (int c = 0; c < 2; ++c) {
    const double mean = std::accumulate(e[c].begin(), e[c].end(), 0.0) / e[c].size();
    double var = 0;
    for (double v : e[c]) var += (v - mean) * (v - mean);
    const double spread = std::sqrt(var / (e[c].size() - 1));
    std::printf("[ stats ] e%d over 8 seeds: spread %.4f = %.2f Laplace σ (MAP %.4f, mean %.4f)\n",
                c + 1, spread, spread / sigma[c], c ? l.e2 : l.e1, mean);
    EXPECT_LT(spread, 0.6 * sigma[c]) << "seed-to-seed scatter of e" << c + 1;
  }
}

// ---------------------------------------------------------------------------------------
// (d) Damaged data: flags, never exceptions or unflagged NaN.
TEST(Measure, AllWeightsZeroIsFlaggedNoData) {
  Rng noise(1);
  Truth t;
  t.flux_disc = 100;
  ExposureStamp x = exposure(render_truth({t}), 1.0, noise, {t.position});
  std::fill(x.weight.begin(), x.weight.end(), 0.0);
  std::fill(x.data.begin(), x.data.end(), kNaN);
  const Likelihood likelihood(bank(), {x});
  for (const bool map_only : {false, true}) {
    MeasureConfig config;
    config.map_only = map_only;
    std::vector<ObjectMeasurement> ms;
    ASSERT_NO_THROW(ms = measure_group(likelihood, {9}, config));
    ASSERT_EQ(ms.size(), 1u);
    EXPECT_TRUE(ms[0].flags & lensmc::kFlagNoData);
    EXPECT_EQ(ms[0].id, 9u);
    EXPECT_EQ(ms[0].weight, 0.0);
    EXPECT_EQ(ms[0].weight_kids, 0.0);
  }
}

TEST(Measure, NaNPixelsUnderZeroWeightAndMaskedRegionsAreFine) {
  Rng truth_rng(3);
  const Truth t = random_galaxy(truth_rng, 150.0, 1.0);
  Rng noise(4);
  const ExposureStamp clean = exposure(render_truth({t}), 1.0, noise, {t.position});
  ExposureStamp damaged = clean;
  // A NaN pixel near the galaxy, a row of them (a bad column), and a masked corner.
  const int centre = kStamp / 2 * kStamp + kStamp / 2;
  for (int i : {centre + 2, centre - kStamp}) {
    damaged.data[i] = kNaN;
    damaged.weight[i] = 0.0;
  }
  for (int r = 0; r < kStamp; ++r) {
    damaged.data[r * kStamp + 5] = std::numeric_limits<double>::infinity();
    damaged.weight[r * kStamp + 5] = 0.0;
  }
  for (int r = 40; r < kStamp; ++r)
    for (int c = 40; c < kStamp; ++c) damaged.weight[r * kStamp + c] = 0.0;
  MeasureConfig config;
  config.seed = 1;
  std::vector<ObjectMeasurement> ms;
  ASSERT_NO_THROW(ms = measure_group(Likelihood(bank(), {damaged}), {1}, config));
  const ObjectMeasurement& m = ms[0];
  expect_finite_estimate(m);
  EXPECT_EQ(m.flags & (lensmc::kFlagNonFinite | lensmc::kFlagSamplerFailed |
                       lensmc::kFlagOptimiserFailed | lensmc::kFlagNoData),
            0u)
      << m.flags;
  EXPECT_NEAR(m.e1, t.params.e1, 4 * std::sqrt(m.e_covariance(0, 0)));
  EXPECT_NEAR(m.e2, t.params.e2, 4 * std::sqrt(m.e_covariance(1, 1)));
  // The masked pixels are not counted.
  EXPECT_EQ(m.dof, kStamp * kStamp - (2 + kStamp + 24 * 24) - 7);
}

TEST(Measure, EmptyStampAndOffStampObjectAreFlagsNotExceptions) {
  // Pure noise (no galaxy at all), and a galaxy whose nominal position is off the stamp.
  MeasureConfig config;
  config.seed = 2;
  {
    Rng noise(5);
    const ExposureStamp x = exposure(Image(kStamp * kStamp, 0.0), 1.0, noise, {{32.0, 32.0}});
    std::vector<ObjectMeasurement> ms;
    ASSERT_NO_THROW(ms = measure_group(Likelihood(bank(), {x}), {1}, config));
    const ObjectMeasurement& m = ms[0];
    // Whatever it reports, no unflagged non-finite ellipticity.
    if (!(m.flags & lensmc::kFlagNonFinite)) {
      EXPECT_TRUE(std::isfinite(m.e1) && std::isfinite(m.e2)) << m.flags;
    }
    EXPECT_TRUE(std::isfinite(m.weight));
  }
  {
    Truth t;
    t.flux_disc = 300;
    Rng noise(6);
    const ExposureStamp x = exposure(render_truth({t}), 1.0, noise, {{-40.0, 100.0}});
    std::vector<ObjectMeasurement> ms;
    ASSERT_NO_THROW(ms = measure_group(Likelihood(bank(), {x}), {2}, config));
    EXPECT_TRUE(std::isfinite(ms[0].weight));
  }
}

// ---------------------------------------------------------------------------------------
// (e) Validation.
TEST(Measure, ConfigValidationNamesTheField) {
  Rng noise(1);
  Truth t;
  t.flux_disc = 100;
  const Likelihood likelihood(bank(), {exposure(render_truth({t}), 1.0, noise, {t.position})});
  struct Case {
    const char* name;
    std::function<void(MeasureConfig&)> breaks;
  };
  const std::vector<Case> cases = {
      {"initial_re", [](MeasureConfig& c) { c.initial_re = 3.0; }},
      {"initial_re", [](MeasureConfig& c) { c.initial_re = kNaN; }},
      {"shape_noise", [](MeasureConfig& c) { c.shape_noise = 0.0; }},
      {"star_size_cut", [](MeasureConfig& c) { c.star_size_cut = -0.1; }},
      {"kids_e_max", [](MeasureConfig& c) { c.kids_e_max = 1.0; }},
      {"ftest_alpha", [](MeasureConfig& c) { c.ftest_alpha = 0.0; }},
      {"min_acceptance", [](MeasureConfig& c) { c.min_acceptance = 1.0; }},
      {"prior.e_max", [](MeasureConfig& c) { c.prior.e_max = 1.0; }},
      {"prior.re_max", [](MeasureConfig& c) { c.prior.re_max = -1.0; }},
      {"prior.offset_max", [](MeasureConfig& c) { c.prior.offset_max = 0.0; }},
      {"optimiser.powell_evaluations", [](MeasureConfig& c) { c.optimiser.powell_evaluations = -1; }},
      {"optimiser.tolerance", [](MeasureConfig& c) { c.optimiser.tolerance = 0.0; }},
      // The sampler's own validate() names its fields without the "sampler." prefix.
      {"samples", [](MeasureConfig& c) { c.sampler.samples = 1; }},
      {"cool_steps", [](MeasureConfig& c) { c.sampler.cool_steps = c.sampler.burn_in + 1; }},
  };
  for (const Case& c : cases) {
    SCOPED_TRACE(c.name);
    MeasureConfig config;
    c.breaks(config);
    expect_invalid_argument_naming([&] { config.validate(); }, c.name);
    expect_invalid_argument_naming([&] { measure_group(likelihood, {1}, config); }, c.name);
  }
  EXPECT_NO_THROW(MeasureConfig{}.validate());
  // One id per object.
  expect_invalid_argument_naming([&] { measure_group(likelihood, {}, MeasureConfig{}); }, "ids");
  expect_invalid_argument_naming([&] { measure_group(likelihood, {1, 2}, MeasureConfig{}); },
                                 "ids");
}
