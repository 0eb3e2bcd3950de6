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

  /// The schema of this struct: calls visit(name, member pointer, docstring) for every
  /// field, in declaration order. The Python bindings, serialisation (config_to_dict) and the
  /// completeness test (test_config_schema) all go through it, so a new field must be listed
  /// here as well.
  template <class Visitor>
  static void for_each_field(Visitor&& visit) {
    visit("e_max", &Prior::e_max, "Bound on the ellipticity modulus: |e| < e_max.");
    visit("re_min", &Prior::re_min, "Smallest disc scale length r_e (arcsec).");
    visit("re_max", &Prior::re_max, "Largest disc scale length r_e (arcsec).");
    visit("offset_max", &Prior::offset_max,
          "Bound on each position offset: |du|, |dv| <= offset_max (arcsec).");
    visit("flux_min", &Prior::flux_min,
          "Lower bound on each component flux in joint (group) fits, in data units.");
  }

  /// Throw InvalidArgument naming the first inconsistent bound.
  void validate() const;
  /// True when (e1, e2, re, du, dv) lies inside the bounds.
  bool contains(double e1, double e2, double re, double du, double dv) const {
    return e1 * e1 + e2 * e2 < e_max * e_max && re >= re_min && re <= re_max &&
           du >= -offset_max && du <= offset_max && dv >= -offset_max && dv <= offset_max;
  }
};

}  // namespace lensmc
