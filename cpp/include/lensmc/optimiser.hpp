#pragma once
/// @file optimiser.hpp
/// Derivative-free pre-optimisation with NLopt: a Powell-type conjugate-direction search
/// capped at a few evaluations, then a downhill simplex (Sect. 2.3 of the paper).

#include <Eigen/Core>

#include <functional>

namespace lensmc {

/// Settings of the two-stage maximiser.
struct OptimiserConfig {
  /// Evaluations allowed to the Powell stage (NLopt LN_PRAXIS); 0 skips it.
  int powell_evaluations = 100;
  /// Evaluations allowed to the simplex stage (NLopt LN_NELDERMEAD); 0 skips it.
  int simplex_evaluations = 400;
  /// The simplex stops when one step changes ln L by less than this (absolute): 1/50 of
  /// the 0.5 by which ln L drops at 1σ, so the optimum is well inside the posterior's core
  /// (it only seeds the MCMC) at a tenth fewer likelihood calls than 1e-4.
  double tolerance = 1e-2;
  /// Restart the simplex from its best point, with a fresh simplex, up to this many times
  /// while a run still improves ln L by more than 10 × tolerance: simplices collapse in
  /// many dimensions (joint fits have 7 per object) and stop short of the maximum.
  int simplex_restarts = 3;

  /// The schema of this struct: calls visit(name, member pointer, docstring) for every
  /// field, in declaration order. The Python bindings, serialisation (config_to_dict) and the
  /// completeness test (test_config_schema) all go through it, so a new field must be listed
  /// here as well.
  template <class Visitor>
  static void for_each_field(Visitor&& visit) {
    visit("powell_evaluations", &OptimiserConfig::powell_evaluations,
          "Evaluations allowed to the Powell stage (per object); 0 skips it.");
    visit("simplex_evaluations", &OptimiserConfig::simplex_evaluations,
          "Evaluations allowed to the simplex stage (per object); 0 skips it.");
    visit("tolerance", &OptimiserConfig::tolerance,
          "The simplex stops when a step changes ln L by less than this (absolute).");
    visit("simplex_restarts", &OptimiserConfig::simplex_restarts,
          "Restarts of the simplex from its best point while a run still improves ln L by "
          "more than 10 x tolerance.");
  }

  /// Throw InvalidArgument naming the first field that is out of range.
  void validate() const;
};

/// Outcome of a maximisation.
struct OptimiserResult {
  Eigen::VectorXd x;         ///< best point found (inside the bounds)
  double value = -INFINITY;  ///< objective there
  int evaluations = 0;       ///< objective calls made
  bool ok = false;           ///< a finite value was found
};

/// Maximise `objective` inside the box [lower, upper] from `start`, with initial step sizes
/// `step`. Non-finite objective values count as -inf (the point is avoided, never returned).
/// `seed` seeds the random steps of the Powell stage, so the result depends on the inputs
/// only. Throws InvalidArgument for inconsistent sizes or a start outside the box.
OptimiserResult maximise(const std::function<double(const double*)>& objective,
                         const Eigen::VectorXd& start, const Eigen::VectorXd& lower,
                         const Eigen::VectorXd& upper, const Eigen::VectorXd& step,
                         const OptimiserConfig& config, unsigned long seed);

}  // namespace lensmc
