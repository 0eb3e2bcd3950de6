#pragma once
/// @file tempered_sampler.hpp
/// The MCMC engine: tempered, adaptive Metropolis–Hastings (the paper's sampler, Sect. 2.3),
/// with an affine-invariant ensemble sampler and parallel tempering as alternatives.
///
/// The engine knows nothing about galaxies: it samples any LogTarget, a log-likelihood times
/// a flat prior with hard bounds. Configure a TemperedSampler once, then call run() per
/// object with that object's start point and its own Rng (Rng::for_object): results are then
/// bit-identical whatever the order, process or number of threads.

#include <cstdint>
#include <limits>
#include <string>

#include <Eigen/Core>

#include "lensmc/rng.hpp"

namespace lensmc {

/// The distribution to sample: p(x) ∝ exp(log_likelihood(x)) inside the support, 0 outside.
///
/// The prior is flat inside the support (hard bounds), so only the likelihood enters the
/// acceptance ratio. The sampler calls in_support() first and evaluates the likelihood only
/// inside the support; a proposal outside is rejected without an evaluation.
class LogTarget {
 public:
  virtual ~LogTarget() = default;
  /// Number of parameters λ (≥ 1).
  virtual int dimension() const = 0;
  /// Whether the prior is non-zero at the dimension() values at x.
  virtual bool in_support(const double* x) const = 0;
  /// ln p(D | x) up to a constant, at a point inside the support. Non-const so that
  /// implementations can use internal workspaces. Return -inf when the model cannot be
  /// evaluated: the sampler rejects the point. (NaN and +inf are treated as -inf, and
  /// flagged.)
  virtual double log_likelihood(const double* x) = 0;
  /// Whether log_likelihood_gradient() is implemented; the default is no.
  virtual bool has_gradient() const { return false; }
  /// ln p(D | x) as log_likelihood() returns it, and its gradient, dimension() entries, into
  /// `gradient`, for gradient-based optimisers; every entry NaN where it is not finite. The
  /// default, for targets without a gradient, evaluates the value and reports NaN entries.
  virtual double log_likelihood_gradient(const double* x, double* gradient) {
    for (int i = 0; i < dimension(); ++i) gradient[i] = std::numeric_limits<double>::quiet_NaN();
    return log_likelihood(x);
  }
};

/// Which algorithm TemperedSampler::run uses.
enum class SamplerKind : int {
  /// The paper's sampler: one Metropolis–Hastings chain, tempered and adapted in burn-in.
  tempered_metropolis = 0,
  /// Goodman & Weare (2010) ensemble of walkers with the stretch move.
  affine_ensemble = 1,
  /// Metropolis–Hastings chains on a ladder of fixed temperatures with state swaps.
  parallel_tempering = 2,
  /// Not a chain: the Laplace approximation at the start (the MAP) from finite differences
  /// of the target's gradient, then importance sampling from a Student-t (or Gaussian)
  /// proposal with that covariance, Pareto-smoothed weights. When the target has no
  /// gradient, the covariance fails, or the weights fail their diagnostic (k̂ above
  /// importance_max_khat or ESS below importance_min_ess) in every one of the
  /// 1 + importance_adapt_stages stages, it falls back to tempered_metropolis with the same
  /// config and sets chain_flag::importance_fallback. Each further stage draws afresh from
  /// a proposal centred on the previous stage's weighted mean, with the average of its
  /// weighted covariance and the Laplace one; only the last stage's draws are used.
  laplace_importance = 3,
};

/// Name of a kind ("tempered_metropolis", "affine_ensemble", "parallel_tempering",
/// "laplace_importance").
const char* to_string(SamplerKind kind);

/// Settings of a TemperedSampler. The defaults are the paper's.
///
/// Units of "steps": for tempered_metropolis one step is one proposal. For affine_ensemble
/// and parallel_tempering one step is one sweep, a proposal for every walker or for every
/// rung of the ladder, so a step costs that many likelihood calls.
struct SamplerConfig {
  SamplerKind kind = SamplerKind::tempered_metropolis;

  /// Burn-in steps, discarded (the paper's 500).
  int burn_in = 500;
  /// Kept samples N_MC after burn-in, at temperature 1 (the paper's 200). At least 2.
  int samples = 200;

  // --- tempering of the burn-in (tempered_metropolis only) ---
  /// Heat factor f_heat: the burn-in temperature is T_t = 10^{f_heat (1 - t / t_cool)} for
  /// t < t_cool, then 1. 0 switches tempering off.
  double heat = 10.0;
  /// Cooling step t_cool at which the temperature reaches 1; at most burn_in.
  int cool_steps = 100;
  /// At t_cool, move the chain to the best point seen so far (the start, usually the
  /// optimum, or anything better the hot phase found) before sampling at T = 1. Without it
  /// (the paper's sampler) the chain resumes wherever the T ≈ 10^10 random walk took it, and
  /// on narrow posteriors (bright galaxies) the remaining burn-in is too short to return:
  /// chain means then land 1-3 σ off. Burn-in states are discarded, so this does not bias
  /// the kept chain.
  bool restart_after_cooling = true;

  // --- adaptive Gaussian proposal (tempered_metropolis and parallel_tempering) ---
  /// Re-estimate the proposal covariance after every this many burn-in steps (≥ 2). With the
  /// defaults this happens 5 times, the last at the end of burn-in; the kept phase uses the
  /// final proposal unchanged (so it is a proper, non-adaptive Markov chain).
  int adapt_every = 100;
  /// Standard deviation of the initial diagonal Gaussian proposal, for every parameter
  /// (the paper's 0.01, in the parameters' own units).
  double initial_scale = 0.01;
  /// If not empty, per-parameter initial standard deviations (size = the target's
  /// dimension), used instead of initial_scale.
  Eigen::VectorXd initial_scales;
  /// If not empty (λ × λ, symmetric positive definite), the initial proposal covariance of
  /// tempered_metropolis, replacing the diagonal one: e.g. (2.4² / λ) times a Laplace
  /// estimate of the posterior covariance at the start, so that the chain steps along the
  /// posterior's correlations from the first step. initial_scale(s) still set the floors.
  /// If it is not positive definite the diagonal proposal is used and proposal_fallback set.
  Eigen::MatrixXd initial_covariance;
  /// With initial_covariance, each re-estimate is initial_covariance_weight × it plus
  /// (1 - initial_covariance_weight) × the chain's estimate: a few hundred correlated burn-in
  /// states underestimate the covariance of a 7N-dimensional group posterior, and the
  /// shrinking proposal then feeds on itself. 1 keeps the initial proposal throughout.
  double initial_covariance_weight = 0.5;
  /// The re-estimated covariance is multiplied by proposal_scale² / λ (Dunkley et al. 2005:
  /// the standard deviation by 2.4 / √λ), λ the number of parameters.
  double proposal_scale = 2.4;
  /// Floor on each parameter's proposal standard deviation, as a fraction of its initial
  /// one: its square is added to the diagonal of every re-estimated covariance, which keeps
  /// the matrix positive definite and stops a parameter whose chain barely moved from
  /// freezing. Negligible whenever the posterior is wider than 1e-6 of the initial scale.
  double min_scale_fraction = 1e-6;

  // --- affine_ensemble ---
  /// Number of walkers; 0 means 2λ + 2. Must exceed λ at run time (the stretch move keeps
  /// the walkers in the affine hull of their starting points); 2λ or more is advisable.
  int ensemble_walkers = 0;
  /// Stretch-move scale a > 1: z is drawn from g(z) ∝ 1/√z on [1/a, a] (Goodman & Weare).
  double ensemble_stretch = 2.0;

  // --- parallel_tempering ---
  /// Number of rungs of the temperature ladder, the first at T = 1 (1: a single adaptive,
  /// untempered chain).
  int pt_temperatures = 4;
  /// Geometric ladder T_k = pt_ladder_ratio^k, k = 0 … pt_temperatures - 1 (default 1, 2, 4, 8:
  /// a factor 2 gives good swap rates for the few-parameter posteriors of shear fits, and
  /// T = 8 flattens likelihood barriers of about 8 × the ones a T = 1 chain crosses).
  double pt_ladder_ratio = 2.0;
  /// Attempt swaps of neighbouring rungs after every this many sweeps (swaps cost no
  /// likelihood calls, so the default is every sweep).
  int pt_swap_interval = 1;

  // --- laplace_importance ---
  /// Importance draws from the Laplace proposal (each one likelihood call).
  int importance_draws = 200;
  /// Degrees of freedom of the Student-t proposal (heavier tails than the posterior keep the
  /// weights bounded); 0 means a Gaussian proposal.
  int importance_dof = 5;
  /// The draws are rejected (fallback to the MCMC) when the Pareto k̂ of their weights
  /// exceeds this (0.7: above it the importance estimate's error is unreliable).
  double importance_max_khat = 0.7;
  /// ... or when their effective sample size (Σw)² / Σw² is below this.
  double importance_min_ess = 50.0;
  /// When the draws fail their diagnostic, draw again, up to this many times, from a
  /// Student-t centred on the failed draws' weighted mean with covariance ½ (their weighted
  /// covariance + the Laplace one), before falling back to the MCMC (0: one stage only).
  /// Faint galaxies' posteriors are skewed in size and flux: their mean lies up to a few
  /// Laplace σ from the MAP and their r_e variance is up to a few times the Hessian's, which
  /// the Laplace proposal misses and one such step corrects.
  int importance_adapt_stages = 1;
  /// Finite-difference step of the Hessian (central differences of the gradient), as a
  /// fraction of each parameter's initial proposal scale (initial_scales or initial_scale).
  double importance_step_fraction = 0.2;

  /// Return the kept chain and its log-likelihoods in the ChainResult (the statistics are
  /// always computed). For laplace_importance the chain is `samples` draws resampled
  /// systematically by weight (so its rows are equally weighted).
  bool keep_chain = false;

  /// The schema of this struct: calls visit(name, member pointer, docstring) for every
  /// field, in declaration order. The Python bindings, serialisation (config_to_dict) and the
  /// completeness test (test_config_schema) all go through it, so a new field must be listed
  /// here as well.
  template <class Visitor>
  static void for_each_field(Visitor&& visit) {
    using C = SamplerConfig;
    visit("kind", &C::kind, "The algorithm: tempered_metropolis (the paper's), "
          "affine_ensemble, parallel_tempering or laplace_importance (Laplace proposal and "
          "importance weights, the tempered chain its fallback).");
    visit("burn_in", &C::burn_in, "Burn-in steps, discarded.");
    visit("samples", &C::samples, "Kept samples after burn-in, at temperature 1 (at least 2).");
    visit("heat", &C::heat, "Heat factor f_heat of the burn-in temperature "
          "T_t = 10^(f_heat (1 - t / t_cool)); 0 switches tempering off.");
    visit("cool_steps", &C::cool_steps,
          "Step t_cool at which the burn-in temperature reaches 1; at most burn_in.");
    visit("restart_after_cooling", &C::restart_after_cooling,
          "At t_cool, move the chain to the best point seen so far.");
    visit("adapt_every", &C::adapt_every,
          "Re-estimate the proposal covariance after every this many burn-in steps (>= 2).");
    visit("initial_scale", &C::initial_scale,
          "Standard deviation of the initial diagonal Gaussian proposal, every parameter.");
    visit("initial_scales", &C::initial_scales, "If not empty, per-parameter initial proposal "
          "standard deviations (one per parameter), used instead of initial_scale.");
    visit("initial_covariance", &C::initial_covariance, "If not empty, the initial proposal "
          "covariance (symmetric positive definite, one row per parameter).");
    visit("initial_covariance_weight", &C::initial_covariance_weight,
          "Weight of initial_covariance in each re-estimated proposal covariance; 1 keeps the "
          "initial proposal throughout.");
    visit("proposal_scale", &C::proposal_scale,
          "The re-estimated covariance is multiplied by proposal_scale^2 / (parameters).");
    visit("min_scale_fraction", &C::min_scale_fraction, "Floor on each parameter's proposal "
          "standard deviation, as a fraction of its initial one.");
    visit("ensemble_walkers", &C::ensemble_walkers,
          "affine_ensemble: number of walkers; 0 means 2 x parameters + 2.");
    visit("ensemble_stretch", &C::ensemble_stretch,
          "affine_ensemble: stretch-move scale a > 1.");
    visit("pt_temperatures", &C::pt_temperatures,
          "parallel_tempering: rungs of the temperature ladder, the first at T = 1.");
    visit("pt_ladder_ratio", &C::pt_ladder_ratio,
          "parallel_tempering: ratio of neighbouring temperatures of the geometric ladder.");
    visit("pt_swap_interval", &C::pt_swap_interval,
          "parallel_tempering: attempt swaps of neighbouring rungs every this many sweeps.");
    visit("importance_draws", &C::importance_draws,
          "laplace_importance: draws from the Laplace proposal (one likelihood call each).");
    visit("importance_dof", &C::importance_dof,
          "laplace_importance: Student-t degrees of freedom of the proposal; 0 is Gaussian.");
    visit("importance_max_khat", &C::importance_max_khat,
          "laplace_importance: fall back to the MCMC when the Pareto k-hat exceeds this.");
    visit("importance_min_ess", &C::importance_min_ess,
          "laplace_importance: fall back to the MCMC when the weights' ESS is below this.");
    visit("importance_adapt_stages", &C::importance_adapt_stages,
          "laplace_importance: redraws from the failed draws' weighted moments before the "
          "MCMC fallback (0: none).");
    visit("importance_step_fraction", &C::importance_step_fraction,
          "laplace_importance: Hessian difference step, fraction of the initial scales.");
    visit("keep_chain", &C::keep_chain,
          "Return the kept chain and its log-likelihoods (statistics are always computed).");
  }

  /// Throw InvalidArgument naming the first field that is out of range. (Sizes that depend
  /// on the target, such as initial_scales, are checked by run().)
  void validate() const;

  /// Burn-in temperature T_t at step t of the tempered_metropolis schedule; 1 for t ≥ cool_steps.
  double temperature(int step) const;
};

/// Bit flags of a ChainResult. Failure bits mean the statistics are unusable; warning bits
/// mean something unusual happened that the sampler recovered from.
namespace chain_flag {
// failures
/// The start point is outside the target's support; nothing was evaluated.
inline constexpr std::uint32_t start_outside_support = 1u << 0;
/// The start point has NaN or infinite coordinates; nothing was evaluated.
inline constexpr std::uint32_t start_not_finite = 1u << 1;
/// Every likelihood evaluation returned -inf (or NaN/+inf): there is no chain.
inline constexpr std::uint32_t no_finite_likelihood = 1u << 2;
/// All kept samples are identical: the chain never moved in the kept phase.
inline constexpr std::uint32_t stuck = 1u << 3;
// warnings
/// The likelihood at the start point was -inf (or NaN/+inf); the chain moved away.
inline constexpr std::uint32_t start_likelihood_invalid = 1u << 8;
/// The target returned NaN or +inf at least once (treated as -inf, i.e. rejected).
inline constexpr std::uint32_t likelihood_not_finite = 1u << 9;
/// A proposal re-estimate fell back to shrinking the previous proposal (too few accepted
/// moves in the block, or a covariance that was not positive definite).
inline constexpr std::uint32_t proposal_fallback = 1u << 10;
/// Some ensemble walkers could not be started at a valid point near the start and were
/// placed at the start itself.
inline constexpr std::uint32_t walker_start_fallback = 1u << 11;
/// laplace_importance: the Laplace covariance or the importance weights failed, and the
/// result is that of tempered_metropolis (informational: the statistics are usable).
inline constexpr std::uint32_t importance_fallback = 1u << 12;

inline constexpr std::uint32_t failure_mask =
    start_outside_support | start_not_finite | no_finite_likelihood | stuck;
}  // namespace chain_flag

/// Names of the set bits, comma-separated ("" for none), e.g. "stuck,proposal_fallback".
std::string describe_chain_flags(std::uint32_t flags);

/// What a run returns. Statistics are over the kept samples. After a failure that left no
/// chain (start_outside_support, start_not_finite, no_finite_likelihood) mean, covariance,
/// autocorrelation_time and effective_sample_size are NaN — and flagged.
struct ChainResult {
  SamplerKind kind = SamplerKind::tempered_metropolis;
  /// chain_flag bits.
  std::uint32_t flags = 0;
  /// No failure bit set.
  bool ok() const { return (flags & chain_flag::failure_mask) == 0; }

  /// Kept samples (samples × λ) and their log-likelihoods; empty unless config.keep_chain.
  Eigen::MatrixXd chain;
  Eigen::VectorXd chain_log_likelihood;

  /// Chain mean (the paper's point estimate) and unbiased covariance (the paper's C_ij).
  Eigen::VectorXd mean;
  Eigen::MatrixXd covariance;
  /// Per-parameter integrated autocorrelation time (Geyer truncation; for the ensemble in
  /// sweeps of one walker) and effective sample size, samples / τ.
  Eigen::VectorXd autocorrelation_time;
  Eigen::VectorXd effective_sample_size;

  /// Accepted fraction of the proposals made in the kept phase, and in the whole run
  /// (burn-in + kept). For parallel tempering, of the T = 1 chain's own moves (not swaps).
  double acceptance_rate = 0.0;
  double overall_acceptance_rate = 0.0;
  /// Parallel tempering only: accepted fraction of the attempted swaps (0 otherwise).
  double swap_acceptance_rate = 0.0;

  /// The highest-likelihood point among all evaluated ones (start, every proposal inside
  /// the support, ensemble starting points, all rungs): the MAP estimate, as the prior is
  /// flat. best_log_likelihood is -inf if no evaluation gave a finite value.
  Eigen::VectorXd best_point;
  double best_log_likelihood = 0.0;

  /// Number of calls to log_likelihood (outside-support proposals are not evaluated).
  std::int64_t likelihood_calls = 0;
  /// How many of them returned -inf, NaN or +inf.
  std::int64_t invalid_likelihood_calls = 0;

  /// The frozen proposal covariance of the kept phase (for parallel tempering the T = 1
  /// rung's); empty for the ensemble. For laplace_importance the Laplace covariance.
  Eigen::MatrixXd proposal_covariance;

  /// laplace_importance only (NaN otherwise, and after a fallback the values of the
  /// rejected draws): Pareto k̂ of the importance weights and their ESS (Σw)² / Σw².
  double importance_khat = std::numeric_limits<double>::quiet_NaN();
  double importance_ess = std::numeric_limits<double>::quiet_NaN();
  /// laplace_importance only: stages of draws made (0 when the Laplace covariance failed;
  /// 1 + importance_adapt_stages at most).
  int importance_stages = 0;
  /// Value-and-gradient calls (laplace_importance's Hessian), not counted in likelihood_calls.
  std::int64_t gradient_calls = 0;
};

/// Configure once, then run() per object. Immutable, so one sampler can be shared between
/// threads; each run() allocates its buffers once at the start and nothing in its loop.
///
/// tempered_metropolis (the paper's sampler):
///  - burn_in steps at temperature T_t (config.temperature), ln A = (ln L' - ln L) / T_t,
///    then `samples` steps at T = 1 with the proposal frozen; every state after a step
///    (repeated when a proposal is rejected) is a kept sample.
///  - The proposal is Gaussian, x' = x + L z with z ~ N(0, I) and L L^T its covariance. It
///    starts diagonal (initial_scale(s)²). After every adapt_every burn-in steps it is
///    re-estimated from the chain's states: all those drawn at T = 1 so far (from step
///    cool_steps on), or the last adapt_every states while fewer than that exist (so the
///    first re-estimate, at the end of cooling, uses the hot block: nothing else exists).
///    States drawn while hot describe the tempered distribution, not the posterior, so they
///    are left out as soon as possible; pooling all T = 1 states rather than only the last
///    block matters because consecutive states are strongly correlated: on a correlated
///    5-D Gaussian it raised the worst effective sample size of long runs several-fold.
///    The new covariance is (proposal_scale² / λ) C + diag((min_scale_fraction × initial
///    scale)²), factorised by Cholesky (Eigen::LLT). If the states used had fewer than λ + 1
///    accepted moves among them (the covariance would be singular, and the step was
///    evidently too long) or the factorisation fails, the previous covariance is divided by
///    4 (the step halved) instead, and chain_flag::proposal_fallback is set.
///  - The adaptation needs the posterior's widths to be within a factor of a few of the
///    initial scale to settle in the paper's 500 steps (each re-estimate widens a
///    direction only a few-fold); give initial_scales or a longer burn_in otherwise.
///  - Each step draws λ normals and one uniform, whatever happens (so targets that share a
///    support see the same random numbers).
///
/// affine_ensemble: walker 0 starts at `start`, the others at start + initial_scale ⊙ N(0, I)
/// (redrawn up to 100 times until inside the support with a finite likelihood, else placed
/// at start and flagged). Each sweep updates the walkers in turn with the serial stretch
/// move against a uniformly chosen other walker, ln A = (λ - 1) ln z + ln L' - ln L. No
/// tempering, no adaptation (the move is affine invariant). burn_in sweeps are discarded;
/// then ceil(samples / W) sweeps are run and the walkers' states are kept sweep by sweep
/// (row = sweep × W + walker), truncated to `samples` rows. The autocorrelation time is that
/// of one walker (stride W in chain_statistics), so ESS = samples / τ counts every walker.
///
/// laplace_importance: see SamplerKind. mean and covariance are the weighted (Pareto-smoothed)
/// moments of the last stage's draws; effective_sample_size is importance_ess for every parameter,
/// autocorrelation_time is draws / ESS, acceptance_rate is ESS / draws.
///
/// parallel_tempering: pt_temperatures adaptive Metropolis chains at the fixed ladder T_k, all
/// starting at `start`, with initial proposals initial_scale(s) × √T_k. Each re-estimates its
/// own proposal as above from all its burn-in states so far (there is no cooling to wait
/// for), including states it received by swaps.
/// Every sweep moves each rung once; every pt_swap_interval sweeps neighbouring rungs are
/// offered a swap of states, from the hottest pair down, with
/// ln A = (1/T_k - 1/T_{k+1}) (ln L_{k+1} - ln L_k). The kept samples are the T = 1 rung's
/// states after each of the `samples` kept sweeps.
class TemperedSampler {
 public:
  /// Throws InvalidArgument if `config` does not validate.
  explicit TemperedSampler(const SamplerConfig& config = SamplerConfig{});

  const SamplerConfig& config() const { return config_; }

  /// Sample `target` from `start` (typically the optimiser's best point), drawing from `rng`.
  /// Per-object failures are reported in ChainResult::flags, never thrown. Throws
  /// InvalidArgument for a target with dimension < 1 ("target"), a start of the wrong size
  /// ("start"), initial_scales of the wrong size ("initial_scales") and too few ensemble
  /// walkers ("ensemble_walkers").
  ChainResult run(LogTarget& target, const Eigen::VectorXd& start, Rng& rng) const;

 private:
  SamplerConfig config_;
};

}  // namespace lensmc
