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
  /// Star/galaxy separation: the weight is 0 unless r_e exceeds this (arcsec).
  double star_size_cut = 0.15;
  /// e_max of the KiDS (lensfit) weight variant.
  double kids_e_max = 0.804;
  /// F-test significance: kFlagBadFit when the p-value is below it.
  double ftest_alpha = 0.01;
  /// kFlagLowAcceptance below this kept-phase acceptance rate.
  double min_acceptance = 0.05;
  /// Look for the bulge-only mode that mimics a disc 11x smaller and prefer the disc (single
  /// objects with the default n_b = 1 bulge).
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
          "Star/galaxy separation: the weight is 0 unless r_e exceeds this (arcsec).");
    visit("kids_e_max", &C::kids_e_max, "e_max of the KiDS (lensfit) weight variant.");
    visit("ftest_alpha", &C::ftest_alpha,
          "F-test significance: BAD_FIT when the p-value is below it.");
    visit("min_acceptance", &C::min_acceptance,
          "LOW_ACCEPTANCE below this kept-phase acceptance rate.");
    visit("resolve_bulge_mode", &C::resolve_bulge_mode, "Look for the bulge-only mode that "
          "mimics a smaller disc and prefer the disc (single objects, n_b = 1 bulge).");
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
