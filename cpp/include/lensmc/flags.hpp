#pragma once
/// @file flags.hpp
/// The bit flags of a measured object (the catalogue's FIT_FLAGS), engine and pipeline alike,
/// declared once: the enumerators for code, and kFlagTable (name, bit, owner, description)
/// for everything that lists or documents them (the Python module, the catalogue's FLAGS
/// header card, examples, tests).
///
/// The engine (measure_group) owns bits 0-15; a pipeline around it (the Python catalogue
/// pipeline) owns bits 16 and up. Each half has its own version number, raised whenever a
/// meaning changes, so a catalogue says which definitions its flags follow.

#include <cstdint>

namespace lensmc {

/// Flags set by measure_group (bits 0-15). Meanings versioned by kFlagsVersion.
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
  kFlagMaskedCore = 1u << 10,      ///< coverage below MeasureConfig::min_coverage: weight 0
  kFlagFluxExtrapolated = 1u << 11,  ///< model flux > max_flux_extrapolation × its usable part
  kFlagNoiseMismatch = 1u << 12,   ///< χ²/dof of object and background both off by noise_ratio
  kFlagLowSnr = 1u << 13,          ///< SNR below MeasureConfig::min_snr: no significant source
  kFlagGradientFallback = 1u << 14,   ///< information: the gradient optimiser fell back
  kFlagImportanceFallback = 1u << 15, ///< information: importance weights failed, MCMC ran
};

/// Flags set by the catalogue pipeline around the engine (bits 16 and up). Meanings
/// versioned by kPipelineFlagsVersion.
enum PipelineFlag : std::uint32_t {
  kFlagOffImage = 1u << 16,  ///< no exposure covers the object's own position (or not finite)
  kFlagGroupTooLarge = 1u << 17,      ///< group above max_group_size: measured alone, masked
  kFlagMeasurementError = 1u << 18,   ///< the engine raised an error; see the log
  kFlagPartialCoverage = 1u << 19,    ///< some exposures had no usable stamp
  kFlagNoFlux = 1u << 20,             ///< fitted flux <= 0: MAGNITUDE is NaN
  kFlagPSFInvalid = 1u << 21,         ///< the PSF model is invalid at the position: not measured
  kFlagMetacalFailed = 1u << 22,      ///< no metacal response: PSF not stably deconvolvable
  kFlagSelfcalFailed = 1u << 23,      ///< no self-calibration: model unusable or bias unreliable
};

/// Version of the engine's flag definitions (MeasurementFlag). 2: MASKED_CORE,
/// FLUX_EXTRAPOLATED, NOISE_MISMATCH, LOW_SNR. 3: GRADIENT_FALLBACK, IMPORTANCE_FALLBACK.
inline constexpr int kFlagsVersion = 3;
/// Version of the pipeline's flag definitions (PipelineFlag).
/// 3: PSF_INVALID. 4: OFF_IMAGE is decided per object, not by its group's centre.
/// 5: METACAL_FAILED. 6: SELFCAL_FAILED (`--calibrate self`).
inline constexpr int kPipelineFlagsVersion = 6;
/// The lowest bit a pipeline may use; the engine's flags are all below it.
inline constexpr std::uint32_t kFirstPipelineFlag = 1u << 16;

/// Who sets a flag.
enum class FlagOwner { engine, pipeline };

/// One flag: its name in catalogues and in Python (upper case), its bit, who sets it and
/// what it means (ASCII, one line).
struct FlagSpec {
  const char* name;
  std::uint32_t bit;
  FlagOwner owner;
  const char* description;
};

/// Every flag, engine flags first, each half in bit order. This order is the order of the
/// catalogue's FLAGS header card.
inline constexpr FlagSpec kFlagTable[] = {
    {"NO_DATA", kFlagNoData, FlagOwner::engine,
     "no pixel with positive weight: nothing measured"},
    {"OPTIMISER_FAILED", kFlagOptimiserFailed, FlagOwner::engine,
     "pre-optimisation found no finite likelihood"},
    {"SAMPLER_FAILED", kFlagSamplerFailed, FlagOwner::engine,
     "the MCMC reported a failure"},
    {"LOW_ACCEPTANCE", kFlagLowAcceptance, FlagOwner::engine,
     "kept-phase acceptance rate below min_acceptance"},
    {"BAD_FIT", kFlagBadFit, FlagOwner::engine,
     "F-test: residual chi^2 inconsistent with the background"},
    {"NO_BACKGROUND", kFlagNoBackground, FlagOwner::engine,
     "too few background pixels for the F-test"},
    {"AT_PRIOR_BOUND", kFlagAtPriorBound, FlagOwner::engine,
     "the estimate sits on a prior bound"},
    {"BULGE_MODE_SWAPPED", kFlagBulgeModeSwapped, FlagOwner::engine,
     "information: the degenerate bulge-only fit was replaced by the disc"},
    {"NON_FINITE", kFlagNonFinite, FlagOwner::engine,
     "a non-finite estimate was replaced by NaN"},
    {"NO_COVARIANCE", kFlagNoCovariance, FlagOwner::engine,
     "no ellipticity covariance (MAP mode: the Laplace approximation failed)"},
    {"MASKED_CORE", kFlagMaskedCore, FlagOwner::engine,
     "COVERAGE_FLUX or COVERAGE_SHAPE below min_coverage: estimates kept, SHEAR_WEIGHT 0"},
    {"FLUX_EXTRAPOLATED", kFlagFluxExtrapolated, FlagOwner::engine,
     "model flux above max_flux_extrapolation x its part on usable pixels: SHEAR_WEIGHT 0"},
    {"NOISE_MISMATCH", kFlagNoiseMismatch, FlagOwner::engine,
     "chi^2/dof of object and background both beyond max_noise_ratio (or 1/it): weight 0"},
    {"LOW_SNR", kFlagLowSnr, FlagOwner::engine,
     "SNR below min_snr: no significant source, SHEAR_WEIGHT 0"},
    {"GRADIENT_FALLBACK", kFlagGradientFallback, FlagOwner::engine,
     "information: a value or gradient was not finite, the derivative-free optimiser ran"},
    {"IMPORTANCE_FALLBACK", kFlagImportanceFallback, FlagOwner::engine,
     "information: the importance weights failed their diagnostic, the tempered MCMC ran"},
    {"OFF_IMAGE", kFlagOffImage, FlagOwner::pipeline,
     "no exposure covers the object's own position (or it is not finite)"},
    {"GROUP_TOO_LARGE", kFlagGroupTooLarge, FlagOwner::pipeline,
     "the group exceeded max_group_size: measured alone, neighbours masked"},
    {"MEASUREMENT_ERROR", kFlagMeasurementError, FlagOwner::pipeline,
     "the engine raised an error; see the log"},
    {"PARTIAL_COVERAGE", kFlagPartialCoverage, FlagOwner::pipeline,
     "some exposures had no usable stamp"},
    {"NO_FLUX", kFlagNoFlux, FlagOwner::pipeline, "fitted flux <= 0: MAGNITUDE is NaN"},
    {"PSF_INVALID", kFlagPSFInvalid, FlagOwner::pipeline,
     "the PSF model is outside its valid region, non-finite or of non-positive sum at the "
     "position: not measured"},
    {"METACAL_FAILED", kFlagMetacalFailed, FlagOwner::pipeline,
     "no metacal response: the PSF cannot be deconvolved stably (aliased, or not smaller "
     "than the reconvolution PSF) or a metacal fit failed; see the log"},
    {"SELFCAL_FAILED", kFlagSelfcalFailed, FlagOwner::pipeline,
     "no self-calibration: the fitted model is unusable (flagged fit), too few noise "
     "realisations succeeded, or the bias error is too large for E_VAR; see the log"},
};

}  // namespace lensmc
