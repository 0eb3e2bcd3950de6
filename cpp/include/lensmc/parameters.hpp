#pragma once
/// @file parameters.hpp
/// The layout of one object's parameters in a fit's parameter vector.
///
/// A fit of one object marginalises the two component fluxes analytically and samples the
/// five shape parameters (stride marginal_stride); a joint fit of N objects samples all seven
/// parameters of each object, object k's occupying [k × joint_stride, (k + 1) × joint_stride).
/// The offsets below are the same in both, so code indexes x[k × stride + param::re] whatever
/// the fit. Units: r_e, Δu and Δv in arcsec, fluxes in the data's units.

#include <array>

namespace lensmc::param {

/// Ellipticity component ε1.
inline constexpr int e1 = 0;
/// Ellipticity component ε2.
inline constexpr int e2 = 1;
/// Disc scale length r_e (arcsec).
inline constexpr int re = 2;
/// Offset Δu from the nominal position (arcsec).
inline constexpr int du = 3;
/// Offset Δv from the nominal position (arcsec).
inline constexpr int dv = 4;
/// Flux of the disc component (joint fits and the MAP record only).
inline constexpr int flux_disc = 5;
/// Flux of the bulge component (joint fits and the MAP record only).
inline constexpr int flux_bulge = 6;

/// Parameters per object of a flux-marginalised (single-object) fit: e1 … dv.
inline constexpr int marginal_stride = 5;
/// Parameters per object of a joint fit, fluxes included: e1 … flux_bulge.
inline constexpr int joint_stride = 7;
/// The shape parameters e1 … dv, the first `shape_count` of either layout.
inline constexpr int shape_count = marginal_stride;

/// Names of the parameters in layout order, as used in catalogues and chains.
inline constexpr std::array<const char*, joint_stride> names = {
    "e1", "e2", "re", "du", "dv", "flux_disc", "flux_bulge"};

}  // namespace lensmc::param
