#pragma once
/// @file template_bank.hpp
/// Radial Fourier templates of the truncated, unit-flux disc and bulge profiles.

#include <algorithm>
#include <cstddef>
#include <vector>

namespace lensmc {

/// The two model components. Their values index arrays, so keep them 0 and 1.
enum class Component : int { disc = 0, bulge = 1 };

/// The circular profiles the templates are made of, and the extent and accuracy of the tables.
///
/// Lengths are in units of the disc scale length r_e, so one table serves every galaxy size:
/// the template of a galaxy of size r_e at wavenumber k (radians per arcsec) is T(k r_e).
///
/// The defaults are the paper's model (paper()). The model-bias grid (benchmarks/README.md,
/// "Template defaults from model bias") found no setting better by more than its errors on
/// the galaxies a template can describe; a disc cut at 8 r_e (Python preset "long_disc")
/// ranks first there but moves m by +3.7e-3 on galaxies drawn as the paper's model.
struct ProfileConfig {
  /// Disc I(r) ∝ exp(-r / r_e), cut at this many scale lengths (the paper's r_max / r_e).
  /// At 8 the disc keeps 99.7 % of an exponential's light, and the noiseless bias on
  /// untruncated discs drops from m = -2.2e-3 to -0.1e-3; the cut still lies inside the
  /// stamps' 9 r_e radius (stamp >= 18 r_e).
  double disc_truncation = 4.5;
  /// Bulge Sérsic index n_b: I(r) ∝ exp(-a_b (r / r_h)^(1/n_b)), a_b = 2 n_b - 0.331.
  double bulge_sersic_index = 1.0;
  /// Bulge half-light radius over disc scale length, r_h / r_e.
  double bulge_size_ratio = 0.15;
  /// Bulge cut at this many half-light radii r_h (as the published implementation does).
  double bulge_truncation = 4.5;
  /// Largest tabulated dimensionless wavenumber k r_e; beyond it the template is taken as 0.
  /// The default covers r_e = 2" on a 3x oversampled 0.1" grid (k up to 133 rad/").
  double kappa_max = 300.0;
  /// Table spacing in k r_e (at most 2^31 intervals). Quintic Hermite interpolation from exact values and first and
  /// second derivatives gives |error| < 1e-9 at the default (measured in the tests).
  double kappa_step = 0.05;

  /// The paper's model (DESIGN.md section 2; the published implementation): disc cut at
  /// 4.5 r_e, n_b = 1 bulge with r_h = 0.15 r_e cut at 4.5 r_h; the table extent and
  /// spacing are the defaults'. The named preset "paper" of the Python API and the CLI.
  static ProfileConfig paper();

  /// Throw InvalidArgument naming the first field that is out of range.
  void validate() const;
  /// The Sérsic coefficient a_b = 2 n_b - 0.331 of the bulge (Peng et al. 2002, as the paper).
  double bulge_sersic_b() const { return 2.0 * bulge_sersic_index - 0.331; }
};

/// Immutable table of the Hankel transforms T(κ) = 2π ∫ I(r) J0(κ r) r dr of the truncated,
/// unit-flux profiles, on a uniform grid in κ = k r_e, interpolated by piecewise quintics.
///
/// The transforms are computed numerically once, at construction (about 0.1 s), by
/// projecting the truncated profile onto a line and integrating the cosine transform of the
/// projection by Gauss–Legendre quadrature (substitutions remove the edge and centre
/// singularities). A bank is read-only after construction: share one between threads.
class TemplateBank {
 public:
  /// Number of polynomial coefficients per interval.
  static constexpr int kCoefficients = 6;

  /// Build the tables. Throws InvalidArgument if `config` does not validate.
  explicit TemplateBank(const ProfileConfig& config = ProfileConfig{});

  /// Interpolated template value at κ = k r_e (κ ≥ 0; 0 beyond kappa_max).
  double value(Component component, double kappa) const;

  /// The value the renderer uses at κ: the render table's cubic (see render_table()).
  double render_value(Component component, double kappa) const;

  /// The transform computed directly by quadrature at κ (slow; for checks and tests).
  double exact(Component component, double kappa) const;

  /// Flux of the untruncated profile that the truncation keeps (for documentation/tests).
  double truncated_flux_fraction(Component component) const;

  const ProfileConfig& config() const { return config_; }

  /// Hot-path access: interval coefficients, kCoefficients per interval, lowest order first,
  /// in the local variable f = κ / kappa_step - i of interval i; intervals() + 1 intervals,
  /// the last all zero (the value beyond kappa_max).
  const double* coefficients(Component component) const {
    return coefficients_[static_cast<int>(component)].data();
  }
  /// Number of tabulated intervals.
  std::size_t intervals() const { return intervals_; }
  /// 1 / kappa_step.
  double inverse_step() const { return inverse_step_; }

  /// Render-table intervals per interval of the main table.
  static constexpr int kRenderRefinement = 5;
  /// The table the render loop reads: cubic Hermite pieces on a grid kRenderRefinement times
  /// finer than kappa_step, built from the quintic interpolant (values and derivatives), with
  /// disc and bulge interleaved so that one 64-byte line serves both components:
  /// [d0 d1 d2 d3 b0 b1 b2 b3] per interval, lowest order first in the local variable
  /// f = κ · render_inverse_step() - i. render_intervals() + 1 intervals, the last all zero.
  /// Cubics on the finer grid cost fewer operations and loads per lookup than quintics on the
  /// coarse one, at the same accuracy (|error| < 2e-9, measured in the tests).
  const double* render_table() const { return render_table_.data(); }
  int render_intervals() const { return static_cast<int>(intervals_) * kRenderRefinement; }
  double render_inverse_step() const { return inverse_step_ * kRenderRefinement; }

 private:
  void build_render_table();

  ProfileConfig config_;
  std::size_t intervals_ = 0;
  double inverse_step_ = 0.0;
  std::vector<double> coefficients_[2];
  std::vector<double> render_table_;
  double flux_fraction_[2] = {0.0, 0.0};
};

namespace detail {
/// Evaluate the interpolant of one component's table at κ (inline for the render loop).
inline double interpolate_template(const double* coefficients, std::size_t intervals,
                                   double inverse_step, double kappa) {
  // Branch-free, so the render loop vectorises: beyond the table, t is clamped onto the
  // extra all-zero interval stored after the last one.
  const double t = std::min(kappa * inverse_step, static_cast<double>(intervals));
  const int i = static_cast<int>(t);  // int conversion is one instruction; size_t is not
  const double f = t - i;
  const double* c = coefficients + TemplateBank::kCoefficients * i;
  // Estrin's scheme: a shorter dependency chain than Horner's.
  const double f2 = f * f;
  return (c[0] + f * c[1]) + f2 * ((c[2] + f * c[3]) + f2 * (c[4] + f * c[5]));
}

/// Evaluate both components of the render table at κ (inline for the render loop): the same
/// clamping as interpolate_template, then Horner's scheme on each cubic.
inline void interpolate_render_table(const double* table, int intervals, double inverse_step,
                                     double kappa, double& disc, double& bulge) {
  const double t = std::min(kappa * inverse_step, static_cast<double>(intervals));
  const int i = static_cast<int>(t);
  const double f = t - i;
  const double* c = table + 8 * static_cast<std::size_t>(i);
  disc = c[0] + f * (c[1] + f * (c[2] + f * c[3]));
  bulge = c[4] + f * (c[5] + f * (c[6] + f * c[7]));
}
}  // namespace detail

}  // namespace lensmc
