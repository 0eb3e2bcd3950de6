#pragma once
// Internal: the stages of measure_group, each a function of explicit inputs so that it can be
// run and tested on its own:
//   start_point   circular galaxies of the nominal size at the nominal positions, and the box;
//   pre_optimise  the two-stage maximisation, then swap_bulge_mode;
//   sample        MCMC from the optimum, or the MAP with its Laplace covariance;
//   summarise     fluxes, SNR, goodness of fit, weights and flags per object.
// FitLayout hides the difference between one object (fluxes marginalised, 5 parameters) and
// a group (fluxes sampled, 7 parameters per object), so the stages do not branch on it.

#include <Eigen/Core>

#include <vector>

#include "fit_numerics.hpp"
#include "lensmc/likelihood.hpp"
#include "lensmc/measure.hpp"
#include "lensmc/rng.hpp"
#include "measure_targets.hpp"

namespace lensmc::detail {

/// One object's fitted fluxes and model SNR at the estimate, and its fluxes at the MAP.
struct ObjectFit {
  GalaxyParams params, map_params;
  double flux_disc = 0, flux_bulge = 0, map_flux_disc = 0, map_flux_bulge = 0;
  double snr = 0;
};

/// The parameter layout and posterior of a group: one object with its fluxes marginalised
/// (stride param::marginal_stride) or several with free fluxes (param::joint_stride).
class FitLayout {
 public:
  FitLayout(const Likelihood& likelihood, LikelihoodWorkspace& workspace);

  const Likelihood& likelihood() const { return likelihood_; }
  LikelihoodWorkspace& workspace() const { return workspace_; }
  int objects() const { return likelihood_.objects(); }
  int stride() const { return stride_; }
  /// Length of the parameter vector.
  int size() const { return objects() * stride_; }
  /// True when the fluxes are parameters (groups); false when marginalised (one object).
  bool samples_fluxes() const { return stride_ == param::joint_stride; }
  /// The posterior over the parameter vector.
  LogTarget& target();
  /// Likelihood calls made through target() so far: value-only, and value-and-gradient.
  long calls() const { return marginal_.calls + joint_.calls; }
  long gradient_calls() const { return marginal_.gradient_calls + joint_.gradient_calls; }

  /// Box bounds and initial steps; `flux_scale` (one per object) sets the flux steps.
  ParameterBox box(const Eigen::VectorXd& flux_scale) const;
  /// Start the fluxes of object k in `x` (no-op unless samples_fluxes()) from its own linear
  /// fit at `shape`, and set its flux scale: the fitted flux, or its 1σ error if larger.
  void start_fluxes(int k, const GalaxyParams& shape, Eigen::VectorXd& x,
                    Eigen::VectorXd& flux_scale) const;
  /// Mask of the parameters the first pre-optimisation stage frees: each object's offsets
  /// and fluxes (only used when samples_fluxes()).
  std::vector<bool> offsets_and_fluxes() const;
  /// Fluxes and SNR of object k at `estimate`, and its fluxes at `map_point`.
  ObjectFit object_fit(const Eigen::VectorXd& estimate, const Eigen::VectorXd& map_point,
                       int k) const;

 private:
  const Likelihood& likelihood_;
  LikelihoodWorkspace& workspace_;
  int stride_;
  MarginalTarget marginal_;
  JointTarget joint_;
};

/// The start of the pre-optimisation and the box it searches.
struct StartPoint {
  Eigen::VectorXd x;
  ParameterBox box;
};

/// Stage 1: every object circular (e = 0) with r_e = config.initial_re at its nominal
/// position (Δu = Δv = 0); for groups each object's fluxes from its own linear fit there.
StartPoint start_point(const FitLayout& layout, const MeasureConfig& config);

/// Outcome of the pre-optimisation.
struct PreOptimum {
  OptimiserResult best;
  /// The bulge-dominated optimum was replaced by the equivalent disc (kFlagBulgeModeSwapped).
  bool swapped = false;
  /// A gradient optimiser run fell back to the derivative-free path (kFlagGradientFallback).
  bool gradient_fallback = false;
};

/// Stage 2: maximise the posterior from the start. Groups first free only offsets and fluxes,
/// then everything (Sect. 2.2); evaluation caps scale with the number of objects. Then
/// swap_bulge_mode. Optimiser seeds: `seed`, seed + 1 and (bulge swap) seed + 2.
PreOptimum pre_optimise(FitLayout& layout, const StartPoint& start, const MeasureConfig& config,
                        unsigned long seed);

/// Part of stage 2 (n_b = 1 bulge, config.resolve_bulge_mode; groups go to
/// swap_member_bulge_modes): a pure bulge of size r_e looks nearly like a pure disc of
/// r_e × (r_h/r_e)/a_b. When `best` is
/// bulge-dominated, optimise from that disc too and keep it unless the data clearly (by more
/// than 1 in ln L) prefer the bulge. Returns true and replaces `best` when it swapped.
bool swap_bulge_mode(FitLayout& layout, const ParameterBox& box, const OptimiserConfig& optimiser,
                     const MeasureConfig& config, unsigned long seed, OptimiserResult& best);

/// The group version of swap_bulge_mode (fluxes sampled): each member whose fitted bulge
/// flux exceeds its disc flux is mirrored to the disc of the same light (r_e scaled, fluxes
/// exchanged) and the whole group optimised again from there; kept unless the data prefer
/// the bulge by more than 1 in ln L. A group fit has no flux marginalisation to fall back
/// on, so a member left in the bulge mode also distorts its neighbours: a bright member
/// fitted as a compact bulge leaves its wings to a faint neighbour. Members are visited in
/// order; optimiser seeds seed + k. Returns true when any member was swapped.
bool swap_member_bulge_modes(FitLayout& layout, const ParameterBox& box,
                             const OptimiserConfig& optimiser, unsigned long seed,
                             OptimiserResult& best);

/// Outcome of the sampling stage.
struct Sampling {
  Eigen::VectorXd estimate;     ///< chain mean, or the MAP
  Eigen::VectorXd map_point;    ///< the best point seen
  Eigen::MatrixXd covariance;   ///< empty when unavailable
  ChainResult chain;            ///< default (empty) in MAP mode
};

/// Stage 3: MCMC from the optimum `best` (config.map_only false), its proposal started from
/// the Laplace covariance there; or the MAP with its Laplace covariance. Draws from `rng`.
Sampling sample(FitLayout& layout, const OptimiserResult& best, const ParameterBox& box,
                const MeasureConfig& config, Rng& rng);

/// The sampler settings for a chain from `best`: config.sampler with config.keep_chain and,
/// unless initial scales are given, the initial proposal from the Laplace covariance (or,
/// failing that, curvature widths), capped at the box's steps.
SamplerConfig proposal_from_optimum(LogTarget& target, const OptimiserResult& best,
                                    const ParameterBox& box, const MeasureConfig& config);

/// χ² of the group model, the background χ² and the F-test, shared by the group's objects.
struct GoodnessOfFit {
  double chi2 = NAN, chi2_background = NAN, pvalue = NAN;
  long dof = 0, dof_background = 0;
  bool no_background = false;
};

/// χ² of the model of all objects (`fits`' estimate parameters and fluxes) against the data,
/// and the F-test of it against the pixels where the model is below 1% of the noise.
GoodnessOfFit goodness_of_fit(const Likelihood& likelihood, const std::vector<ObjectFit>& fits,
                              LikelihoodWorkspace& ws);

/// Coverage of one object's fitted model by the usable pixels (weight > 0).
struct Coverage {
  double flux = NAN;   ///< fraction of the model flux on usable pixels, all exposures
  double shape = NAN;  ///< fraction of the e1/e2 Fisher information (trace) they carry
  Eigen::VectorXd per_exposure;  ///< `flux` per exposure (NaN where the model is empty)
};

/// Coverage of object k of `fits` (at its estimate parameters and bulge fraction): the model
/// of k alone, its flux on usable pixels over its flux on the whole stamps, and the trace of
/// its e1/e2 Fisher information from usable pixels over that with every pixel usable, a
/// masked pixel at its exposure's mean positive weight.
Coverage coverage(const Likelihood& likelihood, const std::vector<ObjectFit>& fits, int k,
                  LikelihoodWorkspace& ws);

/// Everything summarise_object needs, gathered by summarise.
struct SummaryInputs {
  int stride = param::marginal_stride;
  Sampling sampling;
  std::vector<ObjectFit> fits;  ///< one per object
  GoodnessOfFit fit;
  std::vector<Coverage> coverage;  ///< one per object (empty: not computed)
  bool swapped = false;
  bool map_only = false;
  long optimiser_calls = 0, likelihood_calls = 0;
};

/// Stage 4 for object k: estimates, MAP, covariance, weights, diagnostics and flags into `r`
/// (whose id and flags are kept).
void summarise_object(const SummaryInputs& in, int k, const Prior& prior,
                      const MeasureConfig& config, ObjectMeasurement& r);

/// Stage 4: object fits and goodness of fit at the sampling's estimate, then
/// summarise_object for every object of `results`.
void summarise(FitLayout& layout, Sampling sampling, const PreOptimum& pre,
               long optimiser_calls, const MeasureConfig& config,
               std::vector<ObjectMeasurement>& results);

/// The circularised size sqrt(a b) = re sqrt((1 - |e|)/(1 + |e|)) of a model with semi-major
/// scale `re` and ellipticity (e1, e2); NaN for |e| ≥ 1.
double circularised_size(double re, double e1, double e2);

/// Flags from the data's support of object `r` (filled: snr, coverage, goodness of fit):
/// kFlagMaskedCore, kFlagFluxExtrapolated, kFlagNoiseMismatch, kFlagLowSnr.
void support_flags(ObjectMeasurement& r, const MeasureConfig& config);

/// The flags that leave an object without shear weight (its estimates are kept).
inline constexpr std::uint32_t kWeightlessFlags =
    kFlagMaskedCore | kFlagFluxExtrapolated | kFlagNoiseMismatch | kFlagLowSnr;

/// The shear weight and its KiDS (lensfit) variant from the ellipticity variance r.e_var:
/// 0 for stars (r.re_circular ≤ config.star_size_cut) and for kWeightlessFlags.
void shear_weights(ObjectMeasurement& r, const MeasureConfig& config);

}  // namespace lensmc::detail
