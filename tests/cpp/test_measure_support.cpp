// What the data support, per object (measure_summary.cpp, measure_coverage.cpp): the coverage
// of the fitted model by usable pixels, the flags MASKED_CORE, FLUX_EXTRAPOLATED,
// NOISE_MISMATCH and LOW_SNR with their zero shear weight, the shear-invariant size of the
// star/galaxy cut, and the Monte Carlo error of the chain mean in E_VAR. Simulations: a
// Gaussian PSF, 32-pixel stamps of 0.1" pixels, unit Gaussian noise (matched model).
#include <gtest/gtest.h>
#include <lensmc/galaxy_renderer.hpp>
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
using lensmc::GalaxyParams;
using lensmc::MeasureConfig;
using lensmc::ObjectMeasurement;

namespace {

constexpr int kStamp = 32;
constexpr double kPixel = 0.1;

std::shared_ptr<const lensmc::TemplateBank> bank() { return lensmc::testing::shared_bank(); }

/// A round Gaussian PSF of σ = 0.08" on the ×3 grid, built once.
std::shared_ptr<const lensmc::PSFConvolver> convolver() {
  static const auto c = lensmc::testing::round_gaussian_convolver(kStamp, kPixel);
  return c;
}

const lensmc::Jacobian kJacobian{kPixel, 0.0, 0.0, kPixel};
const GalaxyParams kShape{0.2, -0.1, 0.3, 0.0, 0.0};

/// One exposure of a disc of `flux` at the stamp centre with unit noise scaled by
/// `noise_scale`; weight `weight` everywhere except 0 where `masked(x, y)`.
template <class Masked>
lensmc::Likelihood simulate(double flux, std::uint64_t seed, Masked masked,
                            double noise_scale = 1.0, double weight = 1.0) {
  const lensmc::GalaxyRenderer renderer(bank(), convolver(), kJacobian);
  lensmc::RenderWorkspace ws(*convolver());
  const int pixels = kStamp * kStamp;
  std::vector<double> disc(pixels), bulge(pixels);
  renderer.render(kShape, ws, disc.data(), bulge.data());
  lensmc::ExposureStamp x;
  lensmc::Rng rng(seed);
  x.data.resize(pixels);
  x.weight.resize(pixels);
  for (int i = 0; i < pixels; ++i) {
    x.data[i] = flux * disc[i] + noise_scale * rng.normal();
    x.weight[i] = masked(i % kStamp, i / kStamp) ? 0.0 : weight;
  }
  x.positions.push_back({kStamp / 2, kStamp / 2});
  x.convolver = convolver();
  x.jacobian = kJacobian;
  return lensmc::Likelihood(bank(), std::vector<lensmc::ExposureStamp>{x});
}

d::ObjectFit fit_at(const GalaxyParams& p) {
  d::ObjectFit f;
  f.params = f.map_params = p;
  f.flux_disc = 100.0;
  return f;
}

ObjectMeasurement measure(const lensmc::Likelihood& likelihood, const MeasureConfig& config) {
  return lensmc::measure_group(likelihood, {7}, config).at(0);
}

MeasureConfig map_only() {
  MeasureConfig config;
  config.map_only = true;
  return config;
}

}  // namespace

TEST(MeasureSupport, CoverageIsOneWithEveryPixelUsable) {
  auto likelihood = simulate(500.0, 1, [](int, int) { return false; });
  lensmc::LikelihoodWorkspace ws(likelihood);
  const d::Coverage c = d::coverage(likelihood, {fit_at(kShape)}, 0, ws);
  EXPECT_DOUBLE_EQ(c.flux, 1.0);
  EXPECT_DOUBLE_EQ(c.shape, 1.0);
  ASSERT_EQ(c.per_exposure.size(), 1);
  EXPECT_DOUBLE_EQ(c.per_exposure[0], 1.0);
}

TEST(MeasureSupport, CoverageOfAHalfMaskedStampIsAboutOneHalf) {
  // Columns left of the centre masked: a model symmetric under x -> -x about the centre
  // (e2 = 0) puts half its flux and half its shape information there.
  const GalaxyParams round{0.3, 0.0, 0.3, 0.0, 0.0};
  auto likelihood = simulate(500.0, 2, [](int x, int) { return x < kStamp / 2; });
  lensmc::LikelihoodWorkspace ws(likelihood);
  const d::Coverage c = d::coverage(likelihood, {fit_at(round)}, 0, ws);
  // The centre column (x = 16) is usable, so a bit more than half.
  EXPECT_GT(c.flux, 0.5);
  EXPECT_LT(c.flux, 0.62);
  EXPECT_GT(c.shape, 0.5);
  EXPECT_LT(c.shape, 0.62);
}

TEST(MeasureSupport, CoverageOfAMaskedCoreIsSmallAndShapeLosesMoreThanItsShare) {
  // A 5 x 5 hole on the centre of a 0.3" disc.
  auto hole = [](int x, int y) { return std::abs(x - 16) <= 2 && std::abs(y - 16) <= 2; };
  auto likelihood = simulate(500.0, 3, hole);
  lensmc::LikelihoodWorkspace ws(likelihood);
  const d::Coverage c = d::coverage(likelihood, {fit_at(kShape)}, 0, ws);
  EXPECT_LT(c.flux, 0.8);
  EXPECT_GT(c.flux, 0.2);
  EXPECT_LT(c.shape, 0.8);
  EXPECT_GT(c.shape, 0.0);
  // Only object k's model counts: a second object far away changes nothing.
  GalaxyParams far = kShape;
  far.du = 1.0;
  const d::Coverage again = d::coverage(likelihood, {fit_at(kShape), fit_at(far)}, 0, ws);
  EXPECT_DOUBLE_EQ(again.flux, c.flux);
  EXPECT_DOUBLE_EQ(again.shape, c.shape);
}

TEST(MeasureSupport, MaskedCoreKeepsTheEstimateAndDropsTheWeight) {
  auto hole = [](int x, int y) { return std::abs(x - 16) <= 2 && std::abs(y - 16) <= 2; };
  const ObjectMeasurement r = measure(simulate(2000.0, 4, hole), map_only());
  EXPECT_TRUE(r.flags & lensmc::kFlagMaskedCore);
  EXPECT_LT(r.coverage_flux, 0.8);
  EXPECT_TRUE(std::isfinite(r.e1) && std::isfinite(r.flux));
  EXPECT_EQ(r.weight, 0.0);
  EXPECT_EQ(r.weight_kids, 0.0);
  // Unmasked, the same galaxy is clean and weighted.
  const ObjectMeasurement clean =
      measure(simulate(2000.0, 4, [](int, int) { return false; }), map_only());
  EXPECT_EQ(clean.flags, 0u);
  EXPECT_DOUBLE_EQ(clean.coverage_flux, 1.0);
  EXPECT_GT(clean.weight, 0.0);
}

TEST(MeasureSupport, PureNoiseIsLowSnrWithoutWeightInEveryDraw) {
  for (std::uint64_t seed = 10; seed < 15; ++seed) {
    const ObjectMeasurement r = measure(simulate(0.0, seed, [](int, int) { return false; }),
                                        MeasureConfig{});
    EXPECT_TRUE(r.flags & lensmc::kFlagLowSnr) << seed << " snr " << r.snr;
    EXPECT_LT(r.snr, MeasureConfig{}.min_snr) << seed;
    EXPECT_EQ(r.weight, 0.0) << seed;
  }
}

TEST(MeasureSupport, RmsMapGivenAsWeightIsNoiseMismatch) {
  // Noise σ = 4 with weight 4 (σ) instead of 1/16: χ²/dof ≈ 64 in object and background.
  const ObjectMeasurement r =
      measure(simulate(2000.0, 5, [](int, int) { return false; }, 4.0, 4.0), map_only());
  EXPECT_TRUE(r.flags & lensmc::kFlagNoiseMismatch);
  EXPECT_GT(r.chi2 / r.dof, 40.0);
  EXPECT_EQ(r.weight, 0.0);
  // The right weight, 1/16: no flag.
  const ObjectMeasurement right =
      measure(simulate(2000.0, 5, [](int, int) { return false; }, 4.0, 1.0 / 16), map_only());
  EXPECT_FALSE(right.flags & lensmc::kFlagNoiseMismatch);
  EXPECT_NEAR(right.chi2 / right.dof, 1.0, 0.1);
}

TEST(MeasureSupport, SupportFlagsFollowTheirThresholds) {
  MeasureConfig config;
  auto flags_of = [&](auto change) {
    ObjectMeasurement r;
    r.snr = 30;
    r.coverage_flux = r.coverage_shape = 1.0;
    r.chi2 = 1000;
    r.dof = 1000;
    r.chi2_background = 500;
    r.dof_background = 500;
    change(r);
    d::support_flags(r, config);
    return r.flags;
  };
  EXPECT_EQ(flags_of([](ObjectMeasurement&) {}), 0u);
  EXPECT_EQ(flags_of([](ObjectMeasurement& r) { r.snr = 4.9; }), lensmc::kFlagLowSnr);
  EXPECT_EQ(flags_of([](ObjectMeasurement& r) { r.coverage_shape = 0.79; }),
            lensmc::kFlagMaskedCore);
  EXPECT_EQ(flags_of([](ObjectMeasurement& r) { r.coverage_flux = 0.45; }),
            lensmc::kFlagMaskedCore | lensmc::kFlagFluxExtrapolated);
  // Both χ²/dof high, or both low: mismatch; only one: a bad fit, not the noise.
  EXPECT_EQ(flags_of([](ObjectMeasurement& r) { r.chi2 = 3000, r.chi2_background = 1500; }),
            lensmc::kFlagNoiseMismatch);
  EXPECT_EQ(flags_of([](ObjectMeasurement& r) { r.chi2 = 300, r.chi2_background = 150; }),
            lensmc::kFlagNoiseMismatch);
  EXPECT_EQ(flags_of([](ObjectMeasurement& r) { r.chi2 = 3000; }), 0u);
  EXPECT_EQ(flags_of([](ObjectMeasurement& r) { r.dof_background = 0; r.chi2 = 3000; }), 0u);
  // A flag that drops the weight, and a star by the circularised size.
  ObjectMeasurement r;
  r.e_var = 0.01;
  r.re_circular = 0.3;
  d::shear_weights(r, config);
  EXPECT_GT(r.weight, 0.0);
  r.flags = lensmc::kFlagLowSnr;
  d::shear_weights(r, config);
  EXPECT_EQ(r.weight, 0.0);
  r.flags = 0;
  r.re = 0.3;  // the semi-major axis no longer decides
  r.re_circular = 0.14;
  d::shear_weights(r, config);
  EXPECT_EQ(r.weight, 0.0);
}

TEST(MeasureSupport, CircularisedSizeIsTheGeometricMeanOfTheAxes) {
  // |e| = (a - b)/(a + b) with a = r_e: b = r_e (1 - |e|)/(1 + |e|), sqrt(a b).
  const double a = 0.4, e = 0.5, b = a * (1 - e) / (1 + e);
  EXPECT_NEAR(d::circularised_size(a, 0.3, 0.4), std::sqrt(a * b), 1e-15);
  EXPECT_DOUBLE_EQ(d::circularised_size(0.4, 0.0, 0.0), 0.4);
  EXPECT_TRUE(std::isnan(d::circularised_size(0.4, 1.0, 0.0)));
}

TEST(MeasureSupport, NewThresholdsAreValidated) {
  using lensmc::testing::expect_invalid_argument_naming;
  auto bad = [](auto change, const char* name) {
    MeasureConfig c;
    change(c);
    expect_invalid_argument_naming([&] { c.validate(); }, name);
  };
  bad([](MeasureConfig& c) { c.min_coverage = 1.5; }, "min_coverage");
  bad([](MeasureConfig& c) { c.max_flux_extrapolation = 0.5; }, "max_flux_extrapolation");
  bad([](MeasureConfig& c) { c.max_noise_ratio = 1.0; }, "max_noise_ratio");
  bad([](MeasureConfig& c) { c.min_snr = NAN; }, "min_snr");
}
