#pragma once
// Internal: the adjoint of the render loop. Given the half-spectrum G of a weighted residual
// (already conjugated and multiplied by the Parseval factors), one pass over the PSF support
// sums the derivatives of Σ_x R(x) M(x) with respect to the shape, size and position of the
// galaxy, and the two component inner products Σ_x R(x) I_c(x). Nothing is written per
// frequency: the sums are scalars, which is why a gradient costs about one more render loop
// and no inverse FFT.
//
// Per model frequency m, with z_c = w_c(m) h(m) (PSF weight × phase) and u_c = G(bin) z_c:
//   radial  A = Σ_c φ_c T_c'(κ) Re u_c   → ∂/∂e_i: A ∂κ²/∂e_i / (2κ),  ∂/∂r_e: A κ / r_e
//   shift   B = Σ_c φ_c T_c(κ)  Im u_c   → ∂/∂x0: (2π/N) mx B,          ∂/∂y0: (2π/N) my B
//   fluxes  Σ_x R I_c = Σ T_c Re u_c
// (∂h/∂x0 = -2πi mx/N h and Re(-i α u) = α Im u.) The caller applies 1/r_e and 2π/N.

#include <cstddef>

#include "lensmc/psf_convolver.hpp"

namespace lensmc::detail {

/// Everything the adjoint loop reads. Complex arrays are interleaved (re, im) doubles.
struct GradientInputs {
  const FrequencyRun* runs;
  std::size_t run_count;
  const double* weights_disc;   // PSF weights, run order
  const double* weights_bulge;  // may equal weights_disc
  const double* phase_x;        // e^{-2πi m x0 / N}, indexed by m (already offset to m = 0)
  const double* phase_y;
  const double* table;  // TemplateBank::render_table()
  int intervals;
  double inverse_step;
  double q[3];       // κ² = q0 mx² + q1 mx my + q2 my²
  double q_e1[3];    // ∂κ²/∂e1 in the same form
  double q_e2[3];    // ∂κ²/∂e2
  double shift_u[2];  // ∂x0/∂du, ∂y0/∂du: the (mx, my) weights of the du term
  double shift_v[2];  // ∂x0/∂dv, ∂y0/∂dv
  const double* adjoint;  // G on the native half-spectrum
  double flux_disc, flux_bulge;
};

/// The raw sums of the adjoint loop, before the caller's constant factors.
struct GradientSums {
  double e1 = 0.0, e2 = 0.0;  // Σ A ∂κ²/∂e_i / (2κ)
  double size = 0.0;          // Σ A κ  (× 1/r_e gives ∂/∂r_e)
  double du = 0.0, dv = 0.0;  // Σ B (shift · m)  (× 2π/N gives ∂/∂du, ∂/∂dv)
  double flux_disc = 0.0, flux_bulge = 0.0;
};

/// The portable loop.
GradientSums gradient_scalar(const GradientInputs& in);
/// The AVX2 loop (x86-64 only; call only when the CPU supports AVX2). Same sums to rounding
/// (four partial sums per accumulator instead of one).
GradientSums gradient_avx2(const GradientInputs& in);

}  // namespace lensmc::detail
