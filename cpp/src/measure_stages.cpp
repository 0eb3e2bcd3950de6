// The first three stages of measure_group (start point, pre-optimisation, sampling) and the
// FitLayout they share. The summary stage is in measure_summary.cpp.
#include "measure_stages.hpp"

#include "importance_sampler.hpp"

#include <algorithm>
#include <cmath>

namespace lensmc::detail {

using Vector = Eigen::VectorXd;

FitLayout::FitLayout(const Likelihood& likelihood, LikelihoodWorkspace& workspace)
    : likelihood_(likelihood),
      workspace_(workspace),
      stride_(likelihood.objects() == 1 ? param::marginal_stride : param::joint_stride),
      marginal_(likelihood, workspace),
      joint_(likelihood, workspace) {}

LogTarget& FitLayout::target() {
  return samples_fluxes() ? static_cast<LogTarget&>(joint_) : marginal_;
}

ParameterBox FitLayout::box(const Vector& flux_scale) const {
  const Prior& prior = likelihood_.prior();
  const int n = size();
  ParameterBox b{Vector(n), Vector(n), Vector(n), Vector(n)};
  for (int k = 0; k < objects(); ++k) {
    const int o = k * stride_;
    auto set = [&](int i, double lower, double upper, double step, double scale) {
      b.lower[o + i] = lower;
      b.upper[o + i] = upper;
      b.step[o + i] = step;
      b.scale[o + i] = scale;
    };
    // The gradient algorithm's scales are in the ratio of typical posterior widths: r_e and
    // the offsets are about 3x better measured than e (in their units) for galaxies of
    // r_e ~ 0.3". On posterior_speed.py's galaxies this took L-BFGS from 18 to 14
    // value-and-gradient calls (median) and SLSQP from 22 to 19, at the same MAPs.
    set(param::e1, -prior.e_max, prior.e_max, 0.1, 0.1);
    set(param::e2, -prior.e_max, prior.e_max, 0.1, 0.1);
    set(param::re, prior.re_min, prior.re_max, 0.1, 0.03);
    set(param::du, -prior.offset_max, prior.offset_max, 0.05, 0.015);
    set(param::dv, -prior.offset_max, prior.offset_max, 0.05, 0.015);
    if (samples_fluxes()) {
      set(param::flux_disc, prior.flux_min, HUGE_VAL, 0.2 * flux_scale[k], 0.2 * flux_scale[k]);
      set(param::flux_bulge, prior.flux_min, HUGE_VAL, 0.2 * flux_scale[k],
          0.2 * flux_scale[k]);
    }
  }
  return b;
}

void FitLayout::start_fluxes(int k, const GalaxyParams& shape, Vector& x,
                             Vector& flux_scale) const {
  if (!samples_fluxes()) return;
  const FluxNormalEquations eq = likelihood_.normal_equations(shape, workspace_, k);
  const FluxSolution s = solve_fluxes(eq);
  const double sigma = eq.fisher[0][0] > 0 ? 1.0 / std::sqrt(eq.fisher[0][0]) : 1.0;
  const double flux_min = likelihood_.prior().flux_min;
  flux_scale[k] = std::max(s.flux[0] + s.flux[1], sigma);
  x[k * stride_ + param::flux_disc] = std::max(s.flux[0], flux_min) + 0.5 * sigma;
  x[k * stride_ + param::flux_bulge] = std::max(s.flux[1], flux_min) + 0.5 * sigma;
}

std::vector<bool> FitLayout::offsets_and_fluxes() const {
  std::vector<bool> free(size(), false);
  for (int k = 0; k < objects(); ++k)
    for (int i : {param::du, param::dv, param::flux_disc, param::flux_bulge})
      if (i < stride_) free[k * stride_ + i] = true;
  return free;
}

ObjectFit FitLayout::object_fit(const Vector& estimate, const Vector& map_point, int k) const {
  ObjectFit f;
  f.params = shape_at(estimate.data() + k * stride_);
  f.map_params = shape_at(map_point.data() + k * stride_);
  if (!samples_fluxes()) {
    FluxSolution s, m;
    likelihood_.marginal(f.params, workspace_, &s);
    likelihood_.marginal(f.map_params, workspace_, &m);
    f.flux_disc = s.flux[0];
    f.flux_bulge = s.flux[1];
    f.map_flux_disc = m.flux[0];
    f.map_flux_bulge = m.flux[1];
    f.snr = std::sqrt(2.0 * s.gain);
    return f;
  }
  f.flux_disc = estimate[k * stride_ + param::flux_disc];
  f.flux_bulge = estimate[k * stride_ + param::flux_bulge];
  f.map_flux_disc = map_point[k * stride_ + param::flux_disc];
  f.map_flux_bulge = map_point[k * stride_ + param::flux_bulge];
  const FluxNormalEquations eq = likelihood_.normal_equations(f.params, workspace_, k);
  const double fd = f.flux_disc, fb = f.flux_bulge;
  f.snr = std::sqrt(std::max(0.0, fd * fd * eq.fisher[0][0] + 2 * fd * fb * eq.fisher[0][1] +
                                      fb * fb * eq.fisher[1][1]));
  return f;
}

StartPoint start_point(const FitLayout& layout, const MeasureConfig& config) {
  const int objects = layout.objects();
  Vector x = Vector::Zero(layout.size());
  Vector flux_scale = Vector::Ones(objects);
  const GalaxyParams initial{0.0, 0.0, config.initial_re, 0.0, 0.0};
  for (int k = 0; k < objects; ++k) {
    x[k * layout.stride() + param::re] = config.initial_re;
    layout.start_fluxes(k, initial, x, flux_scale);
  }
  return {x, layout.box(flux_scale)};
}

PreOptimum pre_optimise(FitLayout& layout, const StartPoint& start, const MeasureConfig& config,
                        unsigned long seed) {
  // The paper's evaluation caps are for one object.
  OptimiserConfig oc = config.optimiser;
  oc.powell_evaluations *= layout.objects();
  oc.simplex_evaluations *= layout.objects();
  oc.gradient_evaluations *= layout.objects();
  const double e_max = layout.likelihood().prior().e_max;
  const int n = layout.size();
  PreOptimum pre;
  pre.best.x = start.x;
  if (layout.samples_fluxes()) {
    pre.best = optimise(layout.target(), start.x, layout.offsets_and_fluxes(), start.box,
                        layout.stride(), e_max, oc, seed);
    pre.gradient_fallback = pre.best.gradient_fallback;
  }
  pre.best = optimise(layout.target(), pre.best.x, std::vector<bool>(n, true), start.box,
                      layout.stride(), e_max, oc, seed + 1);
  pre.gradient_fallback = pre.gradient_fallback || pre.best.gradient_fallback;
  pre.swapped = swap_bulge_mode(layout, start.box, oc, config, seed + 2, pre.best);
  pre.gradient_fallback = pre.gradient_fallback || pre.best.gradient_fallback;
  return pre;
}

bool swap_bulge_mode(FitLayout& layout, const ParameterBox& box, const OptimiserConfig& optimiser,
                     const MeasureConfig& config, unsigned long seed, OptimiserResult& best) {
  const Likelihood& likelihood = layout.likelihood();
  const ProfileConfig& profile = likelihood.bank().config();
  if (!best.ok || !config.resolve_bulge_mode || profile.bulge_sersic_index != 1.0) return false;
  const Prior& prior = likelihood.prior();
  const double ratio = profile.bulge_size_ratio / profile.bulge_sersic_b();
  constexpr double kPreferDisc = 1.0;  // ln L units
  if (layout.samples_fluxes()) return swap_member_bulge_modes(layout, box, optimiser, seed, best);
  FluxSolution s;
  likelihood.marginal(shape_at(best.x.data()), layout.workspace(), &s);
  if (!(s.flux[1] > s.flux[0] && best.x[param::re] * ratio >= prior.re_min)) return false;
  Vector mirror = best.x;
  mirror[param::re] *= ratio;
  OptimiserResult alt = optimise(layout.target(), mirror, std::vector<bool>(layout.size(), true),
                                 box, layout.stride(), prior.e_max, optimiser, seed);
  FluxSolution t;
  likelihood.marginal(shape_at(alt.x.data()), layout.workspace(), &t);
  if (!(alt.ok && alt.value >= best.value - kPreferDisc && t.flux[0] >= t.flux[1])) return false;
  alt.evaluations += best.evaluations;
  best = alt;
  return true;
}

bool swap_member_bulge_modes(FitLayout& layout, const ParameterBox& box,
                             const OptimiserConfig& optimiser, unsigned long seed,
                             OptimiserResult& best) {
  const Likelihood& likelihood = layout.likelihood();
  const ProfileConfig& profile = likelihood.bank().config();
  const double ratio = profile.bulge_size_ratio / profile.bulge_sersic_b();
  const double re_min = likelihood.prior().re_min;
  const int stride = layout.stride();
  constexpr double kPreferDisc = 1.0;  // ln L units, as for one object
  bool swapped = false;
  for (int k = 0; k < layout.objects(); ++k) {
    const int o = k * stride;
    const double disc = best.x[o + param::flux_disc], bulge = best.x[o + param::flux_bulge];
    if (!(bulge > disc && best.x[o + param::re] * ratio >= re_min)) continue;
    // The member's disc of the same light: size scaled, its fluxes exchanged; the other
    // members start where they are, and everything is optimised again.
    Vector mirror = best.x;
    mirror[o + param::re] *= ratio;
    mirror[o + param::flux_disc] = bulge;
    mirror[o + param::flux_bulge] = disc;
    OptimiserResult alt =
        optimise(layout.target(), mirror, std::vector<bool>(layout.size(), true), box, stride,
                 likelihood.prior().e_max, optimiser, seed + static_cast<unsigned long>(k));
    if (!(alt.ok && alt.value >= best.value - kPreferDisc &&
          alt.x[o + param::flux_disc] >= alt.x[o + param::flux_bulge]))
      continue;
    alt.evaluations += best.evaluations;
    alt.gradient_fallback = alt.gradient_fallback || best.gradient_fallback;
    best = alt;
    swapped = true;
  }
  return swapped;
}

SamplerConfig proposal_from_optimum(LogTarget& target, const OptimiserResult& best,
                                    const ParameterBox& box, const MeasureConfig& config) {
  SamplerConfig sc = config.sampler;
  sc.keep_chain = config.keep_chain;
  if (sc.initial_scales.size() != 0 || sc.initial_covariance.size() != 0) return sc;
  // The posterior's shape at the optimum: the Laplace covariance (correlations matter: size,
  // flux and bulge fraction are strongly degenerate), or, failing that, per-parameter
  // curvature widths; capped at the box's initial steps.
  const Eigen::Index n = best.x.size();
  const Eigen::MatrixXd laplace = laplace_covariance(target, best.x, 0.02 * box.step);
  if (laplace.rows() == n) {
    sc.initial_scales = laplace.diagonal().cwiseSqrt().cwiseMin(box.step);
    sc.initial_covariance = (sc.proposal_scale * sc.proposal_scale / n) * laplace;
  } else {
    sc.initial_scales = curvature_scales(target, best.x, best.value, 0.02 * box.step,
                                         sc.initial_scale, box.step);
  }
  return sc;
}

Sampling sample(FitLayout& layout, const OptimiserResult& best, const ParameterBox& box,
                const MeasureConfig& config, Rng& rng) {
  Sampling s;
  s.estimate = best.x;
  s.map_point = best.x;
  if (config.map_only) {
    // With the gradient optimiser, the Hessian from central differences of the gradient
    // (2n value-and-gradient calls) instead of the values' O(n²): 10 gradient calls, about
    // 23 likelihood-equivalents, instead of 51 values for one object.
    if (config.optimiser.gradient_algorithm != GradientAlgorithm::none &&
        layout.target().has_gradient()) {
      std::int64_t gradient_calls = 0;
      s.covariance =
          gradient_laplace_covariance(layout.target(), best.x, 0.02 * box.step, gradient_calls);
      if (s.covariance.rows() == best.x.size()) return s;
    }
    s.covariance = laplace_covariance(layout.target(), best.x, 0.02 * box.step);
    return s;
  }
  SamplerConfig sc;
  if (config.sampler.kind == SamplerKind::laplace_importance && layout.samples_fluxes()) {
    // Groups: the importance sampler's fallback is then the default chain, started from the
    // same proposal (the values' Laplace covariance, capped at the box's steps). Started from
    // the gradient Hessian's, or the importance stages', covariance instead, 14-parameter
    // pair chains came back with variances 10-100x too small (GalSim pairs 0.5-1" apart,
    // pull_calibration.py), which the 2n-call Hessian does not save there.
    sc = proposal_from_optimum(layout.target(), best, box, config);
  } else if (config.sampler.kind == SamplerKind::laplace_importance) {
    // The importance sampler builds its own Laplace covariance from the gradient (2n calls
    // instead of proposal_from_optimum's O(n²) values); its Hessian steps are
    // importance_step_fraction of these scales (by default 0.02 of the box's steps, as
    // laplace_covariance), which also start the fallback chain when that covariance fails.
    sc = config.sampler;
    sc.keep_chain = config.keep_chain;
    if (sc.initial_scales.size() == 0) sc.initial_scales = 0.1 * box.step;
  } else {
    sc = proposal_from_optimum(layout.target(), best, box, config);
  }
  s.chain = TemperedSampler(sc).run(layout.target(), best.x, rng);
  if (s.chain.ok()) {
    s.estimate = s.chain.mean;
    s.covariance = s.chain.covariance;
    if (s.chain.best_log_likelihood > best.value) s.map_point = s.chain.best_point;
  }
  return s;
}

}  // namespace lensmc::detail
