#pragma once
// Internal: SamplerKind::laplace_importance (see tempered_sampler.hpp) and the Pareto-smoothed
// importance weights it relies on.

#include <Eigen/Core>

#include <vector>

#include "lensmc/rng.hpp"
#include "lensmc/tempered_sampler.hpp"

namespace lensmc::detail {

/// Pareto smoothing of log importance weights, in place: the largest
/// M = min(⌈S/5⌉, ⌈3√S⌉) of the S weights are fitted with a generalised Pareto distribution
/// (the Zhang & Stephens 2009 estimator, with a weak prior pulling the shape towards 0.5),
/// replaced by its expected order statistics and capped at the largest raw weight. Returns
/// the fitted shape k̂: below 0.5 the weights' variance is finite, above 0.7 the estimate is
/// unreliable. -inf entries (zero weights) stay -inf and take no part. NaN when fewer than
/// 5 tail weights are finite.
double pareto_smooth(std::vector<double>& log_weights);

/// -H⁻¹ at x, H the Hessian of ln L from central differences of the target's gradient along
/// each parameter (2n value-and-gradient calls; a step h_i is halved, up to 20 times, until
/// both x ± h_i e_i are inside the support), symmetrised. Empty when a gradient is not finite
/// or -H is not positive definite. Adds the calls made to `gradient_calls`.
Eigen::MatrixXd gradient_laplace_covariance(LogTarget& target, const Eigen::VectorXd& x,
                                            const Eigen::VectorXd& step,
                                            std::int64_t& gradient_calls);

/// TemperedSampler::run for SamplerKind::laplace_importance; `scales` are the initial
/// proposal scales (they set the Hessian's steps and the fallback chain's proposal).
ChainResult run_laplace_importance(const SamplerConfig& config, LogTarget& target,
                                   const Eigen::VectorXd& start, const Eigen::VectorXd& scales,
                                   Rng& rng);

}  // namespace lensmc::detail
