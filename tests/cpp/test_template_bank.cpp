// TemplateBank: quadrature against closed forms, interpolation against the quadrature.
#include <gtest/gtest.h>
#include <lensmc/errors.hpp>
#include <lensmc/template_bank.hpp>

#include <cmath>

using lensmc::Component;
using lensmc::ProfileConfig;
using lensmc::TemplateBank;

namespace {

// With the cut far out (40 scale lengths, e^-40 of the flux left out) the truncated
// exponential must reproduce the untruncated transform (1 + κ²)^(-3/2).
TEST(TemplateBank, NearlyUntruncatedExponentialMatchesClosedForm) {
  ProfileConfig config;
  config.disc_truncation = 40.0;
  config.bulge_truncation = 40.0;
  config.kappa_max = 60.0;
  const TemplateBank bank(config);
  const double bulge_scale = config.bulge_size_ratio / config.bulge_sersic_b();
  for (double kappa = 0.0; kappa < 60.0; kappa += 0.173) {
    EXPECT_NEAR(bank.exact(Component::disc, kappa), std::pow(1 + kappa * kappa, -1.5), 1e-13)
        << kappa;
    EXPECT_NEAR(bank.value(Component::disc, kappa), std::pow(1 + kappa * kappa, -1.5), 2e-9)
        << kappa;
    const double kb = kappa * bulge_scale;
    EXPECT_NEAR(bank.value(Component::bulge, kappa), std::pow(1 + kb * kb, -1.5), 1e-12);
  }
}

// The default (truncated) bank: the interpolant between nodes agrees with direct quadrature.
TEST(TemplateBank, InterpolationAccuracyOfDefaultBank) {
  const TemplateBank bank;
  double worst = 0.0;
  for (double kappa = 0.0123; kappa < bank.config().kappa_max; kappa += 0.731) {
    for (Component c : {Component::disc, Component::bulge})
      worst = std::max(worst, std::abs(bank.value(c, kappa) - bank.exact(c, kappa)));
  }
  EXPECT_LT(worst, 1e-9);
  EXPECT_DOUBLE_EQ(bank.value(Component::disc, 0.0), 1.0);
  EXPECT_EQ(bank.value(Component::disc, bank.config().kappa_max + 1.0), 0.0);
}

// Truncated flux of an exponential cut at R: 1 - (1 + R) e^-R.
TEST(TemplateBank, TruncatedFluxFraction) {
  const TemplateBank bank;
  const double R = bank.config().disc_truncation;
  EXPECT_NEAR(bank.truncated_flux_fraction(Component::disc), 1 - (1 + R) * std::exp(-R), 1e-12);
  // n_b = 1: the same law in r / r_h.
  const double b = bank.config().bulge_sersic_b() * bank.config().bulge_truncation;
  EXPECT_NEAR(bank.truncated_flux_fraction(Component::bulge), 1 - (1 + b) * std::exp(-b), 1e-12);
}

// A de Vaucouleurs bulge (cusp at r = 0) still converges: its transform at small κ follows
// the second moment, T ≈ 1 - κ² <r²>/4.
TEST(TemplateBank, CuspyBulgeIsAccurate) {
  ProfileConfig config;
  config.bulge_sersic_index = 4.0;
  config.kappa_max = 50.0;
  const TemplateBank bank(config);
  double worst = 0.0;
  for (double kappa = 0.031; kappa < 50.0; kappa += 0.377)
    worst = std::max(worst, std::abs(bank.value(Component::bulge, kappa) -
                                     bank.exact(Component::bulge, kappa)));
  EXPECT_LT(worst, 1e-8);
}

TEST(TemplateBank, RejectsBadConfiguration) {
  ProfileConfig config;
  config.bulge_sersic_index = -1.0;
  EXPECT_THROW(TemplateBank{config}, lensmc::InvalidArgument);
  config = ProfileConfig{};
  config.kappa_step = 0.0;
  EXPECT_THROW(TemplateBank{config}, lensmc::InvalidArgument);
  const TemplateBank bank;
  EXPECT_THROW(bank.value(Component::disc, std::nan("")), lensmc::InvalidArgument);
}

}  // namespace
