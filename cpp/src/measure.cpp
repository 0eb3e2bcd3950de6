#include "lensmc/measure.hpp"

#include <Eigen/Cholesky>

#include <algorithm>
#include <cmath>

#include "lensmc/errors.hpp"
#include "lensmc/special_functions.hpp"
#include "measure_targets.hpp"

namespace lensmc {

namespace {

using detail::kJointParams;
using detail::kShapeParams;
using Vector = Eigen::VectorXd;

/// Objective of the optimiser: ln L with the ellipticity disc |e| < e_max enforced by
/// projecting onto it and subtracting a penalty that grows with the excess (NLopt only
/// handles box bounds). `stride` is the number of parameters per object.
double penalised(LogTarget& target, const double* x, int size, int stride, double e_max,
                 Vector& scratch) {
  scratch = Eigen::Map<const Vector>(x, size);
  const double limit = e_max * (1.0 - 1e-9);
  double excess = 0.0;
  for (int k = 0; k + stride <= size; k += stride) {
    const double e = std::hypot(scratch[k], scratch[k + 1]);
    if (e >= limit) {
      excess += e - limit;
      scratch[k] *= limit / e * (1.0 - 1e-9);
      scratch[k + 1] *= limit / e * (1.0 - 1e-9);
    }
  }
  if (!target.in_support(scratch.data())) return -INFINITY;
  const double value = target.log_likelihood(scratch.data());
  return excess > 0.0 ? value - (std::abs(value) + 1.0) * 100.0 * excess : value;
}

/// Box bounds and initial steps of the parameters of `objects` objects with `stride`
/// parameters each (5: shapes only; 7: shapes and fluxes).
void parameter_box(const Prior& prior, int objects, int stride, const Vector& flux_scale,
                   Vector& lower, Vector& upper, Vector& step) {
  const int n = objects * stride;
  lower.resize(n);
  upper.resize(n);
  step.resize(n);
  for (int k = 0; k < objects; ++k) {
    const int o = k * stride;
    lower.segment(o, 5) << -prior.e_max, -prior.e_max, prior.re_min, -prior.offset_max,
        -prior.offset_max;
    upper.segment(o, 5) << prior.e_max, prior.e_max, prior.re_max, prior.offset_max,
        prior.offset_max;
    step.segment(o, 5) << 0.1, 0.1, 0.1, 0.05, 0.05;
    if (stride == kJointParams) {
      lower.segment(o + 5, 2).setConstant(prior.flux_min);
      upper.segment(o + 5, 2).setConstant(HUGE_VAL);
      step.segment(o + 5, 2).setConstant(0.2 * flux_scale[k]);
    }
  }
}

/// Maximise `target` over the parameters flagged in `free` (the rest held at `x`).
OptimiserResult optimise(LogTarget& target, const Vector& x, const std::vector<bool>& free,
                         const Vector& lower, const Vector& upper, const Vector& step,
                         int stride, double e_max, const OptimiserConfig& config,
                         unsigned long seed) {
  std::vector<int> index;
  for (int i = 0; i < x.size(); ++i)
    if (free[i]) index.push_back(i);
  const int m = static_cast<int>(index.size());
  Vector start(m), lo(m), hi(m), st(m);
  for (int j = 0; j < m; ++j) {
    start[j] = std::clamp(x[index[j]], lower[index[j]], upper[index[j]]);
    lo[j] = lower[index[j]];
    hi[j] = upper[index[j]];
    st[j] = step[index[j]];
  }
  Vector full = x, scratch;
  auto objective = [&](const double* y) {
    for (int j = 0; j < m; ++j) full[index[j]] = y[j];
    return penalised(target, full.data(), static_cast<int>(full.size()), stride, e_max, scratch);
  };
  OptimiserResult sub = maximise(objective, start, lo, hi, st, config, seed);
  OptimiserResult result = sub;
  result.x = x;
  for (int j = 0; j < m; ++j) result.x[index[j]] = sub.x[j];
  return result;
}

/// Laplace approximation of the posterior covariance at a maximum: -H⁻¹ with H the Hessian
/// of ln L by central differences (steps shrunk to stay inside the support). Empty on failure.
Eigen::MatrixXd laplace_covariance(LogTarget& target, const Vector& x, const Vector& step) {
  const int n = static_cast<int>(x.size());
  Vector h = step;
  Vector y = x;
  auto value = [&](int i, double si, int j, double sj) {
    y = x;
    y[i] += si;
    y[j] += sj;
    return target.in_support(y.data()) ? target.log_likelihood(y.data()) : -INFINITY;
  };
  for (int i = 0; i < n; ++i) {
    for (int tries = 0; tries < 20; ++tries) {
      y = x;
      y[i] += h[i];
      const bool up = target.in_support(y.data());
      y[i] = x[i] - h[i];
      if (up && target.in_support(y.data())) break;
      h[i] *= 0.5;
    }
  }
  const double centre = target.log_likelihood(x.data());
  Eigen::MatrixXd hessian(n, n);
  for (int i = 0; i < n; ++i) {
    hessian(i, i) = (value(i, h[i], i, 0) - 2.0 * centre + value(i, -h[i], i, 0)) / (h[i] * h[i]);
    for (int j = 0; j < i; ++j) {
      hessian(i, j) = hessian(j, i) =
          (value(i, h[i], j, h[j]) - value(i, h[i], j, -h[j]) - value(i, -h[i], j, h[j]) +
           value(i, -h[i], j, -h[j])) / (4.0 * h[i] * h[j]);
    }
  }
  if (!hessian.allFinite()) return {};
  Eigen::LLT<Eigen::MatrixXd> llt(-hessian);
  if (llt.info() != Eigen::Success) return {};
  return llt.solve(Eigen::MatrixXd::Identity(n, n));
}

/// Posterior widths along each parameter at a maximum, 1/sqrt(-∂²lnL/∂x_i²) by central
/// differences (2n calls), used as the sampler's initial proposal scales so that the chain
/// starts with steps matched to the posterior, whatever the SNR. Falls back to `fallback`
/// where the curvature is not negative, and is capped at `cap`.
Vector curvature_scales(LogTarget& target, const Vector& x, double centre, const Vector& step,
                        double fallback, const Vector& cap) {
  Vector scales(x.size()), y = x;
  for (Eigen::Index i = 0; i < x.size(); ++i) {
    double h = step[i], curvature = NAN;
    for (int tries = 0; tries < 20 && !std::isfinite(curvature); ++tries, h *= 0.5) {
      y = x;
      y[i] = x[i] + h;
      if (!target.in_support(y.data())) continue;
      const double up = target.log_likelihood(y.data());
      y[i] = x[i] - h;
      if (!target.in_support(y.data())) continue;
      const double down = target.log_likelihood(y.data());
      curvature = (up - 2.0 * centre + down) / (h * h);
    }
    scales[i] = std::isfinite(curvature) && curvature < 0
                    ? std::min(1.0 / std::sqrt(-curvature), cap[i])
                    : fallback;
  }
  return scales;
}

bool finite(double v) { return std::isfinite(v); }

/// The shear weight and its KiDS (lensfit) variant from the ellipticity variance C_ε.
void shear_weights(ObjectMeasurement& r, const MeasureConfig& c) {
  const double v = r.e_var;
  const bool galaxy = finite(r.re) && r.re > c.star_size_cut;
  if (!finite(v) || v < 0 || !galaxy) {
    r.weight = r.weight_kids = 0.0;
    return;
  }
  const double s2 = c.shape_noise * c.shape_noise;
  r.weight = 1.0 / (v + s2);
  const double emax2 = c.kids_e_max * c.kids_e_max;
  r.weight_kids = 2.0 * v < emax2 ? 1.0 / (emax2 * v / (emax2 - 2.0 * v) + s2) : 0.0;
}

/// χ² of the group model, the background χ² and the F-test, shared by the group's objects.
struct GoodnessOfFit {
  double chi2 = NAN, chi2_background = NAN, pvalue = NAN;
  long dof = 0, dof_background = 0;
  bool no_background = false;
};

GoodnessOfFit goodness_of_fit(const Likelihood& likelihood, const std::vector<GalaxyParams>& params,
                              const std::vector<double>& fluxes, LikelihoodWorkspace& ws) {
  GoodnessOfFit g;
  g.chi2 = -2.0 * likelihood.joint(params.data(), fluxes.data(), ws);
  g.dof = likelihood.unmasked_pixels() - kJointParams * likelihood.objects();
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

bool at_prior_bound(const Prior& p, const double* x) {
  constexpr double tol = 1e-3;
  return std::hypot(x[0], x[1]) > p.e_max - 10 * tol || x[2] > p.re_max - tol ||
         std::abs(x[3]) > p.offset_max - tol || std::abs(x[4]) > p.offset_max - tol;
}

/// Fill the estimate fields of `r` from parameters (shape + fluxes) of one object.
void set_estimate(ObjectMeasurement& r, const double* shape, double flux_disc, double flux_bulge) {
  r.e1 = shape[0];
  r.e2 = shape[1];
  r.re = shape[2];
  r.du = shape[3];
  r.dv = shape[4];
  r.flux_disc = flux_disc;
  r.flux_bulge = flux_bulge;
  r.flux = flux_disc + flux_bulge;
  r.bulge_fraction = r.flux > 0 ? flux_bulge / r.flux : NAN;
}

void sanitise(ObjectMeasurement& r) {
  double* values[] = {&r.e1, &r.e2, &r.re, &r.du, &r.dv, &r.flux, &r.e_var, &r.weight};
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

}  // namespace

void MeasureConfig::validate() const {
  using detail::require;
  prior.validate();
  optimiser.validate();
  sampler.validate();
  require(finite(initial_re) && initial_re >= prior.re_min && initial_re <= prior.re_max,
          "initial_re", "must lie inside the prior's r_e bounds");
  require(finite(shape_noise) && shape_noise > 0, "shape_noise", "must be positive");
  require(finite(star_size_cut) && star_size_cut >= 0, "star_size_cut", "must be >= 0");
  require(finite(kids_e_max) && kids_e_max > 0 && kids_e_max < 1, "kids_e_max",
          "must be in (0, 1)");
  require(finite(ftest_alpha) && ftest_alpha > 0 && ftest_alpha < 1, "ftest_alpha",
          "must be in (0, 1)");
  require(finite(min_acceptance) && min_acceptance >= 0 && min_acceptance < 1, "min_acceptance",
          "must be in [0, 1)");
}

std::vector<ObjectMeasurement> measure_group(const Likelihood& likelihood,
                                             const std::vector<std::uint64_t>& ids,
                                             const MeasureConfig& config) {
  config.validate();
  const int objects = likelihood.objects();
  detail::require(static_cast<int>(ids.size()) == objects, "ids",
                  "need one id per object of the likelihood");
  std::vector<ObjectMeasurement> results(objects);
  for (int k = 0; k < objects; ++k) results[k].id = ids[k];
  if (likelihood.unmasked_pixels() == 0) {
    for (auto& r : results) r.flags |= kFlagNoData;
    return results;
  }

  const Prior& prior = likelihood.prior();
  const bool single = objects == 1;
  const int stride = single ? kShapeParams : kJointParams;
  const int n = objects * stride;
  Rng rng = Rng::for_object(config.seed, ids[0]);
  const unsigned long optimiser_seed = static_cast<unsigned long>(rng.next());
  LikelihoodWorkspace ws(likelihood);
  detail::MarginalTarget marginal(likelihood, ws);
  detail::JointTarget joint(likelihood, ws);
  LogTarget& target = single ? static_cast<LogTarget&>(marginal) : joint;
  auto calls = [&] { return marginal.calls + joint.calls; };

  // Start: circular galaxies of the nominal size at the nominal positions; for groups the
  // fluxes from each object's own linear fit there.
  Vector x = Vector::Zero(n);
  Vector flux_scale = Vector::Ones(objects);
  const GalaxyParams initial{0.0, 0.0, config.initial_re, 0.0, 0.0};
  for (int k = 0; k < objects; ++k) {
    x[k * stride + 2] = config.initial_re;
    if (!single) {
      const FluxNormalEquations eq = likelihood.normal_equations(initial, ws, k);
      const FluxSolution s = solve_fluxes(eq);
      // A flux scale: the fitted flux, or its 1σ error when that is larger.
      const double sigma = eq.fisher[0][0] > 0 ? 1.0 / std::sqrt(eq.fisher[0][0]) : 1.0;
      flux_scale[k] = std::max(s.flux[0] + s.flux[1], sigma);
      x[k * stride + 5] = std::max(s.flux[0], prior.flux_min) + 0.5 * sigma;
      x[k * stride + 6] = std::max(s.flux[1], prior.flux_min) + 0.5 * sigma;
    }
  }
  Vector lower, upper, step;
  parameter_box(prior, objects, stride, flux_scale, lower, upper, step);

  // Pre-optimisation. Groups: offsets and fluxes first, then everything (Sect. 2.2), with
  // evaluation caps scaled by the number of objects (the paper's caps are for one).
  OptimiserConfig oc = config.optimiser;
  oc.powell_evaluations *= objects;
  oc.simplex_evaluations *= objects;
  OptimiserResult best;
  best.x = x;
  if (!single) {
    std::vector<bool> free(n, false);
    for (int k = 0; k < objects; ++k)
      for (int i : {3, 4, 5, 6}) free[k * stride + i] = true;
    best = optimise(target, x, free, lower, upper, step, stride, prior.e_max, oc, optimiser_seed);
  }
  best = optimise(target, best.x, std::vector<bool>(n, true), lower, upper, step, stride,
                  prior.e_max, oc, optimiser_seed + 1);

  // The bulge of the default model is an exponential 11x smaller than the disc: a pure bulge
  // of size r_e is nearly a pure disc of size r_e × (r_h/r_e)/a_b. When the optimum is
  // bulge-dominated, optimise from that disc too and keep it unless the data clearly prefer
  // the bulge (the images are almost the same, so ellipticity is unaffected either way).
  bool swapped = false;
  const ProfileConfig& profile = likelihood.bank().config();
  if (single && best.ok && config.resolve_bulge_mode && profile.bulge_sersic_index == 1.0) {
    FluxSolution s;
    likelihood.marginal(detail::shape_at(best.x.data()), ws, &s);
    const double ratio = profile.bulge_size_ratio / profile.bulge_sersic_b();
    if (s.flux[1] > s.flux[0] && best.x[2] * ratio >= prior.re_min) {
      Vector mirror = best.x;
      mirror[2] *= ratio;
      OptimiserResult alt =
          optimise(target, mirror, std::vector<bool>(n, true), lower, upper, step, stride,
                   prior.e_max, oc, optimiser_seed + 2);
      FluxSolution t;
      likelihood.marginal(detail::shape_at(alt.x.data()), ws, &t);
      constexpr double kPreferDisc = 1.0;  // ln L units
      if (alt.ok && alt.value >= best.value - kPreferDisc && t.flux[0] >= t.flux[1]) {
        alt.evaluations += best.evaluations;
        best = alt;
        swapped = true;
      }
    }
  }
  const long optimiser_calls = calls();
  if (!best.ok) {
    for (auto& r : results) {
      r.flags |= kFlagOptimiserFailed;
      r.likelihood_calls = r.optimiser_calls = optimiser_calls;
    }
    return results;
  }

  // Estimate: the MAP alone, or the chain mean.
  Vector estimate = best.x, map_point = best.x;
  Eigen::MatrixXd covariance;
  ChainResult chain;
  if (config.map_only) {
    covariance = laplace_covariance(target, best.x, 0.02 * step);
  } else {
    SamplerConfig sc = config.sampler;
    sc.keep_chain = config.keep_chain;
    if (sc.initial_scales.size() == 0 && sc.initial_covariance.size() == 0) {
      // Start the proposal from the posterior's shape at the optimum: the Laplace covariance
      // (correlations matter: size, flux and bulge fraction are strongly degenerate), or,
      // failing that, per-parameter curvature widths; capped at the box's initial steps.
      const Eigen::MatrixXd laplace = laplace_covariance(target, best.x, 0.02 * step);
      if (laplace.rows() == n) {
        sc.initial_scales = laplace.diagonal().cwiseSqrt().cwiseMin(step);
        sc.initial_covariance = (sc.proposal_scale * sc.proposal_scale / n) * laplace;
      } else {
        sc.initial_scales = curvature_scales(target, best.x, best.value, 0.02 * step,
                                             sc.initial_scale, step);
      }
    }
    chain = TemperedSampler(sc).run(target, best.x, rng);
    if (chain.ok()) {
      estimate = chain.mean;
      covariance = chain.covariance;
      if (chain.best_log_likelihood > best.value) map_point = chain.best_point;
    }
  }

  // Per-object parameters and fluxes at the estimate and at the MAP.
  std::vector<GalaxyParams> params(objects), map_params(objects);
  std::vector<double> fluxes(2 * objects), map_fluxes(2 * objects);
  std::vector<double> snr(objects, NAN);
  for (int k = 0; k < objects; ++k) {
    params[k] = detail::shape_at(estimate.data() + k * stride);
    map_params[k] = detail::shape_at(map_point.data() + k * stride);
    if (single) {
      FluxSolution s, m;
      likelihood.marginal(params[k], ws, &s);
      likelihood.marginal(map_params[k], ws, &m);
      fluxes = {s.flux[0], s.flux[1]};
      map_fluxes = {m.flux[0], m.flux[1]};
      snr[k] = std::sqrt(2.0 * s.gain);
    } else {
      for (int c = 0; c < 2; ++c) {
        fluxes[2 * k + c] = estimate[k * stride + 5 + c];
        map_fluxes[2 * k + c] = map_point[k * stride + 5 + c];
      }
      const FluxNormalEquations eq = likelihood.normal_equations(params[k], ws, k);
      const double fd = fluxes[2 * k], fb = fluxes[2 * k + 1];
      snr[k] = std::sqrt(std::max(0.0, fd * fd * eq.fisher[0][0] + 2 * fd * fb * eq.fisher[0][1] +
                                           fb * fb * eq.fisher[1][1]));
    }
  }
  const GoodnessOfFit fit = goodness_of_fit(likelihood, params, fluxes, ws);

  for (int k = 0; k < objects; ++k) {
    ObjectMeasurement& r = results[k];
    const int o = k * stride;
    set_estimate(r, estimate.data() + o, fluxes[2 * k], fluxes[2 * k + 1]);
    for (int i = 0; i < 5; ++i) r.map[i] = map_point[o + i];
    r.map[5] = map_fluxes[2 * k];
    r.map[6] = map_fluxes[2 * k + 1];
    if (covariance.rows() == n) {
      r.e_covariance = covariance.block(o, o, 2, 2);
      r.e_var = 0.5 * (r.e_covariance(0, 0) + r.e_covariance(1, 1));
    } else {
      r.flags |= config.map_only ? kFlagNoCovariance : kFlagSamplerFailed;
    }
    shear_weights(r, config);
    r.snr = snr[k];
    r.chi2 = fit.chi2;
    r.dof = fit.dof;
    r.chi2_background = fit.chi2_background;
    r.dof_background = fit.dof_background;
    r.ftest_pvalue = fit.pvalue;
    if (fit.no_background) r.flags |= kFlagNoBackground;
    if (finite(fit.pvalue) && fit.pvalue < config.ftest_alpha) r.flags |= kFlagBadFit;
    if (at_prior_bound(prior, estimate.data() + o)) r.flags |= kFlagAtPriorBound;
    if (swapped) r.flags |= kFlagBulgeModeSwapped;
    if (!config.map_only) {
      if (!chain.ok()) r.flags |= kFlagSamplerFailed;
      r.acceptance = chain.acceptance_rate;
      if (chain.ok() && chain.acceptance_rate < config.min_acceptance)
        r.flags |= kFlagLowAcceptance;
      if (chain.autocorrelation_time.size() == n) {
        r.autocorrelation_time = chain.autocorrelation_time.segment(o, stride);
        r.effective_samples = chain.effective_sample_size.segment(o, stride);
      }
      if (config.keep_chain && chain.chain.cols() == n) r.chain = chain.chain.middleCols(o, stride);
    }
    r.optimiser_calls = optimiser_calls;
    r.likelihood_calls = calls();
    sanitise(r);
  }
  return results;
}

}  // namespace lensmc
