#pragma once
// Internal: the posteriors that measure_group samples, as LogTargets over a Likelihood.

#include <vector>

#include "lensmc/likelihood.hpp"
#include "lensmc/parameters.hpp"
#include "lensmc/tempered_sampler.hpp"

namespace lensmc::detail {

/// The shape parameters of the object whose parameters start at x (see parameters.hpp).
inline GalaxyParams shape_at(const double* x) {
  return {x[param::e1], x[param::e2], x[param::re], x[param::du], x[param::dv]};
}

/// Whether the shape parameters of the object at x lie inside the prior's bounds.
inline bool shape_in_prior(const Prior& prior, const double* x) {
  return prior.contains(x[param::e1], x[param::e2], x[param::re], x[param::du], x[param::dv]);
}

/// One object, fluxes marginalised: x = the param::marginal_stride shape parameters.
class MarginalTarget : public LogTarget {
 public:
  MarginalTarget(const Likelihood& likelihood, LikelihoodWorkspace& workspace)
      : likelihood_(likelihood), workspace_(workspace) {}
  int dimension() const override { return param::marginal_stride; }
  bool in_support(const double* x) const override {
    return shape_in_prior(likelihood_.prior(), x);
  }
  double log_likelihood(const double* x) override {
    ++calls;
    return likelihood_.marginal(shape_at(x), workspace_);
  }
  bool has_gradient() const override { return true; }
  double log_likelihood_gradient(const double* x, double* gradient) override {
    ++gradient_calls;
    return likelihood_.marginal_gradient(shape_at(x), workspace_, gradient);
  }
  /// Value-only and value-and-gradient calls made so far.
  long calls = 0, gradient_calls = 0;

 private:
  const Likelihood& likelihood_;
  LikelihoodWorkspace& workspace_;
};

/// N objects with free fluxes: x = param::joint_stride parameters per object.
class JointTarget : public LogTarget {
 public:
  JointTarget(const Likelihood& likelihood, LikelihoodWorkspace& workspace)
      : likelihood_(likelihood),
        workspace_(workspace),
        params_(likelihood.objects()),
        fluxes_(2 * likelihood.objects()) {}
  int dimension() const override { return param::joint_stride * likelihood_.objects(); }
  bool in_support(const double* x) const override {
    const Prior& prior = likelihood_.prior();
    for (int k = 0; k < likelihood_.objects(); ++k) {
      const double* o = x + param::joint_stride * k;
      if (!shape_in_prior(prior, o) || o[param::flux_disc] < prior.flux_min ||
          o[param::flux_bulge] < prior.flux_min)
        return false;
    }
    return true;
  }
  double log_likelihood(const double* x) override {
    ++calls;
    unpack(x);
    return likelihood_.joint(params_.data(), fluxes_.data(), workspace_);
  }
  bool has_gradient() const override { return true; }
  double log_likelihood_gradient(const double* x, double* gradient) override {
    ++gradient_calls;
    unpack(x);
    return likelihood_.joint_gradient(params_.data(), fluxes_.data(), workspace_, gradient);
  }
  /// Value-only and value-and-gradient calls made so far.
  long calls = 0, gradient_calls = 0;

 private:
  void unpack(const double* x) {
    for (int k = 0; k < likelihood_.objects(); ++k) {
      const double* o = x + param::joint_stride * k;
      params_[k] = shape_at(o);
      fluxes_[2 * k] = o[param::flux_disc];
      fluxes_[2 * k + 1] = o[param::flux_bulge];
    }
  }

  const Likelihood& likelihood_;
  LikelihoodWorkspace& workspace_;
  std::vector<GalaxyParams> params_;
  std::vector<double> fluxes_;
};

}  // namespace lensmc::detail
