// The summary stage of measure_group: per-object estimates, goodness of fit, shear weights,
// diagnostics and flags.
#include <algorithm>
#include <cmath>

#include "lensmc/special_functions.hpp"
#include "measure_stages.hpp"

namespace lensmc::detail {

namespace {

bool finite(double v) { return std::isfinite(v); }

bool at_prior_bound(const Prior& p, const double* x) {
  constexpr double tol = 1e-3;
  return std::hypot(x[param::e1], x[param::e2]) > p.e_max - 10 * tol ||
         x[param::re] > p.re_max - tol || std::abs(x[param::du]) > p.offset_max - tol ||
         std::abs(x[param::dv]) > p.offset_max - tol;
}

/// Fill the estimate fields of `r` from one object's shape parameters and fluxes.
void set_estimate(ObjectMeasurement& r, const double* shape, double flux_disc, double flux_bulge) {
  r.e1 = shape[param::e1];
  r.e2 = shape[param::e2];
  r.re = shape[param::re];
  r.du = shape[param::du];
  r.dv = shape[param::dv];
  r.flux_disc = flux_disc;
  r.flux_bulge = flux_bulge;
  r.flux = flux_disc + flux_bulge;
  r.bulge_fraction = r.flux > 0 ? flux_bulge / r.flux : NAN;
}

/// The MAP record: shape parameters from the fit's layout, fluxes from the object's fit.
void set_map(ObjectMeasurement& r, const double* shape, const ObjectFit& f) {
  static_assert(sizeof(r.map) / sizeof(r.map[0]) == param::joint_stride,
                "the MAP record holds every parameter of the joint layout");
  for (int i = 0; i < param::shape_count; ++i) r.map[i] = shape[i];
  r.map[param::flux_disc] = f.map_flux_disc;
  r.map[param::flux_bulge] = f.map_flux_bulge;
}

void sanitise(ObjectMeasurement& r) {
  double* values[] = {&r.e1, &r.e2, &r.re, &r.du, &r.dv, &r.flux, &r.e_var, &r.weight,
                      &r.re_circular};
  for (double* v : values) {
    if (!finite(*v) && !std::isnan(*v)) {  // ±inf is never a valid estimate
      *v = NAN;
      r.flags |= kFlagNonFinite;
    }
  }
  if (!finite(r.e1) || !finite(r.e2)) {
    r.weight = r.weight_kids = 0.0;
    r.flags |= kFlagNonFinite;
  }
}

void set_goodness_of_fit(ObjectMeasurement& r, const GoodnessOfFit& fit, double alpha) {
  r.chi2 = fit.chi2;
  r.dof = fit.dof;
  r.chi2_background = fit.chi2_background;
  r.dof_background = fit.dof_background;
  r.ftest_pvalue = fit.pvalue;
  if (fit.no_background) r.flags |= kFlagNoBackground;
  if (finite(fit.pvalue) && fit.pvalue < alpha) r.flags |= kFlagBadFit;
}

/// The covariance of the estimate (the chain mean) of (e1, e2) from the kept samples'
/// covariance C, in place.
///
/// Two terms, both in units of the effective sample size E = N / tau:
/// - C itself is biased low for a correlated chain: E[sum (x - mean)^2] = (N - tau) sigma^2,
///   so the posterior variance is C (N - 1) / (N - tau) ~ C / (1 - 1/E). With the default
///   200 samples and E ~ 10-20 that is 5-10 %. The importance sampler's weighted covariance
///   already carries the same factor (1 / (1 - sum w^2), sum w^2 = 1/E), so it is applied
///   only to chains.
/// - The Monte Carlo variance of the mean of the chain, sigma^2 / E.
/// For (i, j) E is sqrt(E_i E_j). E is floored at 2, where the factors reach 2 and 1.5.
void add_monte_carlo_error(ObjectMeasurement& r, const ChainResult& chain, int o,
                           Eigen::Index n) {
  if (!chain.ok() || chain.effective_sample_size.size() != n) return;
  const double ess[2] = {chain.effective_sample_size[o + param::e1],
                         chain.effective_sample_size[o + param::e2]};
  if (!(ess[0] > 0 && ess[1] > 0 && finite(ess[0]) && finite(ess[1]))) return;
  const bool weighted_draws = chain.kind == SamplerKind::laplace_importance &&
                              !(chain.flags & chain_flag::importance_fallback);
  for (int i = 0; i < 2; ++i) {
    for (int j = 0; j < 2; ++j) {
      const double inverse = 1.0 / std::max(2.0, std::sqrt(ess[i] * ess[j]));
      const double posterior = weighted_draws ? 1.0 : 1.0 / (1.0 - inverse);
      r.e_covariance(i, j) *= posterior * (1.0 + inverse);
    }
  }
}

/// Sampler diagnostics of the object whose parameters are [o, o + stride) of the n-parameter
/// chain.
void set_chain_diagnostics(ObjectMeasurement& r, const ChainResult& chain, int o, int stride,
                           Eigen::Index n, const MeasureConfig& config) {
  if (!chain.ok()) r.flags |= kFlagSamplerFailed;
  r.acceptance = chain.acceptance_rate;
  if (chain.ok() && chain.acceptance_rate < config.min_acceptance) r.flags |= kFlagLowAcceptance;
  if (chain.autocorrelation_time.size() == n) {
    r.autocorrelation_time = chain.autocorrelation_time.segment(o, stride);
    r.effective_samples = chain.effective_sample_size.segment(o, stride);
  }
  if (config.keep_chain && chain.chain.cols() == n) r.chain = chain.chain.middleCols(o, stride);
}

}  // namespace

double circularised_size(double re, double e1, double e2) {
  const double e = std::hypot(e1, e2);
  return e < 1 ? re * std::sqrt((1 - e) / (1 + e)) : NAN;
}

void support_flags(ObjectMeasurement& r, const MeasureConfig& c) {
  if (finite(r.coverage_flux) && finite(r.coverage_shape) &&
      std::min(r.coverage_flux, r.coverage_shape) < c.min_coverage)
    r.flags |= kFlagMaskedCore;
  if (finite(r.coverage_flux) && r.coverage_flux * c.max_flux_extrapolation < 1.0)
    r.flags |= kFlagFluxExtrapolated;
  if (r.dof > 0 && r.dof_background > 0) {
    const double object = r.chi2 / r.dof, background = r.chi2_background / r.dof_background;
    const double hi = c.max_noise_ratio, lo = 1.0 / c.max_noise_ratio;
    if ((object > hi && background > hi) || (object < lo && background < lo))
      r.flags |= kFlagNoiseMismatch;
  }
  if (finite(r.snr) && r.snr < c.min_snr) r.flags |= kFlagLowSnr;
}

void shear_weights(ObjectMeasurement& r, const MeasureConfig& c) {
  const double v = r.e_var;
  const bool galaxy = finite(r.re_circular) && r.re_circular > c.star_size_cut;
  if (!finite(v) || v < 0 || !galaxy || (r.flags & kWeightlessFlags)) {
    r.weight = r.weight_kids = 0.0;
    return;
  }
  const double s2 = c.shape_noise * c.shape_noise;
  r.weight = 1.0 / (v + s2);
  const double emax2 = c.kids_e_max * c.kids_e_max;
  r.weight_kids = 2.0 * v < emax2 ? 1.0 / (emax2 * v / (emax2 - 2.0 * v) + s2) : 0.0;
}

GoodnessOfFit goodness_of_fit(const Likelihood& likelihood, const std::vector<ObjectFit>& fits,
                              LikelihoodWorkspace& ws) {
  std::vector<GalaxyParams> params;
  std::vector<double> fluxes;
  for (const ObjectFit& f : fits) {
    params.push_back(f.params);
    fluxes.insert(fluxes.end(), {f.flux_disc, f.flux_bulge});
  }
  GoodnessOfFit g;
  g.chi2 = -2.0 * likelihood.joint(params.data(), fluxes.data(), ws);
  // Fluxes count as free parameters whether they were sampled or marginalised.
  g.dof = likelihood.unmasked_pixels() - param::joint_stride * likelihood.objects();
  // Background: unmasked pixels where the model is below 1% of the pixel noise.
  double background = 0.0;
  long count = 0;
  for (int e = 0; e < likelihood.exposures(); ++e) {
    const ExposureStamp& x = likelihood.exposure(e);
    std::vector<double> model(x.data.size());
    likelihood.model(params.data(), fluxes.data(), e, ws, model.data());
    for (std::size_t i = 0; i < model.size(); ++i) {
      const double w = x.weight[i];
      if (w > 0 && model[i] * model[i] * w < 1e-4) {
        background += w * x.data[i] * x.data[i];
        ++count;
      }
    }
  }
  g.chi2_background = background;
  g.dof_background = count;
  constexpr long kMinBackground = 20;
  if (count < kMinBackground || g.dof < 1 || !(background > 0)) {
    g.no_background = true;
    return g;
  }
  const double statistic = (g.chi2 / g.dof) / (background / count);
  g.pvalue = f_distribution_sf(statistic, static_cast<double>(g.dof), static_cast<double>(count));
  return g;
}

void summarise_object(const SummaryInputs& in, int k, const Prior& prior,
                      const MeasureConfig& config, ObjectMeasurement& r) {
  const Sampling& s = in.sampling;
  const ObjectFit& f = in.fits[k];
  const int o = k * in.stride;
  const Eigen::Index n = in.stride * static_cast<Eigen::Index>(in.fits.size());
  set_estimate(r, s.estimate.data() + o, f.flux_disc, f.flux_bulge);
  set_map(r, s.map_point.data() + o, f);
  if (s.covariance.rows() == n) {
    r.e_covariance = s.covariance.block(o + param::e1, o + param::e1, 2, 2);
    if (!in.map_only) add_monte_carlo_error(r, s.chain, o, n);
    r.e_var = 0.5 * (r.e_covariance(0, 0) + r.e_covariance(1, 1));
  } else {
    r.flags |= in.map_only ? kFlagNoCovariance : kFlagSamplerFailed;
  }
  r.snr = f.snr;
  r.re_circular = circularised_size(r.re, r.e1, r.e2);
  set_goodness_of_fit(r, in.fit, config.ftest_alpha);
  if (static_cast<int>(in.coverage.size()) > k) {
    r.coverage_flux = in.coverage[k].flux;
    r.coverage_shape = in.coverage[k].shape;
    r.coverage_exposures = in.coverage[k].per_exposure;
  }
  support_flags(r, config);
  shear_weights(r, config);
  if (at_prior_bound(prior, s.estimate.data() + o)) r.flags |= kFlagAtPriorBound;
  if (in.swapped) r.flags |= kFlagBulgeModeSwapped;
  if (!in.map_only) set_chain_diagnostics(r, s.chain, o, in.stride, n, config);
  r.optimiser_calls = in.optimiser_calls;
  r.likelihood_calls = in.likelihood_calls;
  sanitise(r);
}

void summarise(FitLayout& layout, Sampling sampling, const PreOptimum& pre,
               long optimiser_calls, const MeasureConfig& config,
               std::vector<ObjectMeasurement>& results) {
  SummaryInputs in;
  in.stride = layout.stride();
  in.swapped = pre.swapped;
  in.map_only = config.map_only;
  in.optimiser_calls = optimiser_calls;
  for (int k = 0; k < layout.objects(); ++k)
    in.fits.push_back(layout.object_fit(sampling.estimate, sampling.map_point, k));
  in.fit = goodness_of_fit(layout.likelihood(), in.fits, layout.workspace());
  for (int k = 0; k < layout.objects(); ++k)
    in.coverage.push_back(coverage(layout.likelihood(), in.fits, k, layout.workspace()));
  in.likelihood_calls = layout.calls();
  in.sampling = std::move(sampling);
  for (int k = 0; k < layout.objects(); ++k)
    summarise_object(in, k, layout.likelihood().prior(), config, results[k]);
}

}  // namespace lensmc::detail
