#pragma once
/// @file measurement_record.hpp
/// The per-object result of a measurement, declared once: the ObjectMeasurement struct and,
/// next to it, kMeasurementRecord, the table every layer derives its view from — the Python
/// binding's result dict, the catalogue's columns (name, dtype, unit, description), the
/// rows the pipeline writes, and the documentation.
///
/// To add an output field: add the member to ObjectMeasurement and an entry to
/// kMeasurementRecord here, and compute it where the measurement is made. Nothing else
/// lists the fields: the result dict, the catalogue column, its row value and the empty-row
/// value all follow from the entry. (Only a structured, array-valued field also needs its
/// conversion written in the binding's measurement_to_dict; a test catches a missing one.)

#include <Eigen/Core>

#include <cmath>
#include <cstdint>

namespace lensmc {

/// Per-object result of measure_group. Sizes and offsets in arcsec, fluxes in data units.
struct ObjectMeasurement {
  /// Positions of the parameters in `map`.
  enum MapEntry : int {
    kMapE1 = 0,
    kMapE2,
    kMapRe,
    kMapDu,
    kMapDv,
    kMapFluxDisc,
    kMapFluxBulge,
    kMapSize  ///< number of entries
  };

  std::uint64_t id = 0;
  double e1 = NAN, e2 = NAN;            ///< posterior mean (MAP in map_only mode)
  double re = NAN, du = NAN, dv = NAN;  ///< posterior means
  double flux_disc = NAN, flux_bulge = NAN, flux = NAN, bulge_fraction = NAN;
  /// Error covariance of (e1, e2): with MCMC the posterior covariance C plus the Monte Carlo
  /// covariance of the chain mean, C_ij / sqrt(ESS_i ESS_j); in MAP mode the Laplace one.
  Eigen::Matrix2d e_covariance = Eigen::Matrix2d::Constant(NAN);
  double e_var = NAN;                   ///< C_ε = (C11 + C22) / 2
  double weight = 0.0;                  ///< 1/(C_ε + σ_ε²) × H(re_circular - star_size_cut)
  double weight_kids = 0.0;             ///< lensfit-style weight variant
  double snr = NAN;                     ///< sqrt(φᵀ F φ) of the fitted model
  /// Circularised size sqrt(a b) = r_e sqrt((1 - |e|)/(1 + |e|)), arcsec: shear-invariant to
  /// first order, the size the star/galaxy cut uses.
  double re_circular = NAN;
  /// Fraction of the fitted model's flux (this object alone, all exposures) on usable pixels
  /// (weight > 0).
  double coverage_flux = NAN;
  /// Fraction of the e1/e2 Fisher information (trace) of the fitted model that the usable
  /// pixels carry, relative to the same stamps with every pixel usable (masked pixels at
  /// their exposure's mean positive weight).
  double coverage_shape = NAN;
  /// coverage_flux per exposure, in exposure order.
  Eigen::VectorXd coverage_exposures;
  double chi2 = NAN;                    ///< χ² of the group model at the estimate
  long dof = 0;                         ///< unmasked pixels - free parameters
  double chi2_background = NAN;         ///< Σ w d² on background pixels
  long dof_background = 0;
  double ftest_pvalue = NAN;            ///< P(F > (χ²/ν)/(χ²_bkg/ν_bkg))
  double acceptance = NAN;              ///< kept-phase acceptance rate
  Eigen::VectorXd autocorrelation_time; ///< per sampled parameter of this object
  Eigen::VectorXd effective_samples;
  /// MAP estimate, in MapEntry order: e1, e2, re, du, dv, flux_disc, flux_bulge.
  double map[kMapSize] = {NAN, NAN, NAN, NAN, NAN, NAN, NAN};
  long likelihood_calls = 0;            ///< for the whole group (optimiser + sampler)
  long optimiser_calls = 0;
  long gradient_calls = 0;              ///< value-and-gradient evaluations (group), not counted above
  std::uint32_t flags = 0;              ///< MeasurementFlag bits (flags.hpp)
  Eigen::MatrixXd chain;                ///< kept samples of this object's parameters
};

/// Who fills a field: the engine (an accessor reads it from ObjectMeasurement) or the
/// pipeline that writes the catalogue (ids, sky positions, stamp facts, the combined flags).
enum class FieldOwner { engine, pipeline };

/// How a field's value is read.
enum class FieldKind {
  real,        ///< a double, read by `real`
  integer,     ///< an integer, read by `integer`
  structured,  ///< not a scalar double/integer (an array, the unsigned id): consumers read
               ///< the ObjectMeasurement member named by `key` themselves
};

/// One field of the record: a value of the binding's result dict (`key`), a catalogue column
/// (`column`), or both. Strings are ASCII; "" means "none".
struct RecordField {
  const char* key;          ///< key in the Python result dict ("": pipeline column only)
  const char* column;       ///< catalogue column ("": not in the catalogue)
  const char* dtype;        ///< numpy dtype code of the value: "f8", "i8", "i4", "u8", "u4"
  const char* unit;         ///< astropy unit string ("": dimensionless or none)
  const char* description;  ///< one line, for the catalogue and the documentation
  FieldOwner owner;
  FieldKind kind;
  double (*real)(const ObjectMeasurement&);          ///< kind real, engine-owned
  std::int64_t (*integer)(const ObjectMeasurement&); ///< kind integer, engine-owned
};

namespace record_detail {

using Real = double (*)(const ObjectMeasurement&);
using Integer = std::int64_t (*)(const ObjectMeasurement&);

constexpr RecordField real(const char* key, const char* column, const char* unit,
                           const char* description, Real get) {
  return {key, column, "f8", unit, description, FieldOwner::engine, FieldKind::real, get,
          nullptr};
}
constexpr RecordField integer(const char* key, const char* column, const char* dtype,
                              const char* description, Integer get) {
  return {key, column, dtype, "", description, FieldOwner::engine, FieldKind::integer,
          nullptr, get};
}
constexpr RecordField structured(const char* key, const char* dtype, const char* description) {
  return {key, "", dtype, "", description, FieldOwner::engine, FieldKind::structured,
          nullptr, nullptr};
}
constexpr RecordField pipeline(const char* column, const char* dtype, const char* unit,
                               const char* description) {
  return {"", column, dtype, unit, description, FieldOwner::pipeline,
          dtype[0] == 'f' ? FieldKind::real : FieldKind::integer, nullptr, nullptr};
}

/// Element `i` of a per-parameter vector, NaN when the vector is shorter (not sampled).
inline double element(const Eigen::VectorXd& v, Eigen::Index i) {
  return i < v.size() ? v[i] : NAN;
}
/// χ² per degree of freedom, NaN without degrees of freedom.
inline double per_dof(double chi2, long dof) { return dof > 0 ? chi2 / dof : NAN; }

}  // namespace record_detail

/// The record, in catalogue column order (entries without a column sit next to the columns
/// derived from them). Keys and columns are unique; every engine entry has a key.
inline constexpr RecordField kMeasurementRecord[] = {
    record_detail::structured("id", "u8", "engine id of the object (seeds the group's stream)"),
    record_detail::pipeline("OBJECT_ID", "i8", "", "input object id"),
    record_detail::pipeline("GROUP_ID", "i8", "", "friend-of-friend group"),
    record_detail::pipeline("GROUP_SIZE", "i4", "", "objects in the group"),
    record_detail::pipeline("RA", "f8", "deg", "fitted right ascension"),
    record_detail::pipeline("DEC", "f8", "deg", "fitted declination"),
    record_detail::real("e1", "G1", "",
                        "posterior-mean ellipticity e1 (tangent plane, (-RA, Dec))",
                        [](const ObjectMeasurement& m) { return m.e1; }),
    record_detail::real("e2", "G2", "", "posterior-mean ellipticity e2",
                        [](const ObjectMeasurement& m) { return m.e2; }),
    record_detail::structured("e_covariance", "f8",
                              "2x2 covariance of (e1, e2): the posterior's plus the Monte Carlo "
                              "covariance of the chain mean, or Laplace at the MAP"),
    record_detail::real("e1_var", "E1_VAR", "",
                        "variance of e1 (MCMC: posterior plus the chain mean's Monte Carlo "
                        "variance)",
                        [](const ObjectMeasurement& m) { return m.e_covariance(0, 0); }),
    record_detail::real("e2_var", "E2_VAR", "", "variance of e2",
                        [](const ObjectMeasurement& m) { return m.e_covariance(1, 1); }),
    record_detail::real("e1e2_covar", "E1E2_COVAR", "", "covariance of e1 and e2",
                        [](const ObjectMeasurement& m) { return m.e_covariance(0, 1); }),
    record_detail::real("e_var", "E_VAR", "", "C_e = (C11 + C22) / 2",
                        [](const ObjectMeasurement& m) { return m.e_var; }),
    record_detail::real("weight", "SHEAR_WEIGHT", "",
                        "1 / (C_e + sigma_e^2); 0 for stars (RE_CIRC <= cut) and for "
                        "MASKED_CORE, FLUX_EXTRAPOLATED, NOISE_MISMATCH, LOW_SNR",
                        [](const ObjectMeasurement& m) { return m.weight; }),
    record_detail::real("weight_kids", "SHEAR_WEIGHT_KIDS", "", "lensfit-style weight variant",
                        [](const ObjectMeasurement& m) { return m.weight_kids; }),
    record_detail::real("re", "RE", "arcsec", "disc scale length (semi-major)",
                        [](const ObjectMeasurement& m) { return m.re; }),
    record_detail::real("re_circular", "RE_CIRC", "arcsec",
                        "circularised size RE sqrt((1-|e|)/(1+|e|)), shear-invariant; the "
                        "star/galaxy cut's size",
                        [](const ObjectMeasurement& m) { return m.re_circular; }),
    record_detail::real("du", "DELTA_RA", "arcsec", "fitted offset along -RA (u)",
                        [](const ObjectMeasurement& m) { return m.du; }),
    record_detail::real("dv", "DELTA_DEC", "arcsec", "fitted offset along Dec (v)",
                        [](const ObjectMeasurement& m) { return m.dv; }),
    record_detail::real("flux", "FLUX", "", "total flux, e-/s",
                        [](const ObjectMeasurement& m) { return m.flux; }),
    record_detail::real("flux_disc", "FLUX_DISC", "", "disc flux, e-/s",
                        [](const ObjectMeasurement& m) { return m.flux_disc; }),
    record_detail::real("flux_bulge", "FLUX_BULGE", "", "bulge flux, e-/s",
                        [](const ObjectMeasurement& m) { return m.flux_bulge; }),
    record_detail::pipeline("MAGNITUDE", "f8", "mag", "-2.5 log10 FLUX + ZP"),
    record_detail::real("bulge_fraction", "BULGE_FRAC", "", "bulge flux fraction",
                        [](const ObjectMeasurement& m) { return m.bulge_fraction; }),
    record_detail::real("snr", "SNR", "", "signal-to-noise ratio of the fitted model",
                        [](const ObjectMeasurement& m) { return m.snr; }),
    record_detail::real("coverage_flux", "COVERAGE_FLUX", "",
                        "fraction of the fitted model's flux on usable pixels",
                        [](const ObjectMeasurement& m) { return m.coverage_flux; }),
    record_detail::real("coverage_shape", "COVERAGE_SHAPE", "",
                        "fraction of the e1/e2 Fisher information on usable pixels (vs all "
                        "pixels usable)",
                        [](const ObjectMeasurement& m) { return m.coverage_shape; }),
    record_detail::structured("coverage_exposures", "f8",
                              "fraction of the fitted model's flux on usable pixels, per "
                              "exposure"),
    record_detail::real("chi2", "", "", "chi^2 of the group model at the estimate",
                        [](const ObjectMeasurement& m) { return m.chi2; }),
    record_detail::real("chi2_reduced", "CHI2", "", "chi^2 / dof of the group model",
                        [](const ObjectMeasurement& m) {
                          return record_detail::per_dof(m.chi2, m.dof);
                        }),
    record_detail::integer("dof", "DOF", "i8", "degrees of freedom",
                           [](const ObjectMeasurement& m) -> std::int64_t { return m.dof; }),
    record_detail::real("chi2_background", "", "", "sum of w d^2 on the background pixels",
                        [](const ObjectMeasurement& m) { return m.chi2_background; }),
    record_detail::real("chi2_background_reduced", "CHI2_BKG", "", "background chi^2 / dof",
                        [](const ObjectMeasurement& m) {
                          return record_detail::per_dof(m.chi2_background, m.dof_background);
                        }),
    record_detail::integer("dof_background", "DOF_BKG", "i8", "background degrees of freedom",
                           [](const ObjectMeasurement& m) -> std::int64_t {
                             return m.dof_background;
                           }),
    record_detail::real("ftest_pvalue", "GAL_PVALUE", "",
                        "F-test p-value of chi^2 against the background",
                        [](const ObjectMeasurement& m) { return m.ftest_pvalue; }),
    record_detail::real("acceptance", "ACCEPTANCE", "", "MCMC acceptance rate",
                        [](const ObjectMeasurement& m) { return m.acceptance; }),
    record_detail::structured("autocorrelation_time", "f8",
                              "autocorrelation time per sampled parameter (empty: not sampled)"),
    record_detail::real("tau_e1", "TAU_E1", "", "autocorrelation time of the e1 chain",
                        [](const ObjectMeasurement& m) {
                          return record_detail::element(m.autocorrelation_time, 0);
                        }),
    record_detail::real("tau_e2", "TAU_E2", "", "autocorrelation time of the e2 chain",
                        [](const ObjectMeasurement& m) {
                          return record_detail::element(m.autocorrelation_time, 1);
                        }),
    record_detail::structured("effective_samples", "f8",
                              "effective sample size per sampled parameter (empty: not sampled)"),
    record_detail::real("ess_e1", "ESS_E1", "", "effective sample size of e1",
                        [](const ObjectMeasurement& m) {
                          return record_detail::element(m.effective_samples, 0);
                        }),
    record_detail::real("ess_e2", "ESS_E2", "", "effective sample size of e2",
                        [](const ObjectMeasurement& m) {
                          return record_detail::element(m.effective_samples, 1);
                        }),
    record_detail::structured("map", "f8",
                              "MAP estimate (e1, e2, re, du, dv, flux_disc, flux_bulge)"),
    record_detail::real("e1_map", "G1_MAP", "", "maximum-posterior e1",
                        [](const ObjectMeasurement& m) {
                          return m.map[ObjectMeasurement::kMapE1];
                        }),
    record_detail::real("e2_map", "G2_MAP", "", "maximum-posterior e2",
                        [](const ObjectMeasurement& m) {
                          return m.map[ObjectMeasurement::kMapE2];
                        }),
    record_detail::real("re_map", "RE_MAP", "arcsec", "maximum-posterior RE",
                        [](const ObjectMeasurement& m) {
                          return m.map[ObjectMeasurement::kMapRe];
                        }),
    record_detail::integer("likelihood_calls", "LIKELIHOOD_CALLS", "i8",
                           "likelihood evaluations for the group",
                           [](const ObjectMeasurement& m) -> std::int64_t {
                             return m.likelihood_calls;
                           }),
    record_detail::integer("optimiser_calls", "", "i8",
                           "likelihood evaluations of the pre-optimisation",
                           [](const ObjectMeasurement& m) -> std::int64_t {
                             return m.optimiser_calls;
                           }),
    record_detail::integer("gradient_calls", "", "i8",
                           "likelihood value-and-gradient evaluations for the group (each "
                           "costs about 2-3 value-only ones; not in likelihood_calls)",
                           [](const ObjectMeasurement& m) -> std::int64_t {
                             return m.gradient_calls;
                           }),
    record_detail::pipeline("NEXP", "i4", "", "exposures with a usable stamp"),
    record_detail::pipeline("STAMP_SIZE", "i4", "pixel", "side of the stamps"),
    record_detail::pipeline("UNMASKED_FRACTION", "f8", "", "mean usable fraction of the stamps"),
    // Metacalibration (lensmc.metacal, `lensmc measure --calibrate metacal`): NaN unless
    // the run calibrates, and where METACAL_FAILED is set.
    record_detail::pipeline("METACAL_G1", "f8", "",
                            "metacal: G1 of the unsheared, reconvolved version"),
    record_detail::pipeline("METACAL_G2", "f8", "",
                            "metacal: G2 of the unsheared, reconvolved version"),
    record_detail::pipeline("METACAL_R11", "f8", "", "metacal response dG1/dg1"),
    record_detail::pipeline("METACAL_R12", "f8", "", "metacal response dG1/dg2"),
    record_detail::pipeline("METACAL_R21", "f8", "", "metacal response dG2/dg1"),
    record_detail::pipeline("METACAL_R22", "f8", "", "metacal response dG2/dg2"),
    record_detail::pipeline("METACAL_PSF_FWHM", "f8", "arcsec",
                            "metacal: FWHM of the round reconvolution PSF"),
    // Self-calibration (lensmc.self_calibration, `lensmc measure --calibrate self`): NaN
    // (SELFCAL_NREAL 0) unless the run self-calibrates, and where SELFCAL_FAILED is set.
    record_detail::pipeline("SELFCAL_G1", "f8", "",
                            "self-calibrated e1: G1_MAP - SELFCAL_DG1"),
    record_detail::pipeline("SELFCAL_G2", "f8", "",
                            "self-calibrated e2: G2_MAP - SELFCAL_DG2"),
    record_detail::pipeline("SELFCAL_DG1", "f8", "",
                            "noise bias of e1 from noise realisations of the fitted model"),
    record_detail::pipeline("SELFCAL_DG2", "f8", "",
                            "noise bias of e2 from noise realisations of the fitted model"),
    record_detail::pipeline("SELFCAL_DG_ERR", "f8", "",
                            "standard error of SELFCAL_DG1 and SELFCAL_DG2 (per component)"),
    record_detail::pipeline("SELFCAL_NREAL", "i4", "",
                            "noise realisations used for the self-calibration"),
    record_detail::integer("flags", "", "u4", "engine flags (MeasurementFlag bits)",
                           [](const ObjectMeasurement& m) -> std::int64_t { return m.flags; }),
    record_detail::pipeline("FIT_FLAGS", "i8", "", "bit flags, see the FLAGS header card"),
    record_detail::structured("chain", "f8",
                              "kept samples of this object's parameters (empty unless kept)"),
};

}  // namespace lensmc
