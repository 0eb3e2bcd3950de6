#include "lensmc/optimiser.hpp"

#include <nlopt.h>

#include <algorithm>
#include <cmath>

#include "lensmc/errors.hpp"

namespace lensmc {

namespace {

/// What NLopt's C callback needs: the objective and the running best point.
struct Objective {
  const std::function<double(const double*)>* function;
  int evaluations = 0;
  double best_value = -INFINITY;
  Eigen::VectorXd best;
};

double minimised(unsigned n, const double* x, double* gradient, void* data) {
  (void)gradient;  // derivative-free algorithms only
  auto* objective = static_cast<Objective*>(data);
  ++objective->evaluations;
  const double value = (*objective->function)(x);
  if (!std::isfinite(value)) return HUGE_VAL;
  if (value > objective->best_value) {
    objective->best_value = value;
    objective->best = Eigen::Map<const Eigen::VectorXd>(x, n);
  }
  return -value;
}

void run_stage(nlopt_algorithm algorithm, int evaluations, double tolerance, Objective& objective,
               Eigen::VectorXd& x, const Eigen::VectorXd& lower, const Eigen::VectorXd& upper,
               const Eigen::VectorXd& step) {
  if (evaluations <= 0) return;
  const unsigned n = static_cast<unsigned>(x.size());
  nlopt_opt opt = nlopt_create(algorithm, n);
  if (!opt) throw Error("NLopt could not create an optimiser");
  nlopt_set_lower_bounds(opt, lower.data());
  nlopt_set_upper_bounds(opt, upper.data());
  nlopt_set_initial_step(opt, step.data());
  nlopt_set_maxeval(opt, evaluations);
  nlopt_set_ftol_abs(opt, tolerance);
  nlopt_set_min_objective(opt, minimised, &objective);
  double value = 0.0;
  nlopt_optimize(opt, x.data(), &value);  // failures leave the best point seen, kept below
  nlopt_destroy(opt);
  if (objective.best.size() == x.size()) x = objective.best;
}

/// What the gradient callback needs: the objective, the scaling x = origin + scale ∘ y, and
/// the running best point (in x).
struct GradientObjectiveData {
  const GradientObjective* function;
  const Eigen::VectorXd* origin;
  const Eigen::VectorXd* scale;
  const Eigen::VectorXd* lower;  // x is clamped into the box: start + step y may round out
  const Eigen::VectorXd* upper;
  Eigen::VectorXd x, gradient;
  nlopt_opt opt = nullptr;
  int evaluations = 0;
  bool non_finite = false;
  double best_value = -INFINITY;
  Eigen::VectorXd best;
};

double minimised_with_gradient(unsigned n, const double* y, double* gradient, void* data) {
  auto* d = static_cast<GradientObjectiveData*>(data);
  ++d->evaluations;
  for (unsigned i = 0; i < n; ++i)
    d->x[i] = std::clamp((*d->origin)[i] + (*d->scale)[i] * y[i], (*d->lower)[i], (*d->upper)[i]);
  const double value = (*d->function)(d->x.data(), d->gradient.data());
  bool finite = std::isfinite(value);
  for (unsigned i = 0; i < n && finite; ++i) finite = std::isfinite(d->gradient[i]);
  if (!finite) {
    // A gradient method cannot step from here: stop it, and let the derivative-free path
    // continue from the best point seen.
    d->non_finite = true;
    nlopt_force_stop(d->opt);
    if (gradient)
      for (unsigned i = 0; i < n; ++i) gradient[i] = 0.0;
    return HUGE_VAL;
  }
  if (value > d->best_value) {
    d->best_value = value;
    d->best = d->x;
  }
  if (gradient)
    for (unsigned i = 0; i < n; ++i) gradient[i] = -(*d->scale)[i] * d->gradient[i];
  return -value;
}

nlopt_algorithm nlopt_gradient_algorithm(GradientAlgorithm algorithm) {
  switch (algorithm) {
    case GradientAlgorithm::lbfgs:
      return NLOPT_LD_LBFGS;
    case GradientAlgorithm::tnewton:
      return NLOPT_LD_TNEWTON_PRECOND_RESTART;
    case GradientAlgorithm::slsqp:
      return NLOPT_LD_SLSQP;
    case GradientAlgorithm::none:
      break;
  }
  throw Error("no NLopt algorithm for GradientAlgorithm::none");
}

void check_box(const Eigen::VectorXd& start, const Eigen::VectorXd& lower,
               const Eigen::VectorXd& upper, const Eigen::VectorXd& step) {
  using detail::require;
  const Eigen::Index n = start.size();
  require(n >= 1, "start", "must have at least one parameter");
  require(lower.size() == n && upper.size() == n && step.size() == n, "bounds",
          "lower, upper and step must have the size of start");
  for (Eigen::Index i = 0; i < n; ++i) {
    require(lower[i] <= start[i] && start[i] <= upper[i], "start", "must lie inside the bounds");
    require(step[i] > 0 && std::isfinite(step[i]), "step", "must be positive and finite");
  }
}

}  // namespace

const char* to_string(GradientAlgorithm algorithm) {
  switch (algorithm) {
    case GradientAlgorithm::none:
      return "none";
    case GradientAlgorithm::lbfgs:
      return "lbfgs";
    case GradientAlgorithm::tnewton:
      return "tnewton";
    case GradientAlgorithm::slsqp:
      return "slsqp";
  }
  return "unknown";
}

void OptimiserConfig::validate() const {
  using detail::require;
  require(powell_evaluations >= 0, "optimiser.powell_evaluations", "must be >= 0");
  require(simplex_evaluations >= 0, "optimiser.simplex_evaluations", "must be >= 0");
  require(std::isfinite(tolerance) && tolerance > 0, "optimiser.tolerance", "must be positive");
  require(simplex_restarts >= 0, "optimiser.simplex_restarts", "must be >= 0");
  const int algorithm = static_cast<int>(gradient_algorithm);
  require(algorithm >= 0 && algorithm <= 3, "optimiser.gradient_algorithm",
          "must be none, lbfgs, tnewton or slsqp");
  require(gradient_evaluations >= 1, "optimiser.gradient_evaluations", "must be >= 1");
  require(gradient_restarts >= 0, "optimiser.gradient_restarts", "must be >= 0");
  require(std::isfinite(gradient_tolerance) && gradient_tolerance > 0,
          "optimiser.gradient_tolerance", "must be positive");
}

OptimiserResult maximise(const std::function<double(const double*)>& function,
                         const Eigen::VectorXd& start, const Eigen::VectorXd& lower,
                         const Eigen::VectorXd& upper, const Eigen::VectorXd& step,
                         const OptimiserConfig& config, unsigned long seed) {
  config.validate();
  check_box(start, lower, upper, step);
  Objective objective;
  objective.function = &function;
  // PRAXIS draws random numbers from NLopt's generator, which is thread-local in this
  // build; seeding it per call makes the result a function of the inputs alone.
  nlopt_srand(seed);
  Eigen::VectorXd x = start;
  run_stage(NLOPT_LN_PRAXIS, config.powell_evaluations, config.tolerance, objective, x, lower,
            upper, step);
  for (int run = 0; run <= config.simplex_restarts; ++run) {
    const double before = objective.best_value;
    run_stage(NLOPT_LN_NELDERMEAD, config.simplex_evaluations, config.tolerance, objective, x,
              lower, upper, step);
    if (!(objective.best_value > before + 10.0 * config.tolerance)) break;
  }
  OptimiserResult result;
  result.evaluations = objective.evaluations;
  result.ok = std::isfinite(objective.best_value);
  result.x = result.ok ? objective.best : start;
  result.value = objective.best_value;
  return result;
}

OptimiserResult maximise(const std::function<double(const double*)>& objective,
                         const GradientObjective& value_and_gradient,
                         const Eigen::VectorXd& start, const Eigen::VectorXd& lower,
                         const Eigen::VectorXd& upper, const Eigen::VectorXd& step,
                         const OptimiserConfig& config, unsigned long seed) {
  return maximise(objective, value_and_gradient, start, lower, upper, step, step, config, seed);
}

OptimiserResult maximise(const std::function<double(const double*)>& objective,
                         const GradientObjective& value_and_gradient,
                         const Eigen::VectorXd& start, const Eigen::VectorXd& lower,
                         const Eigen::VectorXd& upper, const Eigen::VectorXd& step,
                         const Eigen::VectorXd& scale, const OptimiserConfig& config,
                         unsigned long seed) {
  config.validate();
  if (config.gradient_algorithm == GradientAlgorithm::none || !value_and_gradient)
    return maximise(objective, start, lower, upper, step, config, seed);
  check_box(start, lower, upper, step);
  const Eigen::Index n = start.size();
  detail::require(scale.size() == n, "scale", "must have the size of start");
  for (Eigen::Index i = 0; i < n; ++i)
    detail::require(scale[i] > 0 && std::isfinite(scale[i]), "scale",
                    "must be positive and finite");
  GradientObjectiveData data;
  data.function = &value_and_gradient;
  data.scale = &scale;
  data.lower = &lower;
  data.upper = &upper;
  data.x.resize(n);
  data.gradient.resize(n);
  // Each run starts afresh from the best point so far: a quasi-Newton model built across a
  // kink of the flux fit (where its active set changes) can stall a run short of the top.
  Eigen::VectorXd origin = start;
  bool failed = false;
  for (int run = 0; run <= config.gradient_restarts; ++run) {
    const int budget = config.gradient_evaluations - data.evaluations;
    if (budget <= 0) break;
    // Work in y = (x - origin) / scale: every parameter moves by O(1) per unit of y, which
    // the quasi-Newton line searches and the truncated Newton's first steps assume.
    Eigen::VectorXd y = Eigen::VectorXd::Zero(n), y_lower(n), y_upper(n);
    for (Eigen::Index i = 0; i < n; ++i) {
      y_lower[i] = (lower[i] - origin[i]) / scale[i];
      y_upper[i] = (upper[i] - origin[i]) / scale[i];
    }
    data.origin = &origin;
    const nlopt_opt opt = nlopt_create(nlopt_gradient_algorithm(config.gradient_algorithm),
                                       static_cast<unsigned>(n));
    if (!opt) throw Error("NLopt could not create an optimiser");
    data.opt = opt;
    nlopt_set_lower_bounds(opt, y_lower.data());
    nlopt_set_upper_bounds(opt, y_upper.data());
    nlopt_set_maxeval(opt, budget);
    nlopt_set_ftol_abs(opt, config.gradient_tolerance);
    nlopt_set_xtol_abs1(opt, 1e-6);
    nlopt_set_min_objective(opt, minimised_with_gradient, &data);
    const double before = data.best_value;
    double value = 0.0;
    const nlopt_result status = nlopt_optimize(opt, y.data(), &value);
    nlopt_destroy(opt);
    // Roundoff-limited is how the quasi-Newton methods often end at a maximum: the line
    // search can no longer improve on rounding. It is a result, not a failure.
    if (data.non_finite || !std::isfinite(data.best_value) ||
        !(status > 0 || status == NLOPT_ROUNDOFF_LIMITED)) {
      failed = true;
      break;
    }
    if (run > 0 && !(data.best_value > before + 10.0 * config.gradient_tolerance)) break;
    origin = data.best;
  }
  if (!failed) {
    OptimiserResult result;
    result.gradient_evaluations = data.evaluations;
    result.ok = true;
    result.x = data.best;
    result.value = data.best_value;
    return result;
  }
  // Fallback: the derivative-free path from the best point the gradient algorithm found.
  const Eigen::VectorXd from = std::isfinite(data.best_value) ? data.best : start;
  OptimiserResult fallback = maximise(objective, from, lower, upper, step, config, seed);
  fallback.gradient_evaluations = data.evaluations;
  fallback.gradient_fallback = true;
  if (std::isfinite(data.best_value) && !(fallback.value >= data.best_value)) {
    fallback.x = data.best;
    fallback.value = data.best_value;
    fallback.ok = true;
  }
  return fallback;
}

}  // namespace lensmc
