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

  /// Throw InvalidArgument naming the first field out of range.
  void validate() const;
};

/// Measure every object of the group described by `likelihood`. `ids` gives one id per
/// object. Per-object problems become flags; only bad arguments throw (InvalidArgument).
std::vector<ObjectMeasurement> measure_group(const Likelihood& likelihood,
                                             const std::vector<std::uint64_t>& ids,
                                             const MeasureConfig& config);

}  // namespace lensmc
