#pragma once
// Internal: numerics of measure_group at and around an optimum of a LogTarget: the box of the
// parameters, the penalised objective, maximisation over a subset of the parameters, and the
// local curvature (Laplace covariance, per-parameter widths).

#include <Eigen/Core>

#include <vector>

#include "lensmc/optimiser.hpp"
#include "lensmc/tempered_sampler.hpp"

namespace lensmc::detail {

/// Box bounds and initial optimiser steps of every parameter of a fit.
struct ParameterBox {
  Eigen::VectorXd lower, upper, step;
  /// Scale of each parameter for the gradient algorithm (see maximise); empty: step.
  Eigen::VectorXd scale;
};

/// Objective of the optimiser: ln L with the ellipticity disc |e| < e_max enforced by
/// projecting onto it and subtracting a penalty that grows with the excess (NLopt only
/// handles box bounds). `stride` is the number of parameters per object; `scratch` is reused.
double penalised(LogTarget& target, const double* x, int size, int stride, double e_max,
                 Eigen::VectorXd& scratch);

/// penalised() and its gradient into `gradient` (size entries). Inside the disc it is the
/// target's gradient. Outside, for an object with |e| = ε ≥ e_lim (e_lim just below e_max),
/// the value is V(P(x)) - (|V| + 1) 100 Σ(ε - e_lim) with P scaling (e1, e2) onto the disc,
/// so by the chain rule ∂/∂e_j = (1 - 100 sgn(V) Σ(ε - e_lim)) Σ_i ∂V/∂p_i ∂p_i/∂e_j
/// - (|V| + 1) 100 e_j/ε, with ∂p_i/∂e_j = c (δ_ij/ε - e_i e_j/ε³), c = |p|. Outside the
/// support (value -inf) or where the target's gradient is not finite, every entry is NaN,
/// which makes the gradient optimiser fall back. `scratch` is reused.
double penalised_gradient(LogTarget& target, const double* x, int size, int stride,
                          double e_max, Eigen::VectorXd& scratch, double* gradient);

/// Maximise `target` (penalised as above) over the parameters flagged in `free`, the others
/// held at their values in `x`. The result's x is the full parameter vector. When
/// config.gradient_algorithm is not none and the target has a gradient, the gradient
/// algorithm runs first (with penalised_gradient), the derivative-free path its fallback.
OptimiserResult optimise(LogTarget& target, const Eigen::VectorXd& x,
                         const std::vector<bool>& free, const ParameterBox& box, int stride,
                         double e_max, const OptimiserConfig& config, unsigned long seed);

/// Laplace approximation of the posterior covariance at a maximum: -H⁻¹ with H the Hessian
/// of ln L by central differences (steps shrunk to stay inside the support). Empty on failure.
Eigen::MatrixXd laplace_covariance(LogTarget& target, const Eigen::VectorXd& x,
                                   const Eigen::VectorXd& step);

/// Posterior widths along each parameter at a maximum, 1/sqrt(-∂²lnL/∂x_i²) by central
/// differences (2n calls; `centre` is ln L at x). Falls back to `fallback` where the
/// curvature is not negative, and is capped at `cap`.
Eigen::VectorXd curvature_scales(LogTarget& target, const Eigen::VectorXd& x, double centre,
                                 const Eigen::VectorXd& step, double fallback,
                                 const Eigen::VectorXd& cap);

}  // namespace lensmc::detail
