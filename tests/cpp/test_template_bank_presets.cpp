// ProfileConfig::paper(): the named preset of the paper's model.
#include <gtest/gtest.h>

#include <lensmc/template_bank.hpp>

#include <cmath>

namespace {

using lensmc::Component;
using lensmc::ProfileConfig;
using lensmc::TemplateBank;

// The paper's preset is the model of DESIGN.md section 2, whatever the defaults are.
TEST(TemplateBankPresets, PaperPresetIsThePapersModel) {
  const ProfileConfig paper = ProfileConfig::paper();
  EXPECT_EQ(paper.disc_truncation, 4.5);
  EXPECT_EQ(paper.bulge_sersic_index, 1.0);
  EXPECT_EQ(paper.bulge_size_ratio, 0.15);
  EXPECT_EQ(paper.bulge_truncation, 4.5);
  // The tables' extent and spacing are not part of the model: the defaults'.
  EXPECT_EQ(paper.kappa_max, ProfileConfig{}.kappa_max);
  EXPECT_EQ(paper.kappa_step, ProfileConfig{}.kappa_step);
  EXPECT_NO_THROW(paper.validate());
}

// The paper's disc keeps 1 - (1 + 4.5) e^-4.5 of an exponential's light (93.9 %).
TEST(TemplateBankPresets, PaperDiscKeepsItsFluxFraction) {
  const TemplateBank bank(ProfileConfig::paper());
  EXPECT_NEAR(bank.truncated_flux_fraction(Component::disc), 1 - 5.5 * std::exp(-4.5), 1e-12);
}

}  // namespace
