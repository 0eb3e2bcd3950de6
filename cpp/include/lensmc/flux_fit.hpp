#pragma once
/// @file flux_fit.hpp
/// Linear least-squares fit of the two component fluxes with non-negativity (App. B).

namespace lensmc {

/// Normal equations of the bulge+disc flux fit: ρ_i = Dᵀ W I_i, F_ij = I_iᵀ W I_j
/// (index 0 disc, 1 bulge), plus χ²₀ = Dᵀ W D of the data alone.
struct FluxNormalEquations {
  double rho[2] = {0.0, 0.0};
  double fisher[2][2] = {{0.0, 0.0}, {0.0, 0.0}};
  double data_chi2 = 0.0;
};

/// Result of the non-negative fit.
struct FluxSolution {
  double flux[2] = {0.0, 0.0};  ///< disc, bulge
  /// ½ ρᵀ φ: the log-likelihood gain over the empty model, ln L = -½ χ²₀ + gain.
  double gain = 0.0;
  /// Which fluxes were free: 3 both, 1 disc only, 2 bulge only, 0 none (all ρ ≤ 0).
  int active = 0;
};

/// Non-negative least squares for two unknowns (Lawson–Hanson reduces to this): the
/// unconstrained solution when both fluxes are positive; otherwise the better one-component
/// fit; zero when neither component correlates positively with the data. A near-singular
/// Fisher matrix (the components are the same image, e.g. r_e → 0) also collapses to one
/// component, as the paper prescribes.
FluxSolution solve_fluxes(const FluxNormalEquations& eq);

}  // namespace lensmc
