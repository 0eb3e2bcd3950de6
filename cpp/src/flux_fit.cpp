#include "lensmc/flux_fit.hpp"

#include <cmath>

namespace lensmc {

namespace {
/// Relative determinant below which the two components are treated as one image.
constexpr double kDegenerate = 1e-10;
}  // namespace

FluxSolution solve_fluxes(const FluxNormalEquations& eq) {
  const double fdd = eq.fisher[0][0], fdb = eq.fisher[0][1], fbb = eq.fisher[1][1];
  const double rd = eq.rho[0], rb = eq.rho[1];
  FluxSolution best;
  // Everything relative to the diagonal, so that no product of two Fisher elements can
  // overflow or underflow whatever the flux units: 1 - ρ² is the relative determinant.
  const double relative_det = fdd > 0.0 && fbb > 0.0 ? 1.0 - (fdb / fdd) * (fdb / fbb) : 0.0;
  if (relative_det > kDegenerate) {
    const double phi_d = (rd / fdd - (fdb / fdd) * (rb / fbb)) / relative_det;
    const double phi_b = (rb / fbb - (fdb / fbb) * (rd / fdd)) / relative_det;
    if (phi_d > 0.0 && phi_b > 0.0) {
      best.flux[0] = phi_d;
      best.flux[1] = phi_b;
      best.gain = 0.5 * (rd * phi_d + rb * phi_b);
      best.active = 3;
      return best;
    }
  }
  // On the boundary of the positive quadrant: the better single-component fit. The
  // objective is concave, so this is the constrained optimum.
  if (fdd > 0.0 && rd > 0.0) {
    best.flux[0] = rd / fdd;
    best.gain = 0.5 * rd * rd / fdd;
    best.active = 1;
  }
  if (fbb > 0.0 && rb > 0.0 && 0.5 * rb * rb / fbb > best.gain) {
    best.flux[0] = 0.0;
    best.flux[1] = rb / fbb;
    best.gain = 0.5 * rb * rb / fbb;
    best.active = 2;
  }
  return best;
}

}  // namespace lensmc
