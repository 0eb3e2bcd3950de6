#include "lensmc/tempered_sampler.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>
#include <vector>

#include <Eigen/Cholesky>

#include "lensmc/chain_statistics.hpp"
#include "lensmc/errors.hpp"
#include "importance_sampler.hpp"

namespace lensmc {

namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
/// Ensemble walkers get this many tries at a valid starting point near the start.
constexpr int kWalkerStartTries = 100;
/// The fallback when a proposal re-estimate is unusable: variance / 4, i.e. step / 2.
constexpr double kFallbackVarianceFactor = 0.25;

/// Calls the target, sanitises its answers (NaN and +inf become -inf) and keeps the books:
/// number of calls, invalid answers and the best point seen.
class Evaluator {
 public:
  /// best_point starts at `start` so that it is defined even if nothing finite is found.
  Evaluator(LogTarget& target, const Eigen::VectorXd& start) : best_point(start), target_(target) {}

  bool in_support(const double* x) const { return target_.in_support(x); }

  /// ln L at x (inside the support), or -inf.
  double operator()(const double* x) {
    ++calls;
    double value = target_.log_likelihood(x);
    if (std::isnan(value) || value == kInf) {
      non_finite_seen = true;
      value = -kInf;
    }
    if (value == -kInf) {
      ++invalid_calls;
      return value;
    }
    if (value > best_log_likelihood) {
      best_log_likelihood = value;
      for (Eigen::Index i = 0; i < best_point.size(); ++i) best_point[i] = x[i];
    }
    return value;
  }

  Eigen::VectorXd best_point;
  double best_log_likelihood = -kInf;
  std::int64_t calls = 0;
  std::int64_t invalid_calls = 0;
  bool non_finite_seen = false;

 private:
  LogTarget& target_;
};

/// Metropolis acceptance of a move from ln L = `current` to ln L = `proposed` at
/// `temperature` given a uniform deviate u; -inf states lose to any finite one.
bool metropolis_accepts(double current, double proposed, double temperature, double u) {
  if (proposed == -kInf) return false;
  if (proposed >= current) return true;  // also covers current == -inf
  return std::log(u) < (proposed - current) / temperature;
}

/// One random-walk Metropolis chain with a Gaussian proposal that can be re-estimated from
/// its own burn-in history. All buffers are allocated by the constructor.
struct MetropolisChain {
  MetropolisChain(const Eigen::VectorXd& initial_scales, double initial_scale_factor,
                  double min_scale_fraction, int burn_in)
      : dimension(static_cast<int>(initial_scales.size())),
        x(dimension),
        proposal(dimension),
        z(dimension),
        covariance(Eigen::MatrixXd::Zero(dimension, dimension)),
        cholesky(Eigen::MatrixXd::Zero(dimension, dimension)),
        floor_variance(dimension),
        history(burn_in, dimension),
        moved(burn_in),
        window_mean(dimension),
        candidate(dimension, dimension),
        llt(dimension) {
    for (int i = 0; i < dimension; ++i) {
      const double s = initial_scales[i] * initial_scale_factor;
      covariance(i, i) = s * s;
      cholesky(i, i) = s;
      const double floor_scale = min_scale_fraction * initial_scales[i];
      floor_variance[i] = floor_scale * floor_scale;
    }
  }

  /// Propose x' = x + L z and accept or reject it at `temperature`. Draws λ normals and one
  /// uniform whatever the outcome. Returns whether the move was accepted.
  bool step(Evaluator& evaluate, Rng& rng, double temperature) {
    for (int i = 0; i < dimension; ++i) z[i] = rng.normal();
    for (int i = 0; i < dimension; ++i) {
      double shift = 0.0;
      for (int j = 0; j <= i; ++j) shift += cholesky(i, j) * z[j];
      proposal[i] = x[i] + shift;
    }
    const double u = rng.uniform();
    ++proposed;
    if (!evaluate.in_support(proposal.data())) return false;
    const double proposed_log_l = evaluate(proposal.data());
    if (!metropolis_accepts(log_l, proposed_log_l, temperature, u)) return false;
    x.swap(proposal);  // swaps the buffers, no copy, no allocation
    log_l = proposed_log_l;
    ++accepted;
    return true;
  }

  /// Store the state after burn-in step t, and whether that step moved the chain.
  void record(int t, bool step_moved) {
    history.row(t) = x.transpose();
    moved[t] = step_moved;
  }

  /// Re-estimate the proposal from the burn-in states [begin, end) (see TemperedSampler's
  /// documentation). Returns false if it had to fall back to shrinking the proposal.
  bool adapt(int begin, int end, double variance_factor) {
    const int n = end - begin;
    int moves = 0;
    for (int t = begin; t < end; ++t) moves += moved[t];
    bool estimated = false;
    if (moves >= dimension + 1) {
      for (int i = 0; i < dimension; ++i) {
        double sum = 0.0;
        for (int t = begin; t < end; ++t) sum += history(t, i);
        window_mean[i] = sum / n;
      }
      for (int i = 0; i < dimension; ++i) {
        for (int j = 0; j <= i; ++j) {
          double sum = 0.0;
          for (int t = begin; t < end; ++t)
            sum += (history(t, i) - window_mean[i]) * (history(t, j) - window_mean[j]);
          const double c = variance_factor * sum / (n - 1);
          candidate(i, j) = c;
          candidate(j, i) = c;
        }
        candidate(i, i) += floor_variance[i];
      }
      if (anchor_weight > 0.0) candidate = (1.0 - anchor_weight) * candidate + anchor_weight * anchor;
      estimated = candidate.allFinite() && install(candidate);
    }
    if (!estimated) {
      candidate = kFallbackVarianceFactor * covariance;
      for (int i = 0; i < dimension; ++i)
        candidate(i, i) = std::max(candidate(i, i), floor_variance[i]);
      install(candidate);  // keeps the previous proposal if even this fails
    }
    return estimated;
  }

  /// Factorise `c` and make it the proposal if it is positive definite.
  bool install(const Eigen::MatrixXd& c) {
    llt.compute(c);
    if (llt.info() != Eigen::Success) return false;
    covariance = c;
    cholesky = llt.matrixL();
    return true;
  }

  /// Re-estimates are blended with this covariance (the initial one, when the caller gave a
  /// full matrix): anchor_weight × anchor + (1 - anchor_weight) × chain estimate.
  Eigen::MatrixXd anchor;
  double anchor_weight = 0.0;

  int dimension;
  Eigen::VectorXd x, proposal, z;
  double log_l = -kInf;
  Eigen::MatrixXd covariance, cholesky;
  Eigen::VectorXd floor_variance;
  Eigen::MatrixXd history;  // burn_in × λ: the state after each burn-in step
  Eigen::Matrix<bool, Eigen::Dynamic, 1> moved;
  Eigen::VectorXd window_mean;
  Eigen::MatrixXd candidate;
  Eigen::LLT<Eigen::MatrixXd> llt;
  std::int64_t proposed = 0;
  std::int64_t accepted = 0;
};

/// When and from which burn-in states the proposal is re-estimated: after every
/// `adapt_every` steps, from the states drawn at the target temperature since `settled`
/// (the end of cooling), or from the last adapt_every states while fewer than that exist.
struct AdaptationSchedule {
  int adapt_every;
  int settled;
  bool due(int steps_done) const { return steps_done % adapt_every == 0; }
  int window_begin(int steps_done) const {
    return steps_done - settled >= adapt_every ? settled : steps_done - adapt_every;
  }
};

/// The kept samples and their log-likelihoods, allocated before the loop.
struct KeptSamples {
  KeptSamples(int samples, int dimension) : chain(samples, dimension), log_l(samples) {}
  void store(int row, const double* x, double log_likelihood) {
    for (Eigen::Index i = 0; i < chain.cols(); ++i) chain(row, i) = x[i];
    log_l[row] = log_likelihood;
  }
  Eigen::MatrixXd chain;
  Eigen::VectorXd log_l;
};

Eigen::VectorXd initial_scales_for(const SamplerConfig& config, int dimension) {
  if (config.initial_scales.size() == 0)
    return Eigen::VectorXd::Constant(dimension, config.initial_scale);
  detail::require(config.initial_scales.size() == dimension, "initial_scales",
                  "has " + std::to_string(config.initial_scales.size()) +
                      " entries but the target has " + std::to_string(dimension) + " parameters");
  return config.initial_scales;
}

int ensemble_walkers_for(const SamplerConfig& config, int dimension) {
  const int walkers = config.ensemble_walkers > 0 ? config.ensemble_walkers : 2 * dimension + 2;
  detail::require(walkers > dimension, "ensemble_walkers",
                  "must exceed the number of parameters (" + std::to_string(dimension) + "), got " +
                      std::to_string(walkers));
  return walkers;
}

void fill_not_available(ChainResult& result, int dimension) {
  result.mean = Eigen::VectorXd::Constant(dimension, kNaN);
  result.covariance = Eigen::MatrixXd::Constant(dimension, dimension, kNaN);
  result.autocorrelation_time = Eigen::VectorXd::Constant(dimension, kNaN);
  result.effective_sample_size = Eigen::VectorXd::Constant(dimension, kNaN);
}

/// Statistics, bookkeeping and flags common to every kind; `stride` is the number of
/// interleaved chains in `kept` (walkers for the ensemble, else 1).
void summarise(ChainResult& result, KeptSamples& kept, int stride, const Evaluator& evaluate,
               bool keep_chain) {
  const int dimension = static_cast<int>(kept.chain.cols());
  result.likelihood_calls = evaluate.calls;
  result.invalid_likelihood_calls = evaluate.invalid_calls;
  result.best_point = evaluate.best_point;
  result.best_log_likelihood = evaluate.best_log_likelihood;
  if (evaluate.non_finite_seen) result.flags |= chain_flag::likelihood_not_finite;
  if (evaluate.best_log_likelihood == -kInf) {
    // Nothing finite was ever seen: the "chain" is the start point repeated.
    result.flags |= chain_flag::no_finite_likelihood;
    fill_not_available(result, dimension);
    return;
  }
  result.mean = chain_mean(kept.chain);
  result.covariance = chain_covariance(kept.chain);
  result.autocorrelation_time = autocorrelation_times(kept.chain, stride);
  result.effective_sample_size =
      static_cast<double>(kept.chain.rows()) * result.autocorrelation_time.cwiseInverse();
  if ((kept.chain.rowwise() - kept.chain.row(0)).cwiseAbs().maxCoeff() == 0.0)
    result.flags |= chain_flag::stuck;
  if (keep_chain) {
    result.chain = std::move(kept.chain);
    result.chain_log_likelihood = std::move(kept.log_l);
  }
}

double rate(std::int64_t accepted, std::int64_t proposed) {
  return proposed > 0 ? static_cast<double>(accepted) / static_cast<double>(proposed) : 0.0;
}

// ---------------------------------------------------------------------------------------------
// The three algorithms. Each allocates everything first, then loops.

void run_tempered_metropolis(const SamplerConfig& config, Evaluator& evaluate,
                             const Eigen::VectorXd& start, const Eigen::VectorXd& scales,
                             Rng& rng, ChainResult& result) {
  const int dimension = static_cast<int>(start.size());
  MetropolisChain chain(scales, 1.0, config.min_scale_fraction, config.burn_in);
  if (config.initial_covariance.size() > 0) {
    if (chain.install(config.initial_covariance)) {
      chain.anchor = config.initial_covariance;
      chain.anchor_weight = config.initial_covariance_weight;
    } else {
      result.flags |= chain_flag::proposal_fallback;
    }
  }
  const AdaptationSchedule schedule{config.adapt_every,
                                    std::min(config.cool_steps, config.burn_in)};
  KeptSamples kept(config.samples, dimension);
  const double variance_factor = config.proposal_scale * config.proposal_scale / dimension;

  chain.x = start;
  chain.log_l = evaluate(start.data());
  if (chain.log_l == -kInf) result.flags |= chain_flag::start_likelihood_invalid;

  const bool restart = config.restart_after_cooling && config.heat > 0.0 && config.cool_steps > 0;
  for (int t = 0; t < config.burn_in; ++t) {
    chain.record(t, chain.step(evaluate, rng, config.temperature(t)));
    const int done = t + 1;
    if (restart && done == config.cool_steps && evaluate.best_log_likelihood > -kInf) {
      // The hot phase has explored; resume at T = 1 from the best point it (or the start)
      // found rather than wherever the random walk ended (see SamplerConfig).
      chain.x = evaluate.best_point;
      chain.log_l = evaluate.best_log_likelihood;
    }
    if (schedule.due(done) && !chain.adapt(schedule.window_begin(done), done, variance_factor))
      result.flags |= chain_flag::proposal_fallback;
  }
  const std::int64_t accepted_in_burn_in = chain.accepted;
  for (int s = 0; s < config.samples; ++s) {
    chain.step(evaluate, rng, 1.0);
    kept.store(s, chain.x.data(), chain.log_l);
  }

  result.acceptance_rate = rate(chain.accepted - accepted_in_burn_in, config.samples);
  result.overall_acceptance_rate = rate(chain.accepted, chain.proposed);
  result.proposal_covariance = chain.covariance;
  summarise(result, kept, 1, evaluate, config.keep_chain);
}

void run_affine_ensemble(const SamplerConfig& config, Evaluator& evaluate,
                         const Eigen::VectorXd& start, const Eigen::VectorXd& scales, Rng& rng,
                         ChainResult& result) {
  const int dimension = static_cast<int>(start.size());
  const int walkers = ensemble_walkers_for(config, dimension);
  const double a = config.ensemble_stretch;
  const int kept_sweeps = (config.samples + walkers - 1) / walkers;

  Eigen::MatrixXd position(dimension, walkers);  // one walker per column: contiguous
  Eigen::VectorXd log_l(walkers);
  Eigen::VectorXd trial(dimension);
  KeptSamples kept(config.samples, dimension);

  position.col(0) = start;
  log_l[0] = evaluate(start.data());
  if (log_l[0] == -kInf) result.flags |= chain_flag::start_likelihood_invalid;
  for (int k = 1; k < walkers; ++k) {
    bool placed = false;
    for (int attempt = 0; attempt < kWalkerStartTries && !placed; ++attempt) {
      for (int i = 0; i < dimension; ++i) trial[i] = start[i] + scales[i] * rng.normal();
      if (!evaluate.in_support(trial.data())) continue;
      const double value = evaluate(trial.data());
      if (value == -kInf) continue;
      position.col(k) = trial;
      log_l[k] = value;
      placed = true;
    }
    if (!placed) {
      position.col(k) = start;
      log_l[k] = log_l[0];
      result.flags |= chain_flag::walker_start_fallback;
    }
  }

  std::int64_t proposed = 0, accepted = 0;
  // One sweep of serial stretch moves: walker k moves along the line through another walker j,
  // y = x_j + z (x_k - x_j), z ~ g(z) ∝ 1/√z on [1/a, a] by inversion: z = ((a - 1) u + 1)² / a.
  auto sweep = [&]() {
    for (int k = 0; k < walkers; ++k) {
      const double u_pick = rng.uniform(), u_stretch = rng.uniform(), u_accept = rng.uniform();
      int j = static_cast<int>(u_pick * (walkers - 1));
      if (j >= k) ++j;
      const double root = (a - 1.0) * u_stretch + 1.0;
      const double z = root * root / a;
      for (int i = 0; i < dimension; ++i)
        trial[i] = position(i, j) + z * (position(i, k) - position(i, j));
      ++proposed;
      if (!evaluate.in_support(trial.data())) continue;
      const double value = evaluate(trial.data());
      if (value == -kInf) continue;
      // z^{λ-1} is the Jacobian of the stretch: it keeps the move reversible.
      const bool accept = log_l[k] == -kInf ||
                          std::log(u_accept) < (dimension - 1) * std::log(z) + (value - log_l[k]);
      if (!accept) continue;
      position.col(k) = trial;
      log_l[k] = value;
      ++accepted;
    }
  };

  for (int t = 0; t < config.burn_in; ++t) sweep();
  const std::int64_t accepted_in_burn_in = accepted, proposed_in_burn_in = proposed;
  for (int s = 0; s < kept_sweeps; ++s) {
    sweep();
    for (int k = 0; k < walkers; ++k) {
      const int row = s * walkers + k;
      if (row < config.samples) kept.store(row, position.col(k).data(), log_l[k]);
    }
  }

  result.acceptance_rate = rate(accepted - accepted_in_burn_in, proposed - proposed_in_burn_in);
  result.overall_acceptance_rate = rate(accepted, proposed);
  summarise(result, kept, walkers, evaluate, config.keep_chain);
}

void run_parallel_tempering(const SamplerConfig& config, Evaluator& evaluate,
                            const Eigen::VectorXd& start, const Eigen::VectorXd& scales, Rng& rng,
                            ChainResult& result) {
  const int dimension = static_cast<int>(start.size());
  const int rungs = config.pt_temperatures;
  std::vector<double> temperature(rungs), inverse_temperature(rungs);
  std::vector<MetropolisChain> chains;
  chains.reserve(rungs);
  for (int k = 0; k < rungs; ++k) {
    temperature[k] = std::pow(config.pt_ladder_ratio, k);
    inverse_temperature[k] = 1.0 / temperature[k];
    // A rung at temperature T samples a posterior about √T times wider: start its proposal so.
    chains.emplace_back(scales, std::sqrt(temperature[k]), config.min_scale_fraction,
                        config.burn_in);
  }
  KeptSamples kept(config.samples, dimension);
  std::vector<char> moved(rungs);  // whether each rung's last step was accepted
  const double variance_factor = config.proposal_scale * config.proposal_scale / dimension;

  const double start_log_l = evaluate(start.data());
  if (start_log_l == -kInf) result.flags |= chain_flag::start_likelihood_invalid;
  for (auto& chain : chains) {
    chain.x = start;
    chain.log_l = start_log_l;
  }

  // Every rung is at its own temperature from the first sweep: nothing to wait for.
  const AdaptationSchedule schedule{config.adapt_every, 0};
  std::int64_t swaps_proposed = 0, swaps_accepted = 0;
  auto sweep = [&](int index) {
    for (int k = 0; k < rungs; ++k) moved[k] = chains[k].step(evaluate, rng, temperature[k]);
    if ((index + 1) % config.pt_swap_interval != 0) return;
    for (int k = rungs - 2; k >= 0; --k) {
      MetropolisChain& cold = chains[k];
      MetropolisChain& hot = chains[k + 1];
      const double u = rng.uniform();
      ++swaps_proposed;
      bool accept;
      if (hot.log_l == -kInf) accept = false;  // never pass an invalid state down the ladder
      else if (cold.log_l == -kInf) accept = true;
      else accept = std::log(u) < (inverse_temperature[k] - inverse_temperature[k + 1]) *
                                      (hot.log_l - cold.log_l);
      if (!accept) continue;
      cold.x.swap(hot.x);
      std::swap(cold.log_l, hot.log_l);
      ++swaps_accepted;
    }
  };

  for (int t = 0; t < config.burn_in; ++t) {
    sweep(t);
    const int done = t + 1;
    for (int k = 0; k < rungs; ++k) {
      chains[k].record(t, moved[k] != 0);
      if (schedule.due(done) &&
          !chains[k].adapt(schedule.window_begin(done), done, variance_factor))
        result.flags |= chain_flag::proposal_fallback;
    }
  }
  MetropolisChain& cold = chains[0];
  const std::int64_t accepted_in_burn_in = cold.accepted;
  for (int s = 0; s < config.samples; ++s) {
    sweep(config.burn_in + s);
    kept.store(s, cold.x.data(), cold.log_l);
  }

  result.acceptance_rate = rate(cold.accepted - accepted_in_burn_in, config.samples);
  result.overall_acceptance_rate = rate(cold.accepted, cold.proposed);
  result.swap_acceptance_rate = rate(swaps_accepted, swaps_proposed);
  result.proposal_covariance = cold.covariance;
  summarise(result, kept, 1, evaluate, config.keep_chain);
}

}  // namespace

// -------------------------------------------------------------------------------------------

const char* to_string(SamplerKind kind) {
  switch (kind) {
    case SamplerKind::tempered_metropolis: return "tempered_metropolis";
    case SamplerKind::affine_ensemble: return "affine_ensemble";
    case SamplerKind::parallel_tempering: return "parallel_tempering";
    case SamplerKind::laplace_importance: return "laplace_importance";
  }
  return "unknown";
}

void SamplerConfig::validate() const {
  using detail::require;
  require(kind == SamplerKind::tempered_metropolis || kind == SamplerKind::affine_ensemble ||
              kind == SamplerKind::parallel_tempering || kind == SamplerKind::laplace_importance,
          "kind",
          "must be tempered_metropolis, affine_ensemble, parallel_tempering or "
          "laplace_importance");
  require(burn_in >= 0, "burn_in", "must be >= 0");
  require(samples >= 2, "samples", "must be >= 2 (a covariance needs two samples)");
  // 10^300 is still a finite double; the schedule would overflow beyond about 308.
  require(std::isfinite(heat) && heat >= 0 && heat <= 300, "heat", "must be in [0, 300]");
  require(cool_steps >= 0, "cool_steps", "must be >= 0");
  require((kind != SamplerKind::tempered_metropolis && kind != SamplerKind::laplace_importance) ||
              cool_steps <= burn_in,
          "cool_steps",
          "must not exceed burn_in: the kept phase must be at temperature 1");
  require(adapt_every >= 2, "adapt_every", "must be >= 2 (a covariance needs two samples)");
  require(std::isfinite(initial_scale) && initial_scale > 0, "initial_scale",
          "must be finite and positive");
  require(initial_scales.allFinite() &&
              (initial_scales.size() == 0 || initial_scales.minCoeff() > 0),
          "initial_scales", "must be finite and positive");
  require(std::isfinite(proposal_scale) && proposal_scale > 0, "proposal_scale",
          "must be finite and positive");
  require(std::isfinite(initial_covariance_weight) && initial_covariance_weight >= 0 &&
              initial_covariance_weight <= 1,
          "initial_covariance_weight", "must be in [0, 1]");
  require(std::isfinite(min_scale_fraction) && min_scale_fraction > 0 && min_scale_fraction <= 1,
          "min_scale_fraction", "must be in (0, 1]");
  require(ensemble_walkers == 0 || ensemble_walkers >= 2, "ensemble_walkers",
          "must be 0 (automatic: 2 x parameters + 2) or >= 2");
  require(std::isfinite(ensemble_stretch) && ensemble_stretch > 1, "ensemble_stretch",
          "must be finite and > 1");
  require(pt_temperatures >= 1 && pt_temperatures <= 64, "pt_temperatures", "must be in [1, 64]");
  require(std::isfinite(pt_ladder_ratio) && pt_ladder_ratio > 1 &&
              (pt_temperatures - 1) * std::log10(pt_ladder_ratio) <= 300,
          "pt_ladder_ratio", "must be > 1, with the hottest rung at most 1e300");
  require(pt_swap_interval >= 1, "pt_swap_interval", "must be >= 1");
  require(importance_draws >= 10, "importance_draws", "must be >= 10");
  require(importance_dof >= 0 && importance_dof <= 1000, "importance_dof",
          "must be in [0, 1000] (0: Gaussian)");
  require(std::isfinite(importance_max_khat) && importance_max_khat > 0, "importance_max_khat",
          "must be finite and positive");
  require(std::isfinite(importance_min_ess) && importance_min_ess >= 0, "importance_min_ess",
          "must be finite and >= 0");
  require(importance_adapt_stages >= 0 && importance_adapt_stages <= 10,
          "importance_adapt_stages", "must be in 0-10");
  require(std::isfinite(importance_step_fraction) && importance_step_fraction > 0,
          "importance_step_fraction", "must be finite and positive");
}

double SamplerConfig::temperature(int step) const {
  if (step >= cool_steps || heat == 0.0) return 1.0;
  return std::pow(10.0, heat * (1.0 - static_cast<double>(step) / cool_steps));
}

std::string describe_chain_flags(std::uint32_t flags) {
  static const struct {
    std::uint32_t bit;
    const char* name;
  } names[] = {
      {chain_flag::start_outside_support, "start_outside_support"},
      {chain_flag::start_not_finite, "start_not_finite"},
      {chain_flag::no_finite_likelihood, "no_finite_likelihood"},
      {chain_flag::stuck, "stuck"},
      {chain_flag::start_likelihood_invalid, "start_likelihood_invalid"},
      {chain_flag::likelihood_not_finite, "likelihood_not_finite"},
      {chain_flag::proposal_fallback, "proposal_fallback"},
      {chain_flag::walker_start_fallback, "walker_start_fallback"},
      {chain_flag::importance_fallback, "importance_fallback"},
  };
  std::string text;
  std::uint32_t known = 0;
  for (const auto& entry : names) {
    known |= entry.bit;
    if (!(flags & entry.bit)) continue;
    if (!text.empty()) text += ',';
    text += entry.name;
  }
  if (flags & ~known) text += std::string(text.empty() ? "" : ",") + "unknown";
  return text;
}

TemperedSampler::TemperedSampler(const SamplerConfig& config) : config_(config) {
  config_.validate();
}

ChainResult TemperedSampler::run(LogTarget& target, const Eigen::VectorXd& start, Rng& rng) const {
  const int dimension = target.dimension();
  detail::require(dimension >= 1, "target",
                  "dimension() must be >= 1, got " + std::to_string(dimension));
  detail::require(start.size() == dimension, "start",
                  "has " + std::to_string(start.size()) + " entries but the target has " +
                      std::to_string(dimension) + " parameters");
  const Eigen::VectorXd scales = initial_scales_for(config_, dimension);
  if (config_.kind == SamplerKind::affine_ensemble) ensemble_walkers_for(config_, dimension);
  detail::require(config_.initial_covariance.size() == 0 ||
                      (config_.initial_covariance.rows() == dimension &&
                       config_.initial_covariance.cols() == dimension &&
                       config_.initial_covariance.allFinite()),
                  "initial_covariance", "must be empty or a finite λ × λ matrix");

  ChainResult result;
  result.kind = config_.kind;
  result.best_point = start;
  result.best_log_likelihood = -kInf;
  // Failures that leave nothing to sample are reported before any evaluation.
  if (!start.allFinite()) result.flags |= chain_flag::start_not_finite;
  else if (!target.in_support(start.data())) result.flags |= chain_flag::start_outside_support;
  if (result.flags != 0) {
    fill_not_available(result, dimension);
    return result;
  }

  if (config_.kind == SamplerKind::laplace_importance)
    return detail::run_laplace_importance(config_, target, start, scales, rng);
  Evaluator evaluate(target, start);
  switch (config_.kind) {
    case SamplerKind::tempered_metropolis:
      run_tempered_metropolis(config_, evaluate, start, scales, rng, result);
      break;
    case SamplerKind::affine_ensemble:
      run_affine_ensemble(config_, evaluate, start, scales, rng, result);
      break;
    case SamplerKind::parallel_tempering:
      run_parallel_tempering(config_, evaluate, start, scales, rng, result);
      break;
    case SamplerKind::laplace_importance:
      break;  // dispatched above
  }
  return result;
}

}  // namespace lensmc
