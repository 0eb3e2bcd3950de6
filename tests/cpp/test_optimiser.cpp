// The two-stage maximiser (lensmc::maximise) on objectives whose maxima are known in closed
// form: a separable quadratic inside and outside its box, the Rosenbrock valley with and
// without an active bound, evaluation caps, NaN and -inf regions, the returned point being
// the best evaluated one, determinism, and argument checks.
#include <gtest/gtest.h>
#include <lensmc/errors.hpp>
#include <lensmc/optimiser.hpp>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <functional>
#include <limits>
#include <vector>

#include "test_support.hpp"

namespace {

using lensmc::maximise;
using lensmc::OptimiserConfig;
using lensmc::OptimiserResult;
using lensmc::testing::expect_invalid_argument_naming;

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kInf = std::numeric_limits<double>::infinity();

Eigen::VectorXd vec(std::initializer_list<double> values) {
  Eigen::VectorXd v(static_cast<Eigen::Index>(values.size()));
  Eigen::Index i = 0;
  for (double x : values) v[i++] = x;
  return v;
}

/// An objective that records every point it is asked for, with its value, so that a test
/// can compare the result with what was actually evaluated.
struct Recorder {
  std::function<double(const Eigen::VectorXd&)> f;
  std::vector<Eigen::VectorXd> points;
  std::vector<double> values;
  int dimension;

  Recorder(int n, std::function<double(const Eigen::VectorXd&)> function)
      : f(std::move(function)), dimension(n) {}

  std::function<double(const double*)> objective() {
    return [this](const double* x) {
      Eigen::VectorXd p = Eigen::Map<const Eigen::VectorXd>(x, dimension);
      const double value = f(p);
      points.push_back(p);
      values.push_back(value);
      return value;
    };
  }
  int calls() const { return static_cast<int>(values.size()); }
};

/// ln L = -Σ (x_i - a_i)² / (2 s_i²): separable, so its maximum over a box is the centre a
/// clipped to the box, component by component.
double quadratic(const Eigen::VectorXd& x, const Eigen::VectorXd& a, const Eigen::VectorXd& s) {
  return -0.5 * ((x - a).array() / s.array()).square().sum();
}

/// Minus the Rosenbrock function, (1 - x)² + 100 (y - x²)²: maximum 0 at (1, 1), at the end
/// of a curved, narrow valley.
double rosenbrock(const Eigen::VectorXd& p) {
  const double x = p[0], y = p[1];
  return -((1 - x) * (1 - x) + 100 * (y - x * x) * (y - x * x));
}

/// Settings that converge tightly: tests of where the maximum is should not depend on the
/// loose default tolerance (chosen to seed an MCMC, not to locate a maximum precisely).
OptimiserConfig precise() {
  OptimiserConfig c;
  c.powell_evaluations = 2000;
  c.simplex_evaluations = 4000;
  c.tolerance = 1e-14;
  return c;
}

bool same_bits(const Eigen::VectorXd& a, const Eigen::VectorXd& b) {
  return a.size() == b.size() && std::memcmp(a.data(), b.data(), sizeof(double) * a.size()) == 0;
}

/// The result is one of the evaluated points, the one with the highest value, inside the box,
/// and the evaluation count is the number of calls made.
void expect_best_of_evaluated(const OptimiserResult& r, const Recorder& recorder,
                              const Eigen::VectorXd& lower, const Eigen::VectorXd& upper) {
  EXPECT_EQ(r.evaluations, recorder.calls());
  double best = -kInf;
  int best_index = -1;
  for (int i = 0; i < recorder.calls(); ++i) {
    const Eigen::VectorXd& p = recorder.points[i];
    EXPECT_TRUE((p.array() >= lower.array()).all() && (p.array() <= upper.array()).all())
        << "evaluated outside the box: " << p.transpose();
    if (std::isfinite(recorder.values[i]) && recorder.values[i] > best) {
      best = recorder.values[i];
      best_index = i;
    }
  }
  ASSERT_GE(best_index, 0);
  EXPECT_EQ(r.value, best);
  EXPECT_TRUE(same_bits(r.x, recorder.points[best_index]));
}

// ============================================================================================
// Where the maximum is

TEST(Maximise, QuadraticInsideTheBoxIsFoundAtItsCentre) {
  // Scales differing by 100: the simplex must adapt its shape; the steps are the scales.
  const Eigen::VectorXd a = vec({0.3, -0.7, 1.5}), s = vec({0.05, 0.5, 5.0});
  const Eigen::VectorXd lower = vec({-1, -2, -10}), upper = vec({1, 2, 10});
  Recorder recorder(3, [&](const Eigen::VectorXd& x) { return quadratic(x, a, s); });
  const OptimiserResult r =
      maximise(recorder.objective(), vec({0, 0, 0}), lower, upper, s, precise(), 1);
  ASSERT_TRUE(r.ok);
  for (int i = 0; i < 3; ++i) EXPECT_NEAR(r.x[i], a[i], 1e-4 * s[i]) << i;
  EXPECT_NEAR(r.value, 0.0, 1e-8);
  expect_best_of_evaluated(r, recorder, lower, upper);
}

TEST(Maximise, QuadraticOutsideTheBoxIsFoundAtTheClippedCentre) {
  // Centre (2, -3, 0.5) in the box [-1, 1]²×[0, 1]: the maximum is at (1, -1, 0.5), on two
  // faces, with value -(1² + 2²)/2.
  const Eigen::VectorXd a = vec({2, -3, 0.5}), s = vec({1, 1, 1});
  const Eigen::VectorXd lower = vec({-1, -1, 0}), upper = vec({1, 1, 1});
  Recorder recorder(3, [&](const Eigen::VectorXd& x) { return quadratic(x, a, s); });
  const OptimiserResult r =
      maximise(recorder.objective(), vec({0, 0, 0.9}), lower, upper, vec({0.1, 0.1, 0.1}),
               precise(), 2);
  ASSERT_TRUE(r.ok);
  EXPECT_NEAR(r.x[0], 1.0, 1e-6);
  EXPECT_NEAR(r.x[1], -1.0, 1e-6);
  EXPECT_NEAR(r.x[2], 0.5, 1e-4);
  EXPECT_NEAR(r.value, -2.5, 1e-6);
  expect_best_of_evaluated(r, recorder, lower, upper);
}

TEST(Maximise, RosenbrockValleyIsFollowedToItsEnd) {
  const Eigen::VectorXd lower = vec({-2, -1}), upper = vec({2, 3});
  Recorder recorder(2, rosenbrock);
  const OptimiserResult r = maximise(recorder.objective(), vec({-1.2, 1.0}), lower, upper,
                                     vec({0.1, 0.1}), precise(), 3);
  ASSERT_TRUE(r.ok);
  EXPECT_NEAR(r.x[0], 1.0, 1e-4);
  EXPECT_NEAR(r.x[1], 1.0, 2e-4);
  EXPECT_GT(r.value, -1e-8);
  expect_best_of_evaluated(r, recorder, lower, upper);
}

TEST(Maximise, RosenbrockWithAnActiveBoundStopsOnTheBound) {
  // With x <= 0.5 every point has (1 - x)² >= 0.25, reached only at x = 0.5, y = x² = 0.25:
  // the maximum is (0.5, 0.25), value -0.25, on the bound.
  const Eigen::VectorXd lower = vec({-2, -1}), upper = vec({0.5, 3});
  Recorder recorder(2, rosenbrock);
  const OptimiserResult r = maximise(recorder.objective(), vec({-1.2, 1.0}), lower, upper,
                                     vec({0.1, 0.1}), precise(), 4);
  ASSERT_TRUE(r.ok);
  EXPECT_NEAR(r.x[0], 0.5, 1e-6);
  EXPECT_NEAR(r.x[1], 0.25, 1e-5);
  EXPECT_NEAR(r.value, -0.25, 1e-8);
  expect_best_of_evaluated(r, recorder, lower, upper);
}

TEST(Maximise, DefaultSettingsGetWithinTheirToleranceOfTheMaximum) {
  // The defaults stop when a step gains less than 0.01 in ln L: on a unit quadratic in 5
  // dimensions that leaves the value within a few tolerances of the maximum, i.e. well inside
  // the 1σ region (ln L = -0.5), which is all a start point for the sampler needs.
  const Eigen::VectorXd a = vec({0.2, -0.1, 0.4, 0.0, -0.3}), s = Eigen::VectorXd::Ones(5);
  const Eigen::VectorXd lower = Eigen::VectorXd::Constant(5, -3), upper = -lower;
  Recorder recorder(5, [&](const Eigen::VectorXd& x) { return quadratic(x, a, s); });
  const OptimiserConfig defaults;
  const OptimiserResult r = maximise(recorder.objective(), Eigen::VectorXd::Constant(5, 1.5),
                                     lower, upper, Eigen::VectorXd::Constant(5, 0.5), defaults, 5);
  ASSERT_TRUE(r.ok);
  EXPECT_GT(r.value, -0.1);
  EXPECT_LE(r.evaluations, defaults.powell_evaluations +
                               (defaults.simplex_restarts + 1) * defaults.simplex_evaluations);
  expect_best_of_evaluated(r, recorder, lower, upper);
}

// ============================================================================================
// Evaluation caps

TEST(Maximise, EvaluationCapsAreHonoured) {
  // Rosenbrock from far away needs thousands of evaluations: every cap below binds. The
  // simplex stage stops exactly at its cap. NLopt's PRAXIS checks its budget only between
  // line-search steps and overshoots it: by at most three evaluations over every cap from 1 to
  // 400 on this problem (the loop below checks every other cap up to 150). The Powell stage's
  // cap is nominal; stopping it exactly would change every stored result, so the overshoot
  // is bounded here rather than fixed.
  constexpr int kPraxisOvershoot = 3;
  const Eigen::VectorXd lower = vec({-2, -1}), upper = vec({2, 3}), step = vec({0.1, 0.1});
  struct Case {
    int powell, simplex, restarts;
  };
  std::vector<Case> cases = {{0, 30, 0}, {0, 1, 0}, {0, 20, 3}, {10, 15, 2}, {40, 25, 0}};
  for (int powell = 1; powell <= 150; powell += 2) cases.push_back({powell, 0, 0});
  int worst_overshoot = 0;
  for (const Case& c : cases) {
    OptimiserConfig config = precise();
    config.powell_evaluations = c.powell;
    config.simplex_evaluations = c.simplex;
    config.simplex_restarts = c.restarts;
    Recorder recorder(2, rosenbrock);
    const OptimiserResult r =
        maximise(recorder.objective(), vec({-1.2, 1.0}), lower, upper, step, config, 6);
    const int cap = c.powell + (c.restarts + 1) * c.simplex;
    const int allowed = cap + (c.powell > 0 ? kPraxisOvershoot : 0);
    EXPECT_LE(recorder.calls(), allowed) << c.powell << " " << c.simplex << " " << c.restarts;
    EXPECT_GE(recorder.calls(), std::min(cap, 1 + c.powell));  // the budget is used
    worst_overshoot = std::max(worst_overshoot, recorder.calls() - cap);
    EXPECT_TRUE(r.ok);
    EXPECT_GE(r.value, rosenbrock(vec({-1.2, 1.0})));  // never worse than the start
    expect_best_of_evaluated(r, recorder, lower, upper);
  }
  RecordProperty("worst_praxis_overshoot", worst_overshoot);
}

TEST(Maximise, NoEvaluationsAllowedReturnsTheStartUnevaluated) {
  OptimiserConfig config;
  config.powell_evaluations = 0;
  config.simplex_evaluations = 0;
  Recorder recorder(2, rosenbrock);
  const Eigen::VectorXd start = vec({0.3, 0.4});
  const OptimiserResult r = maximise(recorder.objective(), start, vec({-1, -1}), vec({1, 1}),
                                     vec({0.1, 0.1}), config, 7);
  EXPECT_EQ(recorder.calls(), 0);
  EXPECT_EQ(r.evaluations, 0);
  EXPECT_FALSE(r.ok);
  EXPECT_TRUE(same_bits(r.x, start));
  EXPECT_EQ(r.value, -kInf);
}

// ============================================================================================
// Non-finite objective values

TEST(Maximise, NaNRegionIsAvoidedAndTheBestFinitePointReturned) {
  // The quadratic's centre (0.8, 0.2) lies where the objective is NaN (x > 0.5): the best
  // finite value is -(0.3²)/2 = -0.045 at (0.5, 0.2). A non-finite value is never returned.
  const Eigen::VectorXd a = vec({0.8, 0.2}), s = vec({1, 1});
  const Eigen::VectorXd lower = vec({-1, -1}), upper = vec({1, 1});
  Recorder recorder(2, [&](const Eigen::VectorXd& x) {
    return x[0] > 0.5 ? kNaN : quadratic(x, a, s);
  });
  const OptimiserResult r = maximise(recorder.objective(), vec({-0.5, -0.5}), lower, upper,
                                     vec({0.2, 0.2}), precise(), 8);
  ASSERT_TRUE(r.ok);
  EXPECT_LE(r.x[0], 0.5);
  EXPECT_TRUE(std::isfinite(r.value));
  EXPECT_GT(r.value, -0.045 - 0.005);  // close to the edge of the allowed region
  EXPECT_LE(r.value, -0.045);          // and not beyond it
  int nan_calls = 0;
  for (double v : recorder.values) nan_calls += std::isnan(v);
  EXPECT_GT(nan_calls, 0);  // the region was probed, so this test tests something
  expect_best_of_evaluated(r, recorder, lower, upper);
}

TEST(Maximise, MinusInfinityRegionIsAvoided) {
  // ln L = -inf outside the disc x² + y² < 1 (a prior's support), centre (2, 0): the best
  // point is (1, 0) on the circle, value -1/2.
  const Eigen::VectorXd a = vec({2, 0}), s = vec({1, 1});
  const Eigen::VectorXd lower = vec({-3, -3}), upper = vec({3, 3});
  Recorder recorder(2, [&](const Eigen::VectorXd& x) {
    return x.squaredNorm() < 1 ? quadratic(x, a, s) : -kInf;
  });
  const OptimiserResult r = maximise(recorder.objective(), vec({0, 0.5}), lower, upper,
                                     vec({0.2, 0.2}), precise(), 9);
  ASSERT_TRUE(r.ok);
  // A simplex creeps along a curved hard wall slowly: near the optimum, far above the start's
  // -2.125, and never on the wrong side of the wall.
  EXPECT_LT(r.x.squaredNorm(), 1.0);
  EXPECT_GT(r.value, -0.55);
  EXPECT_GT(r.x[0], 0.95);
  expect_best_of_evaluated(r, recorder, lower, upper);
}

TEST(Maximise, StartInAnInvalidRegionStillFindsTheFiniteMaximum) {
  // The start (-0.9, -0.9) is in a NaN corner; the steps reach the valid region from there.
  const Eigen::VectorXd a = vec({0.25, 0.25}), s = vec({0.5, 0.5});
  const Eigen::VectorXd lower = vec({-1, -1}), upper = vec({1, 1});
  Recorder recorder(2, [&](const Eigen::VectorXd& x) {
    return x[0] + x[1] < -1.5 ? kNaN : quadratic(x, a, s);
  });
  const OptimiserResult r = maximise(recorder.objective(), vec({-0.9, -0.9}), lower, upper,
                                     vec({0.5, 0.5}), precise(), 10);
  ASSERT_TRUE(r.ok);
  EXPECT_NEAR(r.x[0], 0.25, 1e-4);
  EXPECT_NEAR(r.x[1], 0.25, 1e-4);
  expect_best_of_evaluated(r, recorder, lower, upper);
}

TEST(Maximise, NothingFiniteIsNotOkAndReturnsTheStart) {
  for (double value : {kNaN, -kInf, kInf}) {
    Recorder recorder(2, [value](const Eigen::VectorXd&) { return value; });
    const Eigen::VectorXd start = vec({0.1, -0.2});
    const OptimiserResult r = maximise(recorder.objective(), start, vec({-1, -1}), vec({1, 1}),
                                       vec({0.1, 0.1}), OptimiserConfig(), 11);
    EXPECT_FALSE(r.ok) << value;
    EXPECT_TRUE(same_bits(r.x, start)) << value;
    EXPECT_EQ(r.value, -kInf) << value;
    EXPECT_GT(r.evaluations, 0) << value;
    EXPECT_EQ(r.evaluations, recorder.calls()) << value;
  }
}

// ============================================================================================
// Determinism and arguments

TEST(Maximise, SameInputsAndSeedGiveBitIdenticalResults) {
  const Eigen::VectorXd lower = vec({-2, -1}), upper = vec({2, 3});
  OptimiserConfig config;  // the defaults: both stages run, PRAXIS draws random numbers
  const std::function<double(const double*)> objective = [](const double* x) {
    return rosenbrock(Eigen::Map<const Eigen::VectorXd>(x, 2));
  };
  auto run = [&](unsigned long seed) {
    return maximise(objective, vec({-1.2, 1.0}), lower, upper, vec({0.1, 0.1}), config, seed);
  };
  const OptimiserResult a = run(42);
  const OptimiserResult b = run(42);
  EXPECT_TRUE(same_bits(a.x, b.x));
  EXPECT_EQ(std::memcmp(&a.value, &b.value, sizeof a.value), 0);
  EXPECT_EQ(a.evaluations, b.evaluations);
  // Another call in between (another seed) does not disturb the next one with seed 42.
  run(7);
  const OptimiserResult c = run(42);
  EXPECT_TRUE(same_bits(a.x, c.x));
  EXPECT_EQ(a.evaluations, c.evaluations);
}

TEST(Maximise, BadArgumentsThrowNamingTheArgument) {
  const auto f = [](const double*) { return 0.0; };
  const Eigen::VectorXd two = vec({0, 0}), lo = vec({-1, -1}), hi = vec({1, 1});
  const Eigen::VectorXd step = vec({0.1, 0.1});
  const OptimiserConfig ok;
  expect_invalid_argument_naming([&] { maximise(f, Eigen::VectorXd(0), Eigen::VectorXd(0),
                                                Eigen::VectorXd(0), Eigen::VectorXd(0), ok, 0); },
                                 "start");
  expect_invalid_argument_naming([&] { maximise(f, two, vec({-1}), hi, step, ok, 0); }, "bounds");
  expect_invalid_argument_naming([&] { maximise(f, two, lo, vec({1, 1, 1}), step, ok, 0); },
                                 "bounds");
  expect_invalid_argument_naming([&] { maximise(f, two, lo, hi, vec({0.1}), ok, 0); }, "bounds");
  expect_invalid_argument_naming([&] { maximise(f, vec({2, 0}), lo, hi, step, ok, 0); }, "start");
  expect_invalid_argument_naming([&] { maximise(f, two, lo, hi, vec({0.1, 0}), ok, 0); }, "step");
  expect_invalid_argument_naming([&] { maximise(f, two, lo, hi, vec({0.1, kNaN}), ok, 0); },
                                 "step");
  struct Bad {
    void (*set)(OptimiserConfig&);
    const char* name;
  };
  const Bad bad[] = {
      {[](OptimiserConfig& c) { c.powell_evaluations = -1; }, "optimiser.powell_evaluations"},
      {[](OptimiserConfig& c) { c.simplex_evaluations = -1; }, "optimiser.simplex_evaluations"},
      {[](OptimiserConfig& c) { c.tolerance = 0; }, "optimiser.tolerance"},
      {[](OptimiserConfig& c) { c.tolerance = kNaN; }, "optimiser.tolerance"},
      {[](OptimiserConfig& c) { c.simplex_restarts = -1; }, "optimiser.simplex_restarts"},
  };
  for (const Bad& b : bad) {
    OptimiserConfig config;
    b.set(config);
    expect_invalid_argument_naming([&] { maximise(f, two, lo, hi, step, config, 0); }, b.name);
  }
}

}  // namespace
