// Exposures that share a PSF transform and a Jacobian are rendered in one pass: the spectra,
// the normal equations and the joint ln L must be exactly what separate passes give.

#include <gtest/gtest.h>
#include <lensmc/galaxy_renderer.hpp>
#include <lensmc/likelihood.hpp>

#include <array>
#include <cmath>
#include <cstring>
#include <memory>
#include <random>
#include <vector>

#include "test_support.hpp"

namespace {

using lensmc::Components;
using lensmc::ExposureStamp;
using lensmc::GalaxyParams;
using lensmc::GalaxyRenderer;
using lensmc::Jacobian;
using lensmc::Likelihood;
using lensmc::LikelihoodWorkspace;
using lensmc::RenderWorkspace;
namespace d = lensmc::detail;

struct RestoreKernel {
  ~RestoreKernel() { d::force_kernel(d::Kernel::automatic); }
};

bool same_bits(const double* a, const double* b, std::size_t n) {
  return std::memcmp(a, b, n * sizeof(double)) == 0;
}

std::vector<d::Kernel> kernels() {
  std::vector<d::Kernel> k{d::Kernel::scalar};
  try {
    d::force_kernel(d::Kernel::avx2);
    k.push_back(d::Kernel::avx2);
  } catch (const lensmc::InvalidArgument&) {
    // no AVX2 here: the scalar loop alone
  }
  d::force_kernel(d::Kernel::automatic);
  return k;
}

// Six renderers (more than one pass holds) of one PSF at different offsets: the shared
// spectra equal each renderer's own, bit for bit, with both loops.
TEST(SharedRender, SpectraAreBitIdenticalToSeparateRenders) {
  RestoreKernel restore;
  const auto bank = lensmc::testing::shared_bank();
  const auto a = lensmc::testing::round_gaussian_convolver(48, 0.1);
  const auto b = lensmc::testing::round_gaussian_convolver(48, 0.1);  // same content
  ASSERT_TRUE(a->same_transform(*b));
  const Jacobian j{0.1, 0.01, -0.005, 0.098};
  std::vector<std::unique_ptr<GalaxyRenderer>> renderers;
  std::vector<std::unique_ptr<RenderWorkspace>> shared, alone;
  for (int e = 0; e < 6; ++e) {
    renderers.push_back(std::make_unique<GalaxyRenderer>(bank, e % 2 ? b : a, j, 0.013 * e,
                                                         -0.021 * e));
    shared.push_back(std::make_unique<RenderWorkspace>(*a));
    alone.push_back(std::make_unique<RenderWorkspace>(*a));
  }
  const GalaxyParams p{0.31, -0.17, 0.27, 0.04, -0.02};
  std::vector<const GalaxyRenderer*> rs;
  std::vector<RenderWorkspace*> ws;
  for (int e = 0; e < 6; ++e) {
    rs.push_back(renderers[e].get());
    ws.push_back(shared[e].get());
  }
  const std::size_t doubles = 2 * static_cast<std::size_t>(a->bins());
  for (d::Kernel kernel : kernels()) {
    d::force_kernel(kernel);
    for (Components which : {Components::both, Components::disc, Components::bulge}) {
      GalaxyRenderer::render_spectra(p, rs.data(), ws.data(), 6, which);
      for (int e = 0; e < 6; ++e) {
        renderers[e]->render_spectrum(p, *alone[e], which);
        for (int c = 0; c < 2; ++c) {
          if (!(static_cast<int>(which) & (1 << c))) continue;
          EXPECT_TRUE(same_bits(reinterpret_cast<const double*>(shared[e]->spectrum(c)),
                                reinterpret_cast<const double*>(alone[e]->spectrum(c)), doubles))
              << "exposure " << e << " component " << c;
        }
      }
      // The exposures really differ (the phases are each renderer's own).
      EXPECT_FALSE(same_bits(reinterpret_cast<const double*>(shared[0]->spectrum(1)),
                             reinterpret_cast<const double*>(shared[1]->spectrum(1)), doubles));
    }
  }
}

TEST(SharedRender, SameTransformTellsPsfsApart) {
  const auto a = lensmc::testing::round_gaussian_convolver(48, 0.1, 0.08);
  const auto wider = lensmc::testing::round_gaussian_convolver(48, 0.1, 0.09);
  const auto larger = lensmc::testing::round_gaussian_convolver(64, 0.1, 0.08);
  EXPECT_TRUE(a->same_transform(*a));
  EXPECT_FALSE(a->same_transform(*wider));
  EXPECT_FALSE(a->same_transform(*larger));
}

TEST(SharedRender, RenderersOfAnotherStampSizeAreRejected) {
  const auto bank = lensmc::testing::shared_bank();
  const auto a = lensmc::testing::round_gaussian_convolver(48, 0.1);
  const auto b = lensmc::testing::round_gaussian_convolver(64, 0.1);
  GalaxyRenderer ra(bank, a, Jacobian{}), rb(bank, b, Jacobian{});
  RenderWorkspace wa(*a), wb(*b);
  const GalaxyRenderer* rs[2] = {&ra, &rb};
  RenderWorkspace* ws[2] = {&wa, &wb};
  lensmc::testing::expect_invalid_argument_naming(
      [&] { GalaxyRenderer::render_spectra(GalaxyParams{}, rs, ws, 2); }, "renderers");
}

/// A stamp of `n` px with noise; masked: a zeroed block and column plus a weight ripple.
ExposureStamp stamp(std::shared_ptr<const lensmc::PSFConvolver> convolver, const Jacobian& j,
                    bool masked, unsigned seed, std::vector<std::array<double, 2>> positions) {
  const int n = convolver->stamp_size();
  ExposureStamp x;
  x.convolver = std::move(convolver);
  x.jacobian = j;
  x.positions = std::move(positions);
  std::mt19937 rng(seed);
  std::normal_distribution<double> noise(0.0, 1.0);
  x.data.resize(static_cast<std::size_t>(n) * n);
  x.weight.assign(x.data.size(), 1.0);
  for (int i = 0; i < n * n; ++i) {
    const double r2 = std::pow(i % n - n / 2, 2) + std::pow(i / n - n / 2, 2);
    x.data[i] = 30.0 * std::exp(-r2 / 18.0) + noise(rng);
    if (masked) {
      const int row = i / n, col = i % n;
      if ((row > 5 && row < 12 && col > 30 && col < 38) || col == 9) x.weight[i] = 0.0;
      else x.weight[i] = 1.0 + 0.1 * std::sin(0.3 * i);
    }
  }
  return x;
}

// Four exposures of one PSF (separately built convolvers), two of them masked, Jacobians
// equal: one render group, and the normal equations are the in-order sums of the four
// single-exposure likelihoods' exactly. A fifth exposure with another Jacobian renders alone.
TEST(SharedRender, LikelihoodSharesPassesAndKeepsEveryBit) {
  const auto bank = lensmc::testing::shared_bank();
  const Jacobian j{0.1, 0.0, 0.0, 0.1};
  const Jacobian rotated{0.0995, 0.01, -0.01, 0.0995};
  std::vector<ExposureStamp> all, singles;
  for (int e = 0; e < 5; ++e) {
    const auto conv = lensmc::testing::round_gaussian_convolver(48, 0.1);
    all.push_back(stamp(conv, e == 4 ? rotated : j, e % 2 == 1, 11 + e,
                        {{24.0 + 0.3 * e, 23.6 - 0.2 * e}, {31.2, 18.5 + 0.1 * e}}));
  }
  const Likelihood joint_l(bank, all);
  ASSERT_EQ(joint_l.render_groups().size(), 2u);
  EXPECT_EQ(joint_l.render_groups()[0], (std::vector<int>{0, 1, 2, 3}));
  EXPECT_EQ(joint_l.render_groups()[1], (std::vector<int>{4}));
  LikelihoodWorkspace ws(joint_l);
  const GalaxyParams p{0.2, -0.1, 0.25, 0.03, 0.01};
  const lensmc::FluxNormalEquations eq = joint_l.normal_equations(p, ws, 1);
  double rho[2] = {0, 0}, fisher[3] = {0, 0, 0};
  for (int e = 0; e < 5; ++e) {
    const Likelihood one(bank, {all[e]});
    LikelihoodWorkspace w1(one);
    const lensmc::FluxNormalEquations q = one.normal_equations(p, w1, 1);
    rho[0] += q.rho[0];
    rho[1] += q.rho[1];
    fisher[0] += q.fisher[0][0];
    fisher[1] += q.fisher[0][1];
    fisher[2] += q.fisher[1][1];
  }
  EXPECT_EQ(eq.rho[0], rho[0]);
  EXPECT_EQ(eq.rho[1], rho[1]);
  EXPECT_EQ(eq.fisher[0][0], fisher[0]);
  EXPECT_EQ(eq.fisher[0][1], fisher[1]);
  EXPECT_EQ(eq.fisher[1][1], fisher[2]);

  // joint(): -½ (DᵀWD + Σ_e χ²_e terms), the χ² terms summed in exposure order.
  const GalaxyParams ps[2] = {p, GalaxyParams{-0.3, 0.2, 0.4, -0.02, 0.05}};
  const double fluxes[4] = {120.0, 40.0, 60.0, 0.0};
  const double value = joint_l.joint(ps, fluxes, ws);
  double terms = 0.0;
  for (int e = 0; e < 5; ++e) {
    const Likelihood one(bank, {all[e]});
    LikelihoodWorkspace w1(one);
    terms += -2.0 * one.joint(ps, fluxes, w1) - one.data_chi2();
  }
  // Rounding of the re-assembly only: a wrong render would be off by far more.
  EXPECT_NEAR(value, -0.5 * (joint_l.data_chi2() + terms), 1e-11 * std::abs(value));
}

// Jacobians that differ by WCS rounding (1e-10 relative) share; by 1e-6 they do not.
TEST(SharedRender, JacobiansShareOnlyToRounding) {
  const auto bank = lensmc::testing::shared_bank();
  const auto conv = lensmc::testing::round_gaussian_convolver(48, 0.1);
  const Jacobian j{0.1, 0.0, 0.0, 0.1};
  Jacobian close = j, far = j;
  close.dudx *= 1.0 + 1e-10;
  far.dvdy *= 1.0 + 1e-6;
  std::vector<ExposureStamp> xs{stamp(conv, j, false, 1, {{24.0, 24.0}}),
                                stamp(conv, close, false, 2, {{24.0, 24.0}}),
                                stamp(conv, far, false, 3, {{24.0, 24.0}})};
  const Likelihood l(bank, xs);
  ASSERT_EQ(l.render_groups().size(), 2u);
  EXPECT_EQ(l.render_groups()[0], (std::vector<int>{0, 1}));
  EXPECT_EQ(l.render_groups()[1], (std::vector<int>{2}));
}

}  // namespace
