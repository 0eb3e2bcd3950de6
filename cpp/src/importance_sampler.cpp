#include "importance_sampler.hpp"

#include <Eigen/Cholesky>

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>

namespace lensmc::detail {

namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

/// Shape and scale of a generalised Pareto fit to exceedances x (ascending, > 0): the
/// Zhang & Stephens (2009) posterior-mean estimate of θ = -k/σ over a grid, then
/// k = mean ln(1 - θ x), and a weak prior (10 pseudo-observations at k = 0.5).
void fit_generalised_pareto(const std::vector<double>& x, double& k, double& sigma) {
  const int n = static_cast<int>(x.size());
  const int grid = 30 + static_cast<int>(std::sqrt(static_cast<double>(n)));
  const double quartile = x[std::max(0, static_cast<int>(n / 4.0 + 0.5) - 1)];
  std::vector<double> theta(grid), profile(grid);
  for (int j = 0; j < grid; ++j) {
    theta[j] = 1.0 / x[n - 1] +
               (1.0 - std::sqrt(grid / (j + 0.5))) / (3.0 * quartile);
    double mean_log = 0.0;
    for (double xi : x) mean_log += std::log1p(-theta[j] * xi);
    mean_log /= n;
    // Profile log-likelihood of θ with k at its conditional estimate.
    profile[j] = n * (std::log(-theta[j] / mean_log) - mean_log - 1.0);
  }
  double theta_hat = 0.0;
  for (int j = 0; j < grid; ++j) {
    double denominator = 0.0;
    for (int i = 0; i < grid; ++i) denominator += std::exp(profile[i] - profile[j]);
    const double w = 1.0 / denominator;
    if (std::isfinite(w)) theta_hat += w * theta[j];
  }
  double mean_log = 0.0;
  for (double xi : x) mean_log += std::log1p(-theta_hat * xi);
  mean_log /= n;
  sigma = -mean_log / theta_hat;
  k = (n * mean_log + 10.0 * 0.5) / (n + 10.0);
}

}  // namespace

double pareto_smooth(std::vector<double>& log_weights) {
  std::vector<int> order;
  for (int i = 0; i < static_cast<int>(log_weights.size()); ++i)
    if (std::isfinite(log_weights[i])) order.push_back(i);
  const int s = static_cast<int>(order.size());
  const int tail = std::min(static_cast<int>(std::ceil(0.2 * s)),
                            static_cast<int>(std::ceil(3.0 * std::sqrt(static_cast<double>(s)))));
  if (tail < 5 || tail >= s) return kNaN;
  std::sort(order.begin(), order.end(),
            [&](int a, int b) { return log_weights[a] < log_weights[b]; });
  const double top = log_weights[order[s - 1]];
  const double cut = std::exp(log_weights[order[s - tail - 1]] - top);
  std::vector<double> exceedance(tail);
  for (int i = 0; i < tail; ++i)
    exceedance[i] = std::exp(log_weights[order[s - tail + i]] - top) - cut;
  // A flat tail (equal weights to rounding: an exact proposal) has nothing to smooth, and its
  // rounding-level exceedances would make the fit meaningless.
  if (!(exceedance[tail - 1] > 1e-9)) return 0.0;
  // Ties at the threshold give zero exceedances; the fit needs positive ones.
  for (double& e : exceedance) e = std::max(e, 1e-300);
  double k = 0.0, sigma = 0.0;
  fit_generalised_pareto(exceedance, k, sigma);
  if (!std::isfinite(k) || !std::isfinite(sigma) || sigma <= 0) return kNaN;
  for (int i = 0; i < tail; ++i) {
    const double p = (i + 0.5) / tail;
    const double q = std::abs(k) < 1e-12 ? -sigma * std::log1p(-p)
                                         : sigma / k * (std::pow(1.0 - p, -k) - 1.0);
    log_weights[order[s - tail + i]] = std::min(0.0, std::log(q + cut)) + top;
  }
  return k;
}

Eigen::MatrixXd gradient_laplace_covariance(LogTarget& target, const Eigen::VectorXd& x,
                                            const Eigen::VectorXd& step,
                                            std::int64_t& gradient_calls) {
  const int n = static_cast<int>(x.size());
  Eigen::MatrixXd hessian(n, n);
  Eigen::VectorXd y = x, up(n), down(n);
  for (int i = 0; i < n; ++i) {
    double h = step[i];
    for (int tries = 0; tries < 20; ++tries, h *= 0.5) {
      y = x;
      y[i] = x[i] + h;
      const bool inside_up = target.in_support(y.data());
      y[i] = x[i] - h;
      if (inside_up && target.in_support(y.data())) break;
    }
    y = x;
    y[i] = x[i] + h;
    if (!target.in_support(y.data())) return {};
    const double vu = target.log_likelihood_gradient(y.data(), up.data());
    y[i] = x[i] - h;
    if (!target.in_support(y.data())) return {};
    const double vd = target.log_likelihood_gradient(y.data(), down.data());
    gradient_calls += 2;
    if (!std::isfinite(vu) || !std::isfinite(vd) || !up.allFinite() || !down.allFinite())
      return {};
    hessian.col(i) = (up - down) / (2.0 * h);
  }
  const Eigen::MatrixXd symmetric = 0.5 * (hessian + hessian.transpose());
  Eigen::LLT<Eigen::MatrixXd> llt(-symmetric);
  if (llt.info() != Eigen::Success) return {};
  Eigen::MatrixXd covariance = llt.solve(Eigen::MatrixXd::Identity(n, n));
  if (!covariance.allFinite()) return {};
  return covariance;
}

namespace {

/// One stage of importance draws from a Student-t (or Gaussian) proposal.
struct ImportanceStage {
  Eigen::MatrixXd x;                 ///< draws × parameters
  std::vector<double> log_l, log_w;  ///< ln L and (Pareto-smoothed) ln weight; -inf: none
  Eigen::VectorXd weights;           ///< normalised weights (empty when none is finite)
  double khat = kNaN, ess = kNaN;
  std::int64_t calls = 0, invalid = 0;
};

/// `draws` points x = centre + L z √(ν/χ²_ν) (Student-t with ν = dof, L Lᵀ = covariance;
/// Gaussian when dof is 0), their likelihoods, Pareto-smoothed weights, k̂ and ESS. The best
/// point seen is kept in best / best_point across stages.
ImportanceStage draw_stage(LogTarget& target, const Eigen::VectorXd& centre,
                           const Eigen::MatrixXd& factor, int draws, int dof, Rng& rng,
                           double& best, Eigen::VectorXd& best_point) {
  const int n = static_cast<int>(centre.size());
  ImportanceStage s;
  s.x.resize(draws, n);
  s.log_l.assign(draws, -kInf);
  s.log_w.assign(draws, -kInf);
  Eigen::VectorXd z(n), point(n);
  for (int d = 0; d < draws; ++d) {
    for (int i = 0; i < n; ++i) z[i] = rng.normal();
    double stretch = 1.0;
    if (dof > 0) {
      double chi2 = 0.0;
      for (int i = 0; i < dof; ++i) {
        const double g = rng.normal();
        chi2 += g * g;
      }
      stretch = std::sqrt(dof / chi2);
    }
    point = centre + stretch * (factor * z);
    s.x.row(d) = point.transpose();
    const double m2 = z.squaredNorm() * stretch * stretch;  // Mahalanobis distance²
    const double log_q = dof > 0 ? -0.5 * (dof + n) * std::log1p(m2 / dof) : -0.5 * m2;
    if (!point.allFinite() || !target.in_support(point.data())) continue;  // weight 0
    ++s.calls;
    const double value = target.log_likelihood(point.data());
    if (!std::isfinite(value) || value == kInf) {
      ++s.invalid;
      continue;
    }
    s.log_l[d] = value;
    s.log_w[d] = value - log_q;
    if (value > best) {
      best = value;
      best_point = point;
    }
  }
  s.khat = pareto_smooth(s.log_w);
  const double top = *std::max_element(s.log_w.begin(), s.log_w.end());
  if (!std::isfinite(top)) return s;
  s.weights = Eigen::VectorXd::Zero(draws);
  for (int d = 0; d < draws; ++d) s.weights[d] = std::exp(s.log_w[d] - top);
  const double total = s.weights.sum();
  if (!(total > 0)) {
    s.weights.resize(0);
    return s;
  }
  s.weights /= total;
  s.ess = 1.0 / s.weights.squaredNorm();
  return s;
}

bool passes(const ImportanceStage& s, const SamplerConfig& config) {
  return s.weights.size() != 0 && std::isfinite(s.khat) && s.khat <= config.importance_max_khat &&
         std::isfinite(s.ess) && s.ess >= config.importance_min_ess;
}

}  // namespace

ChainResult run_laplace_importance(const SamplerConfig& config, LogTarget& target,
                                   const Eigen::VectorXd& start, const Eigen::VectorXd& scales,
                                   Rng& rng) {
  const int n = static_cast<int>(start.size());
  std::int64_t gradient_calls = 0, calls = 0, invalid = 0;
  Eigen::MatrixXd covariance;
  if (target.has_gradient())
    covariance = gradient_laplace_covariance(target, start,
                                             config.importance_step_fraction * scales,
                                             gradient_calls);

  const int draws = config.importance_draws;
  Eigen::VectorXd best_point = start;
  double best = -kInf;
  ImportanceStage stage;
  Eigen::MatrixXd proposal = covariance;  // the last stage's proposal covariance
  int stages = 0;
  if (covariance.rows() == n) {
    Eigen::VectorXd centre = start;
    for (;;) {
      const Eigen::MatrixXd factor = Eigen::LLT<Eigen::MatrixXd>(proposal).matrixL();
      stage = draw_stage(target, centre, factor, draws, config.importance_dof, rng, best,
                         best_point);
      ++stages;
      calls += stage.calls;
      invalid += stage.invalid;
      if (passes(stage, config) || stages > config.importance_adapt_stages ||
          stage.weights.size() == 0)
        break;
      // Faint galaxies' posteriors are skewed (in r_e and with it the flux): their mean lies
      // up to a few Laplace σ from the MAP and their r_e variance is up to a few times the
      // Hessian's, so the Laplace proposal's weights fail. The failed draws still locate the
      // bulk: redraw from their weighted mean with the average of their weighted covariance
      // and the Laplace one (positive definite even when a few draws carry all the weight).
      const Eigen::VectorXd mean = stage.x.transpose() * stage.weights;
      const Eigen::MatrixXd centred = stage.x.rowwise() - mean.transpose();
      const double unbias = std::max(1e-12, 1.0 - stage.weights.squaredNorm());
      const Eigen::MatrixXd weighted =
          (centred.transpose() * stage.weights.asDiagonal() * centred) / unbias;
      const Eigen::MatrixXd next = 0.25 * (weighted + weighted.transpose()) + 0.5 * covariance;
      if (!mean.allFinite() || !next.allFinite() ||
          Eigen::LLT<Eigen::MatrixXd>(next).info() != Eigen::Success)
        break;
      centre = mean;
      proposal = next;
    }
  }
  const Eigen::MatrixXd& x = stage.x;
  const std::vector<double>& log_l = stage.log_l;
  const Eigen::VectorXd& weights = stage.weights;
  const double khat = stage.khat, ess = stage.ess;

  const bool accepted = covariance.rows() == n && passes(stage, config);
  if (!accepted) {
    // The paper's chain, started along the last proposal's covariance when there is one.
    SamplerConfig fallback = config;
    fallback.kind = SamplerKind::tempered_metropolis;
    if (proposal.rows() == n && fallback.initial_covariance.size() == 0) {
      fallback.initial_covariance =
          (config.proposal_scale * config.proposal_scale / n) * proposal;
      fallback.initial_scales = proposal.diagonal().cwiseSqrt();
    }
    ChainResult result = TemperedSampler(fallback).run(target, start, rng);
    result.kind = SamplerKind::laplace_importance;
    result.flags |= chain_flag::importance_fallback;
    result.likelihood_calls += calls;
    result.invalid_likelihood_calls += invalid;
    result.gradient_calls = gradient_calls;
    result.importance_khat = khat;
    result.importance_ess = ess;
    result.importance_stages = stages;
    if (best > result.best_log_likelihood) {
      result.best_log_likelihood = best;
      result.best_point = best_point;
    }
    return result;
  }

  ChainResult result;
  result.kind = SamplerKind::laplace_importance;
  result.mean = x.transpose() * weights;
  const Eigen::MatrixXd centred = x.rowwise() - result.mean.transpose();
  // Weighted covariance with the reliability-weights correction 1 / (1 - Σw²).
  result.covariance = (centred.transpose() * weights.asDiagonal() * centred) /
                      (1.0 - weights.squaredNorm());
  result.effective_sample_size = Eigen::VectorXd::Constant(n, ess);
  result.autocorrelation_time = Eigen::VectorXd::Constant(n, draws / ess);
  result.acceptance_rate = result.overall_acceptance_rate = ess / draws;
  result.best_point = best_point;
  result.best_log_likelihood = best;
  result.likelihood_calls = calls;
  result.invalid_likelihood_calls = invalid;
  result.gradient_calls = gradient_calls;
  result.proposal_covariance = proposal;
  result.importance_khat = khat;
  result.importance_ess = ess;
  result.importance_stages = stages;
  if (invalid > 0) result.flags |= chain_flag::likelihood_not_finite;
  if (config.keep_chain) {
    // Systematic resampling into `samples` equally weighted rows.
    const int rows = config.samples;
    result.chain.resize(rows, n);
    result.chain_log_likelihood.resize(rows);
    const double offset = rng.uniform();
    double cumulative = weights[0];
    int d = 0;
    for (int r = 0; r < rows; ++r) {
      const double u = (r + offset) / rows;
      while (u > cumulative && d < draws - 1) cumulative += weights[++d];
      result.chain.row(r) = x.row(d);
      result.chain_log_likelihood[r] = log_l[d];
    }
  }
  return result;
}

}  // namespace lensmc::detail
