#pragma once
/// @file optimiser.hpp
/// Pre-optimisation with NLopt: by default derivative-free, a Powell-type conjugate-direction
/// search capped at a few evaluations, then a downhill simplex (Sect. 2.3 of the paper);
/// optionally a bound-constrained gradient algorithm, with the derivative-free path as its
/// fallback.

#include <Eigen/Core>

#include <functional>

namespace lensmc {

/// Bound-constrained gradient algorithms of NLopt that the maximiser can use.
enum class GradientAlgorithm : int {
  none = 0,     ///< derivative-free only (the paper's path)
  lbfgs = 1,    ///< NLopt LD_LBFGS: limited-memory quasi-Newton
  tnewton = 2,  ///< NLopt LD_TNEWTON_PRECOND_RESTART: preconditioned truncated Newton
  slsqp = 3,    ///< NLopt LD_SLSQP: sequential quadratic programming
};

/// Name of an algorithm ("none", "lbfgs", "tnewton", "slsqp").
const char* to_string(GradientAlgorithm algorithm);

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
  /// Gradient algorithm for maximise() calls that are given a gradient; none (the default)
  /// keeps the derivative-free path, bit for bit.
  GradientAlgorithm gradient_algorithm = GradientAlgorithm::none;
  /// Value-and-gradient evaluations allowed to the gradient algorithm.
  int gradient_evaluations = 150;
  /// The gradient algorithm stops when one step changes ln L by less than this (absolute),
  /// or moves every parameter by less than 1e-6 of its initial step.
  double gradient_tolerance = 1e-4;
  /// Restart the gradient algorithm from its best point, with a fresh model of the
  /// curvature, up to this many times while a run still improves ln L by more than
  /// 10 × gradient_tolerance. Off by default: on simulated stamps a restart cost 5-10 calls
  /// and never moved the result (an L-BFGS run that stops short stops at a local maximum).
  int gradient_restarts = 0;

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
    visit("gradient_algorithm", &OptimiserConfig::gradient_algorithm,
          "Gradient algorithm (none, lbfgs, tnewton, slsqp) where a gradient is given; none "
          "keeps the derivative-free path.");
    visit("gradient_evaluations", &OptimiserConfig::gradient_evaluations,
          "Value-and-gradient evaluations allowed to the gradient algorithm.");
    visit("gradient_tolerance", &OptimiserConfig::gradient_tolerance,
          "The gradient algorithm stops when a step changes ln L by less than this.");
    visit("gradient_restarts", &OptimiserConfig::gradient_restarts,
          "Restarts of the gradient algorithm from its best point while it still improves.");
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
  int gradient_evaluations = 0;    ///< value-and-gradient calls made
  /// The gradient algorithm was asked for but not used to the end: a value or gradient was
  /// not finite, or it stopped without a finite value, so the derivative-free path ran from
  /// the best point it had. Informational: the result is the derivative-free one.
  bool gradient_fallback = false;
};

/// An objective with its gradient: returns f(x) and writes ∂f/∂x_i into gradient[i].
using GradientObjective = std::function<double(const double* x, double* gradient)>;

/// Maximise `objective` inside the box [lower, upper] from `start`, with initial step sizes
/// `step`. Non-finite objective values count as -inf (the point is avoided, never returned).
/// `seed` seeds the random steps of the Powell stage, so the result depends on the inputs
/// only. Throws InvalidArgument for inconsistent sizes or a start outside the box.
OptimiserResult maximise(const std::function<double(const double*)>& objective,
                         const Eigen::VectorXd& start, const Eigen::VectorXd& lower,
                         const Eigen::VectorXd& upper, const Eigen::VectorXd& step,
                         const OptimiserConfig& config, unsigned long seed);

/// As maximise() above, with a gradient. When config.gradient_algorithm is none, or
/// `value_and_gradient` is empty, this is exactly the derivative-free maximise(objective, ...).
/// Otherwise the gradient algorithm runs in the box, on parameters scaled by `step` (so that
/// shapes and fluxes are of one scale to it); if it meets a non-finite value or gradient, or
/// ends without a finite value, the derivative-free path runs from the best point found and
/// gradient_fallback is set. `objective` (value only) is used by that path alone.
OptimiserResult maximise(const std::function<double(const double*)>& objective,
                         const GradientObjective& value_and_gradient,
                         const Eigen::VectorXd& start, const Eigen::VectorXd& lower,
                         const Eigen::VectorXd& upper, const Eigen::VectorXd& step,
                         const OptimiserConfig& config, unsigned long seed);

/// As the gradient maximise() above, with the gradient algorithm working on parameters
/// scaled by `scale` instead of `step` (positive, finite, one per parameter); `step` is then
/// only the derivative-free fallback's initial step. The gradient algorithm's quasi-Newton
/// model starts from the identity in the scaled parameters, so a scale near each parameter's
/// posterior width (relative to the others) saves it the iterations that learn the widths.
OptimiserResult maximise(const std::function<double(const double*)>& objective,
                         const GradientObjective& value_and_gradient,
                         const Eigen::VectorXd& start, const Eigen::VectorXd& lower,
                         const Eigen::VectorXd& upper, const Eigen::VectorXd& step,
                         const Eigen::VectorXd& scale, const OptimiserConfig& config,
                         unsigned long seed);

}  // namespace lensmc
