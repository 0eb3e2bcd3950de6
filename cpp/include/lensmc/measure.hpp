#pragma once
/// @file measure.hpp
/// Measure one object group: pre-optimisation, MCMC sampling and the per-object estimates and
/// diagnostics. This is the entry point a processing element calls per group.

#include <Eigen/Core>

#include <cstdint>
#include <vector>

#include "lensmc/likelihood.hpp"
#include "lensmc/optimiser.hpp"
#include "lensmc/tempered_sampler.hpp"

namespace lensmc {

/// Bit flags of a measurement (FIT_FLAGS). Their meanings are versioned by kFlagsVersion.
enum MeasurementFlag : std::uint32_t {
  kFlagNoData = 1u << 0,           ///< no pixel with positive weight: nothing measured
  kFlagOptimiserFailed = 1u << 1,  ///< pre-optimisation found no finite likelihood
  kFlagSamplerFailed = 1u << 2,    ///< the MCMC reported a failure (see sampler status)
  kFlagLowAcceptance = 1u << 3,    ///< kept-phase acceptance below min_acceptance
  kFlagBadFit = 1u << 4,           ///< F-test: residual χ² inconsistent with the background
  kFlagNoBackground = 1u << 5,     ///< too few background pixels for the F-test
  kFlagAtPriorBound = 1u << 6,     ///< the estimate sits on a prior bound
  kFlagBulgeModeSwapped = 1u << 7, ///< information: the degenerate bulge-only fit was replaced
  kFlagNonFinite = 1u << 8,        ///< a non-finite estimate was replaced by NaN
  kFlagNoCovariance = 1u << 9,     ///< no ellipticity covariance (MAP mode: Laplace failed)
};
/// Version of the flag definitions above.
inline constexpr int kFlagsVersion = 1;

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

/// Per-object result of measure_group. Sizes and offsets in arcsec, fluxes in data units.
struct ObjectMeasurement {
  std::uint64_t id = 0;
  double e1 = NAN, e2 = NAN;            ///< posterior mean (MAP in map_only mode)
  double re = NAN, du = NAN, dv = NAN;  ///< posterior means
  double flux_disc = NAN, flux_bulge = NAN, flux = NAN, bulge_fraction = NAN;
  Eigen::Matrix2d e_covariance = Eigen::Matrix2d::Constant(NAN);  ///< of (e1, e2)
  double e_var = NAN;                   ///< C_ε = (C11 + C22) / 2
  double weight = 0.0;                  ///< 1/(C_ε + σ_ε²) × H(r_e - star_size_cut)
  double weight_kids = 0.0;             ///< lensfit-style weight variant
  double snr = NAN;                     ///< sqrt(φᵀ F φ) of the fitted model
  double chi2 = NAN;                    ///< χ² of the group model at the estimate
  long dof = 0;                         ///< unmasked pixels - free parameters
  double chi2_background = NAN;         ///< Σ w d² on background pixels
  long dof_background = 0;
  double ftest_pvalue = NAN;            ///< P(F > (χ²/ν)/(χ²_bkg/ν_bkg))
  double acceptance = NAN;              ///< kept-phase acceptance rate
  Eigen::VectorXd autocorrelation_time; ///< per sampled parameter of this object
  Eigen::VectorXd effective_samples;
  /// MAP estimate: e1, e2, re, du, dv, flux_disc, flux_bulge.
  double map[7] = {NAN, NAN, NAN, NAN, NAN, NAN, NAN};
  long likelihood_calls = 0;            ///< for the whole group (optimiser + sampler)
  long optimiser_calls = 0;
  std::uint32_t flags = 0;
  Eigen::MatrixXd chain;                ///< kept samples of this object's parameters
};

/// Measure every object of the group described by `likelihood`. `ids` gives one id per
/// object. Per-object problems become flags; only bad arguments throw (InvalidArgument).
std::vector<ObjectMeasurement> measure_group(const Likelihood& likelihood,
                                             const std::vector<std::uint64_t>& ids,
                                             const MeasureConfig& config);

}  // namespace lensmc
