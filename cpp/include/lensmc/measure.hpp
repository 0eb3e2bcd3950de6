#pragma once
/// @file measure.hpp
/// Measure one object group: pre-optimisation, MCMC sampling and the per-object estimates and
/// diagnostics. This is the entry point a processing element calls per group. The result
/// (ObjectMeasurement) and its field table are in measurement_record.hpp, the flags in
/// flags.hpp.

#include <Eigen/Core>

#include <cstdint>
#include <vector>

#include "lensmc/flags.hpp"
#include "lensmc/likelihood.hpp"
#include "lensmc/measurement_record.hpp"
#include "lensmc/optimiser.hpp"
#include "lensmc/tempered_sampler.hpp"

namespace lensmc {

/// Everything that controls a measurement; defaults from the paper.
struct MeasureConfig {
  Prior prior;
  OptimiserConfig optimiser;
  SamplerConfig sampler;
  /// Skip the MCMC: report the optimum (MAP) as the estimate.
  bool map_only = false;
  /// Starting point of the pre-optimisation: a circular galaxy of this size at the nominal
  /// position (arcsec).
  double initial_re = 0.3;
  /// σ_ε of the shear weight w = 1 / (C_ε + σ_ε²).
  double shape_noise = 0.3;
  /// Star/galaxy separation: the weight is 0 unless the circularised size
  /// r_circ = r_e sqrt((1 - |e|) / (1 + |e|)) = sqrt(a b) exceeds this (arcsec). Unlike the
  /// semi-major r_e, sqrt(a b) is unchanged by a shear to first order in g (a shear keeps
  /// the area π a b up to O(g²)), so the cut does not select by shear.
  double star_size_cut = 0.15;
  /// e_max of the KiDS (lensfit) weight variant.
  double kids_e_max = 0.804;
  /// F-test significance: kFlagBadFit when the p-value is below it.
  double ftest_alpha = 0.01;
  /// kFlagLowAcceptance below this kept-phase acceptance rate.
  double min_acceptance = 0.05;
  /// kFlagMaskedCore (weight 0) when the fraction of the fitted model's flux, or of its
  /// e1/e2 Fisher information, on usable pixels is below this (COVERAGE_FLUX, COVERAGE_SHAPE).
  double min_coverage = 0.8;
  /// kFlagFluxExtrapolated (weight 0) when the model flux exceeds this multiple of its part on
  /// usable pixels: most of the flux is inferred where there are no data.
  double max_flux_extrapolation = 2.0;
  /// kFlagNoiseMismatch (weight 0) when χ²/dof of the group model and of the background are
  /// both above this, or both below its inverse: the weights do not describe the noise (e.g.
  /// an rms map given as a weight map). Correct noise gives both ≈ 1.
  double max_noise_ratio = 2.0;
  /// kFlagLowSnr (weight 0) below this model SNR. Fitting pure noise gives 2 ln L gains of a
  /// χ² with about as many degrees of freedom as parameters (SNR ≲ 4); 5 keeps them out.
  double min_snr = 5.0;
  /// Look for the bulge-only mode that mimics a disc 11x smaller and prefer the disc (single
  /// objects and each member of a group, with the default n_b = 1 bulge).
  bool resolve_bulge_mode = true;
  /// Keep the MCMC chain in the result.
  bool keep_chain = false;
  /// Run seed; each group's random stream comes from (seed, first object id).
  std::uint64_t seed = 0;

  /// The schema of this struct: calls visit(name, member pointer, docstring) for every
  /// field, in declaration order. The Python bindings, serialisation (config_to_dict) and the
  /// completeness test (test_config_schema) all go through it, so a new field must be listed
  /// here as well.
  template <class Visitor>
  static void for_each_field(Visitor&& visit) {
    using C = MeasureConfig;
    visit("prior", &C::prior, "The flat prior's bounds (a Prior).");
    visit("optimiser", &C::optimiser, "The pre-optimisation settings (an OptimiserConfig).");
    visit("sampler", &C::sampler, "The MCMC settings (a SamplerConfig).");
    visit("map_only", &C::map_only, "Skip the MCMC: report the optimum (MAP) as the estimate, "
          "with its Laplace covariance.");
    visit("initial_re", &C::initial_re, "Start of the pre-optimisation: a circular galaxy of "
          "this r_e (arcsec) at the nominal position.");
    visit("shape_noise", &C::shape_noise, "sigma_e of the shear weight 1 / (C_e + sigma_e^2).");
    visit("star_size_cut", &C::star_size_cut,
          "Star/galaxy separation: the weight is 0 unless the circularised size "
          "r_e sqrt((1 - |e|) / (1 + |e|)) exceeds this (arcsec); shear-invariant to first "
          "order, so the cut does not select by shear.");
    visit("kids_e_max", &C::kids_e_max, "e_max of the KiDS (lensfit) weight variant.");
    visit("ftest_alpha", &C::ftest_alpha,
          "F-test significance: BAD_FIT when the p-value is below it.");
    visit("min_acceptance", &C::min_acceptance,
          "LOW_ACCEPTANCE below this kept-phase acceptance rate.");
    visit("min_coverage", &C::min_coverage, "MASKED_CORE (weight 0) when the fraction of the "
          "model's flux or e1/e2 Fisher information on usable pixels is below this.");
    visit("max_flux_extrapolation", &C::max_flux_extrapolation, "FLUX_EXTRAPOLATED (weight 0) "
          "when the model flux exceeds this multiple of its part on usable pixels.");
    visit("max_noise_ratio", &C::max_noise_ratio, "NOISE_MISMATCH (weight 0) when chi^2/dof "
          "of the model and of the background are both above this, or both below 1/this.");
    visit("min_snr", &C::min_snr, "LOW_SNR (weight 0) below this model SNR.");
    visit("resolve_bulge_mode", &C::resolve_bulge_mode, "Look for the bulge-only mode that "
          "mimics a smaller disc and prefer the disc (single objects and group members, n_b = 1 "
          "bulge).");
    visit("keep_chain", &C::keep_chain, "Keep the MCMC chain in the result.");
    visit("seed", &C::seed, "Run seed; each group's random stream comes from (seed, first "
          "object id).");
  }

  /// Throw InvalidArgument naming the first field out of range.
  void validate() const;
};

/// Measure every object of the group described by `likelihood`. `ids` gives one id per
/// object. Per-object problems become flags; only bad arguments throw (InvalidArgument).
std::vector<ObjectMeasurement> measure_group(const Likelihood& likelihood,
                                             const std::vector<std::uint64_t>& ids,
                                             const MeasureConfig& config);

}  // namespace lensmc
