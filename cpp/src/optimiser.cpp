#include "lensmc/optimiser.hpp"

#include <nlopt.h>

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

}  // namespace

void OptimiserConfig::validate() const {
  using detail::require;
  require(powell_evaluations >= 0, "optimiser.powell_evaluations", "must be >= 0");
  require(simplex_evaluations >= 0, "optimiser.simplex_evaluations", "must be >= 0");
  require(std::isfinite(tolerance) && tolerance > 0, "optimiser.tolerance", "must be positive");
  require(simplex_restarts >= 0, "optimiser.simplex_restarts", "must be >= 0");
}

OptimiserResult maximise(const std::function<double(const double*)>& function,
                         const Eigen::VectorXd& start, const Eigen::VectorXd& lower,
                         const Eigen::VectorXd& upper, const Eigen::VectorXd& step,
                         const OptimiserConfig& config, unsigned long seed) {
  using detail::require;
  config.validate();
  const Eigen::Index n = start.size();
  require(n >= 1, "start", "must have at least one parameter");
  require(lower.size() == n && upper.size() == n && step.size() == n, "bounds",
          "lower, upper and step must have the size of start");
  for (Eigen::Index i = 0; i < n; ++i) {
    require(lower[i] <= start[i] && start[i] <= upper[i], "start", "must lie inside the bounds");
    require(step[i] > 0 && std::isfinite(step[i]), "step", "must be positive and finite");
  }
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

}  // namespace lensmc
