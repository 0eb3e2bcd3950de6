#pragma once
// Internal: the posteriors that measure_group samples, as LogTargets over a Likelihood.

#include <vector>

#include "lensmc/likelihood.hpp"
#include "lensmc/tempered_sampler.hpp"

namespace lensmc::detail {

/// Parameters per object in a joint fit: e1, e2, re, du, dv, flux_disc, flux_bulge.
inline constexpr int kJointParams = 7;
/// Parameters of a flux-marginalised single-object fit: e1, e2, re, du, dv.
inline constexpr int kShapeParams = 5;

inline GalaxyParams shape_at(const double* x) { return {x[0], x[1], x[2], x[3], x[4]}; }

/// One object, fluxes marginalised: x = (e1, e2, re, du, dv).
class MarginalTarget : public LogTarget {
 public:
  MarginalTarget(const Likelihood& likelihood, LikelihoodWorkspace& workspace)
      : likelihood_(likelihood), workspace_(workspace) {}
  int dimension() const override { return kShapeParams; }
  bool in_support(const double* x) const override {
    return likelihood_.prior().contains(x[0], x[1], x[2], x[3], x[4]);
  }
  double log_likelihood(const double* x) override {
    ++calls;
    return likelihood_.marginal(shape_at(x), workspace_);
  }
  long calls = 0;

 private:
  const Likelihood& likelihood_;
  LikelihoodWorkspace& workspace_;
};

/// N objects with free fluxes: x = 7 parameters per object (see kJointParams).
class JointTarget : public LogTarget {
 public:
  JointTarget(const Likelihood& likelihood, LikelihoodWorkspace& workspace)
      : likelihood_(likelihood),
        workspace_(workspace),
        params_(likelihood.objects()),
        fluxes_(2 * likelihood.objects()) {}
  int dimension() const override { return kJointParams * likelihood_.objects(); }
  bool in_support(const double* x) const override {
    const Prior& prior = likelihood_.prior();
    for (int k = 0; k < likelihood_.objects(); ++k) {
      const double* o = x + kJointParams * k;
      if (!prior.contains(o[0], o[1], o[2], o[3], o[4]) || o[5] < prior.flux_min ||
          o[6] < prior.flux_min)
        return false;
    }
    return true;
  }
  double log_likelihood(const double* x) override {
    ++calls;
    for (int k = 0; k < likelihood_.objects(); ++k) {
      const double* o = x + kJointParams * k;
      params_[k] = shape_at(o);
      fluxes_[2 * k] = o[5];
      fluxes_[2 * k + 1] = o[6];
    }
    return likelihood_.joint(params_.data(), fluxes_.data(), workspace_);
  }
  long calls = 0;

 private:
  const Likelihood& likelihood_;
  LikelihoodWorkspace& workspace_;
  std::vector<GalaxyParams> params_;
  std::vector<double> fluxes_;
};

}  // namespace lensmc::detail
