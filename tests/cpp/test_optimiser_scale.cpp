// maximise() with a gradient-algorithm scale separate from the derivative-free steps: on a
// function whose widths differ by 30x between parameters, scales in the ratio of the widths
// reach the same maximum in fewer value-and-gradient calls than scales that ignore them; the
// derivative-free path (GradientAlgorithm::none) ignores the scale bit for bit; bad scales are
// argument errors.
#include <gtest/gtest.h>
#include <lensmc/errors.hpp>
#include <lensmc/optimiser.hpp>

#include <Eigen/Dense>

#include <cmath>

using lensmc::GradientAlgorithm;
using lensmc::OptimiserConfig;
using lensmc::OptimiserResult;
using Eigen::VectorXd;

namespace {

/// ln L = -½ Σ ((x_i - c_i)/w_i)² - ¼ Σ ((x_i - c_i)/w_i)⁴: widths w = (0.3, 0.3, 0.01, 0.01).
struct Stretched {
  VectorXd c, w;
  Stretched() : c(4), w(4) {
    c << 0.2, -0.1, 0.05, -0.02;
    w << 0.3, 0.3, 0.01, 0.01;
  }
  double value(const double* x) const {
    const VectorXd d = (Eigen::Map<const VectorXd>(x, 4) - c).cwiseQuotient(w);
    return -0.5 * d.squaredNorm() - 0.25 * d.array().pow(4).sum();
  }
  double value_and_gradient(const double* x, double* g) const {
    const VectorXd d = (Eigen::Map<const VectorXd>(x, 4) - c).cwiseQuotient(w);
    Eigen::Map<VectorXd>(g, 4) = (-(d.array() + d.array().pow(3)) / w.array()).matrix();
    return value(x);
  }
};

}  // namespace

TEST(OptimiserScale, ScalesNearTheWidthsNeedFewerGradientCalls) {
  Stretched f;
  const VectorXd start = VectorXd::Zero(4), lower = VectorXd::Constant(4, -1.0),
                 upper = VectorXd::Constant(4, 1.0), step = VectorXd::Constant(4, 0.1);
  auto value = [&](const double* x) { return f.value(x); };
  auto both = [&](const double* x, double* g) { return f.value_and_gradient(x, g); };
  for (GradientAlgorithm algorithm : {GradientAlgorithm::lbfgs, GradientAlgorithm::slsqp}) {
    OptimiserConfig config;
    config.gradient_algorithm = algorithm;
    config.gradient_tolerance = 1e-8;
    const OptimiserResult flat = lensmc::maximise(value, both, start, lower, upper, step, step,
                                                  config, 1);
    const OptimiserResult scaled = lensmc::maximise(value, both, start, lower, upper, step,
                                                    3.0 * f.w, config, 1);
    ASSERT_TRUE(flat.ok && scaled.ok);
    EXPECT_FALSE(scaled.gradient_fallback);
    for (int i = 0; i < 4; ++i) {
      EXPECT_NEAR(scaled.x[i], f.c[i], 1e-3 * f.w[i]) << i;
      EXPECT_NEAR(flat.x[i], f.c[i], 1e-2 * f.w[i]) << i;
    }
    EXPECT_LT(scaled.gradient_evaluations, flat.gradient_evaluations)
        << lensmc::to_string(algorithm);
  }
}

TEST(OptimiserScale, TheDerivativeFreePathIgnoresTheScale) {
  Stretched f;
  const VectorXd start = VectorXd::Zero(4), lower = VectorXd::Constant(4, -1.0),
                 upper = VectorXd::Constant(4, 1.0), step = VectorXd::Constant(4, 0.1);
  auto value = [&](const double* x) { return f.value(x); };
  auto both = [&](const double* x, double* g) { return f.value_and_gradient(x, g); };
  const OptimiserConfig config;  // gradient_algorithm none
  const OptimiserResult a = lensmc::maximise(value, start, lower, upper, step, config, 7);
  const OptimiserResult b =
      lensmc::maximise(value, both, start, lower, upper, step, 3.0 * f.w, config, 7);
  EXPECT_EQ(a.x, b.x);
  EXPECT_EQ(a.value, b.value);
  EXPECT_EQ(a.evaluations, b.evaluations);
}

TEST(OptimiserScale, BadScalesAreArgumentErrors) {
  Stretched f;
  const VectorXd start = VectorXd::Zero(4), lower = VectorXd::Constant(4, -1.0),
                 upper = VectorXd::Constant(4, 1.0), step = VectorXd::Constant(4, 0.1);
  auto value = [&](const double* x) { return f.value(x); };
  auto both = [&](const double* x, double* g) { return f.value_and_gradient(x, g); };
  OptimiserConfig config;
  config.gradient_algorithm = GradientAlgorithm::slsqp;
  EXPECT_THROW(lensmc::maximise(value, both, start, lower, upper, step, VectorXd::Ones(3),
                                config, 1),
               lensmc::InvalidArgument);
  VectorXd zero = step;
  zero[2] = 0.0;
  EXPECT_THROW(lensmc::maximise(value, both, start, lower, upper, step, zero, config, 1),
               lensmc::InvalidArgument);
}
