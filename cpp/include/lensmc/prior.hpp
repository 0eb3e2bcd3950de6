#pragma once
/// @file prior.hpp
/// The hard-bound prior on galaxy parameters (flat inside the bounds).

namespace lensmc {

/// Bounds of the flat prior; the paper's defaults. Sizes and offsets in arcsec.
struct Prior {
  double e_max = 0.99;       ///< |ε| < e_max
  double re_min = 0.0;       ///< r_e ≥ re_min
  double re_max = 2.0;       ///< r_e ≤ re_max
  double offset_max = 0.3;   ///< |Δu|, |Δv| ≤ offset_max
  double flux_min = 0.0;     ///< component fluxes ≥ flux_min (joint fits)

  /// Throw InvalidArgument naming the first inconsistent bound.
  void validate() const;
  /// True when (e1, e2, re, du, dv) lies inside the bounds.
  bool contains(double e1, double e2, double re, double du, double dv) const {
    return e1 * e1 + e2 * e2 < e_max * e_max && re >= re_min && re <= re_max &&
           du >= -offset_max && du <= offset_max && dv >= -offset_max && dv <= offset_max;
  }
};

}  // namespace lensmc
