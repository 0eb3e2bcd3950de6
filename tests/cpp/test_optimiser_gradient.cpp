// The gradient path of maximise(): each NLopt gradient algorithm finds the maximum of a
// correlated, non-quadratic function and of a maximum on a bound; the default
// (GradientAlgorithm::none) is the derivative-free result bit for bit; a non-finite value
// or gradient falls back to the derivative-free path, flagged; and on a real flux-marginalised
// likelihood the gradient MAP agrees with a tightly converged reference to a small fraction
// of the posterior width (L-BFGS: 0.02σ), at a quarter or less of the derivative-free
// path's calls (a value and gradient costs about 2.3 values: see benchmarks/README.md).
#include <gtest/gtest.h>
#include <lensmc/galaxy_renderer.hpp>
#include <lensmc/likelihood.hpp>
#include <lensmc/optimiser.hpp>
#include <lensmc/rng.hpp>

#include <Eigen/Dense>

#include <cmath>
#include <memory>
#include <vector>

#include "test_support.hpp"

using lensmc::GradientAlgorithm;
using lensmc::OptimiserConfig;
using lensmc::OptimiserResult;
using Eigen::VectorXd;

namespace {

const GradientAlgorithm kAlgorithms[] = {GradientAlgorithm::lbfgs, GradientAlgorithm::tnewton,
                                          GradientAlgorithm::slsqp};

/// f(x) = -½ (x - c)ᵀ A (x - c) - ¼ Σ (x_i - c_i)⁴ with a correlated A: maximum at c.
struct Bowl {
  VectorXd c;
  Eigen::MatrixXd a;
  Bowl() : c(5), a(5, 5) {
    c << 0.3, -0.2, 0.45, 0.05, -0.08;
    Eigen::MatrixXd b(5, 5);
    b << 3, 1, 0.5, 0, 0.2,  //
        1, 2, 0.3, 0.1, 0,   //
        0.5, 0.3, 4, 0.2, 0.1,  //
        0, 0.1, 0.2, 1, 0.4,  //
        0.2, 0, 0.1, 0.4, 2;
    a = 50.0 * b * b.transpose();
  }
  double value(const double* x) const {
    const VectorXd d = Eigen::Map<const VectorXd>(x, 5) - c;
    return -0.5 * d.dot(a * d) - 0.25 * d.array().pow(4).sum();
  }
  double value_and_gradient(const double* x, double* g) const {
    const VectorXd d = Eigen::Map<const VectorXd>(x, 5) - c;
    Eigen::Map<VectorXd>(g, 5) = -(a * d) - d.array().pow(3).matrix();
    return value(x);
  }
};

struct Box {
  VectorXd start, lower, upper, step;
  Box() : start(5), lower(5), upper(5), step(5) {
    start << 0.0, 0.0, 0.3, 0.0, 0.0;
    lower << -0.99, -0.99, 0.0, -0.3, -0.3;
    upper << 0.99, 0.99, 2.0, 0.3, 0.3;
    step << 0.1, 0.1, 0.1, 0.05, 0.05;
  }
};

TEST(OptimiserGradient, EveryAlgorithmFindsTheMaximum) {
  const Bowl f;
  const Box box;
  auto value = [&](const double* x) { return f.value(x); };
  auto both = [&](const double* x, double* g) { return f.value_and_gradient(x, g); };
  const OptimiserResult free_result =
      lensmc::maximise(value, box.start, box.lower, box.upper, box.step, OptimiserConfig{}, 1);
  for (GradientAlgorithm algorithm : kAlgorithms) {
    OptimiserConfig config;
    config.gradient_algorithm = algorithm;
    const OptimiserResult r =
        lensmc::maximise(value, both, box.start, box.lower, box.upper, box.step, config, 1);
    SCOPED_TRACE(lensmc::to_string(algorithm));
    ASSERT_TRUE(r.ok);
    EXPECT_FALSE(r.gradient_fallback);
    EXPECT_EQ(r.evaluations, 0);  // no value-only calls
    EXPECT_GT(r.gradient_evaluations, 0);
    EXPECT_LT((r.x - f.c).norm(), 1e-3);
    EXPECT_GE(r.value, free_result.value - 1e-6);
    // At most a fifth of the derivative-free path's calls (measured: 17-19 against 155).
    EXPECT_LT(5 * r.gradient_evaluations, free_result.evaluations);
  }
}

TEST(OptimiserGradient, MaximumOnABound) {
  // The unconstrained maximum is outside the box along x0: the result is on the bound.
  Bowl f;
  f.c[0] = 1.5;
  const Box box;
  auto value = [&](const double* x) { return f.value(x); };
  auto both = [&](const double* x, double* g) { return f.value_and_gradient(x, g); };
  for (GradientAlgorithm algorithm : kAlgorithms) {
    OptimiserConfig config;
    config.gradient_algorithm = algorithm;
    const OptimiserResult r =
        lensmc::maximise(value, both, box.start, box.lower, box.upper, box.step, config, 1);
    SCOPED_TRACE(lensmc::to_string(algorithm));
    ASSERT_TRUE(r.ok);
    EXPECT_NEAR(r.x[0], 0.99, 1e-6);
    for (int i = 0; i < 5; ++i) {
      EXPECT_GE(r.x[i], box.lower[i]);
      EXPECT_LE(r.x[i], box.upper[i]);
    }
  }
}

TEST(OptimiserGradient, RestartsNeverMakeTheResultWorse) {
  const Bowl f;
  const Box box;
  auto value = [&](const double* x) { return f.value(x); };
  auto both = [&](const double* x, double* g) { return f.value_and_gradient(x, g); };
  for (GradientAlgorithm algorithm : kAlgorithms) {
    OptimiserConfig config;
    config.gradient_algorithm = algorithm;
    config.gradient_tolerance = 1.0;  // stop early, so that a restart has work to do
    const OptimiserResult once =
        lensmc::maximise(value, both, box.start, box.lower, box.upper, box.step, config, 1);
    config.gradient_restarts = 3;
    const OptimiserResult restarted =
        lensmc::maximise(value, both, box.start, box.lower, box.upper, box.step, config, 1);
    SCOPED_TRACE(lensmc::to_string(algorithm));
    EXPECT_GE(restarted.value, once.value);
    EXPECT_GE(restarted.gradient_evaluations, once.gradient_evaluations);
    EXPECT_LE(restarted.gradient_evaluations, config.gradient_evaluations);
  }
}

TEST(OptimiserGradient, DefaultIsTheDerivativeFreePathBitForBit) {
  const Bowl f;
  const Box box;
  auto value = [&](const double* x) { return f.value(x); };
  int gradient_calls = 0;
  auto both = [&](const double* x, double* g) {
    ++gradient_calls;
    return f.value_and_gradient(x, g);
  };
  const OptimiserConfig config;  // gradient_algorithm = none
  const OptimiserResult a =
      lensmc::maximise(value, box.start, box.lower, box.upper, box.step, config, 7);
  const OptimiserResult b =
      lensmc::maximise(value, both, box.start, box.lower, box.upper, box.step, config, 7);
  EXPECT_EQ(gradient_calls, 0);
  EXPECT_EQ(a.evaluations, b.evaluations);
  EXPECT_EQ(a.value, b.value);
  EXPECT_EQ(a.x, b.x);
  EXPECT_FALSE(b.gradient_fallback);
  // An empty gradient function is the same as none, whatever the algorithm asked for.
  OptimiserConfig lbfgs;
  lbfgs.gradient_algorithm = GradientAlgorithm::lbfgs;
  const OptimiserResult c = lensmc::maximise(value, lensmc::GradientObjective{}, box.start,
                                             box.lower, box.upper, box.step, lbfgs, 7);
  EXPECT_EQ(a.x, c.x);
}

TEST(OptimiserGradient, NonFiniteGradientFallsBackAndSaysSo) {
  const Bowl f;
  const Box box;
  auto value = [&](const double* x) { return f.value(x); };
  // The gradient is NaN on the way to the maximum (x0 > 0.15): the gradient algorithm
  // stops there and the derivative-free path finishes the job.
  auto both = [&](const double* x, double* g) {
    const double v = f.value_and_gradient(x, g);
    if (x[0] > 0.15) g[1] = NAN;
    return v;
  };
  for (GradientAlgorithm algorithm : kAlgorithms) {
    OptimiserConfig config;
    config.gradient_algorithm = algorithm;
    const OptimiserResult r =
        lensmc::maximise(value, both, box.start, box.lower, box.upper, box.step, config, 3);
    SCOPED_TRACE(lensmc::to_string(algorithm));
    ASSERT_TRUE(r.ok);
    EXPECT_TRUE(r.gradient_fallback);
    EXPECT_GT(r.evaluations, 0);
    EXPECT_TRUE(std::isfinite(r.value));
    EXPECT_LT((r.x - f.c).norm(), 0.05);
  }
  // A value that is not finite from the start: nothing to step from, the fallback runs.
  auto broken = [&](const double*, double* g) {
    for (int i = 0; i < 5; ++i) g[i] = 0.0;
    return NAN;
  };
  OptimiserConfig config;
  config.gradient_algorithm = GradientAlgorithm::lbfgs;
  const OptimiserResult r =
      lensmc::maximise(value, broken, box.start, box.lower, box.upper, box.step, config, 3);
  EXPECT_TRUE(r.gradient_fallback);
  EXPECT_TRUE(r.ok);
  EXPECT_EQ(r.gradient_evaluations, 1);
}

TEST(OptimiserGradient, RejectsBadSettings) {
  OptimiserConfig config;
  config.gradient_evaluations = 0;
  lensmc::testing::expect_invalid_argument_naming([&] { config.validate(); },
                                                  "optimiser.gradient_evaluations");
  config = OptimiserConfig{};
  config.gradient_tolerance = -1.0;
  lensmc::testing::expect_invalid_argument_naming([&] { config.validate(); },
                                                  "optimiser.gradient_tolerance");
  config = OptimiserConfig{};
  config.gradient_restarts = -1;
  lensmc::testing::expect_invalid_argument_naming([&] { config.validate(); },
                                                  "optimiser.gradient_restarts");
  config = OptimiserConfig{};
  config.gradient_algorithm = static_cast<GradientAlgorithm>(9);
  lensmc::testing::expect_invalid_argument_naming([&] { config.validate(); },
                                                  "optimiser.gradient_algorithm");
}

// --- on a real likelihood -----------------------------------------------------------------

std::vector<double> gaussian_psf(int size, double sigma) {
  std::vector<double> g(static_cast<std::size_t>(size) * size);
  const double c = (size - 1) / 2;
  for (int i = 0; i < size; ++i)
    for (int j = 0; j < size; ++j)
      g[i * size + j] = std::exp(-0.5 * ((i - c) * (i - c) + (j - c) * (j - c)) / (sigma * sigma));
  return g;
}

TEST(OptimiserGradient, LikelihoodMapAgreesWithAReferenceInFewerCalls) {
  auto bank = std::make_shared<const lensmc::TemplateBank>();
  const std::vector<double> psf = gaussian_psf(45, 2.2);
  lensmc::ConvolverConfig cc;
  cc.stamp_size = 48;
  auto conv = std::make_shared<const lensmc::PSFConvolver>(lensmc::PSFImage{psf.data(), 45, 45}, cc);
  const lensmc::GalaxyParams truth{0.25, -0.15, 0.35, 0.02, -0.01};
  lensmc::Rng rng(42);
  int tested = 0;
  for (int noise = 0; noise < 3; ++noise) {
    lensmc::ExposureStamp x;
    x.convolver = conv;
    x.positions = {{24.0, 24.0}};
    {
      const lensmc::GalaxyRenderer r(bank, conv, x.jacobian);
      lensmc::RenderWorkspace ws(*conv);
      std::vector<double> d(48 * 48), b(48 * 48);
      r.render(truth, ws, d.data(), b.data());
      x.data.resize(d.size());
      for (std::size_t i = 0; i < d.size(); ++i) x.data[i] = 60 * d[i] + 20 * b[i] + rng.normal();
    }
    x.weight.assign(x.data.size(), 1.0);
    for (int i = 30; i < 36; ++i) x.weight[i * 48 + 10] = 0.0;  // masked: pixel sums
    const lensmc::Likelihood l(bank, {x});
    lensmc::LikelihoodWorkspace ws(l);
    auto value = [&](const double* p) { return l.marginal({p[0], p[1], p[2], p[3], p[4]}, ws); };
    auto both = [&](const double* p, double* g) {
      return l.marginal_gradient({p[0], p[1], p[2], p[3], p[4]}, ws, g);
    };
    Box box;
    // |e| < 1 inside the box, so the likelihood is defined everywhere the optimiser goes.
    box.lower.head(2).setConstant(-0.7);
    box.upper.head(2).setConstant(0.7);
    OptimiserConfig reference_config;
    reference_config.tolerance = 1e-9;
    reference_config.simplex_evaluations = 4000;
    reference_config.simplex_restarts = 10;
    const OptimiserResult reference =
        lensmc::maximise(value, box.start, box.lower, box.upper, box.step, reference_config, 5);
    const OptimiserResult today =
        lensmc::maximise(value, box.start, box.lower, box.upper, box.step, OptimiserConfig{}, 5);
    // Posterior covariance at the reference: -H⁻¹, H by central differences of the gradient.
    Eigen::MatrixXd h(5, 5);
    for (int i = 0; i < 5; ++i) {
      VectorXd p = reference.x, q = reference.x;
      const double s = 1e-5;
      p[i] += s;
      q[i] -= s;
      double gp[5], gq[5];
      both(p.data(), gp);
      both(q.data(), gq);
      for (int j = 0; j < 5; ++j) h(j, i) = (gp[j] - gq[j]) / (2 * s);
    }
    const Eigen::MatrixXd covariance = -(0.5 * (h + h.transpose())).inverse();
    for (GradientAlgorithm algorithm : kAlgorithms) {
      OptimiserConfig config;
      config.gradient_algorithm = algorithm;
      const OptimiserResult r =
          lensmc::maximise(value, both, box.start, box.lower, box.upper, box.step, config, 5);
      SCOPED_TRACE(std::string(lensmc::to_string(algorithm)) + " noise " + std::to_string(noise));
      ASSERT_TRUE(r.ok);
      EXPECT_FALSE(r.gradient_fallback);
      // L-BFGS reaches the maximum (its ftol is 1e-4 in ln L); SLSQP can stop a little short
      // of it, as the derivative-free path does (ftol 1e-2), and truncated Newton takes more
      // calls: each is held to what it was measured to do.
      const bool lbfgs = algorithm == GradientAlgorithm::lbfgs;
      for (int i = 0; i < 5; ++i) {
        const double sigma = std::sqrt(covariance(i, i));
        EXPECT_LT(std::abs(r.x[i] - reference.x[i]), (lbfgs ? 0.02 : 0.2) * sigma) << i;
      }
      EXPECT_GE(r.value, today.value - 1e-2);
      if (algorithm != GradientAlgorithm::tnewton) {
        EXPECT_LE(4 * r.gradient_evaluations, today.evaluations)
            << r.gradient_evaluations << " gradient calls against " << today.evaluations;
      } else {
        EXPECT_LT(r.gradient_evaluations, today.evaluations);
      }
      ++tested;
    }
  }
  EXPECT_EQ(tested, 9);
}

}  // namespace
