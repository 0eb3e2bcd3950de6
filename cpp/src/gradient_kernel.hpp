#pragma once
// Internal: the adjoint of the render loop. Given the half-spectrum G of a weighted residual
// (already conjugated and multiplied by the Parseval factors), one pass over the PSF support
// sums the derivatives of Σ_x R(x) M(x) with respect to the shape, size and position of the
// galaxy, and the two component inner products Σ_x R(x) I_c(x). Nothing is written per
// frequency: the sums are scalars, so a gradient costs one more pass over the support (about
// 1.75 render loops of work, measured) and no inverse FFT.
//
// Per model frequency m, with z_c = w_c(m) h(m) (PSF weight × phase) and u_c = G(bin) z_c:
//   radial  A = Σ_c φ_c T_c'(κ) Re u_c   → ∂/∂e_i: A ∂κ²/∂e_i / (2κ),  ∂/∂r_e: A κ / r_e
//   shift   B = Σ_c φ_c T_c(κ)  Im u_c   → ∂/∂x0: (2π/N) mx B,          ∂/∂y0: (2π/N) my B
//   fluxes  Σ_x R I_c = Σ T_c Re u_c
// (∂h/∂x0 = -2πi mx/N h and Re(-i α u) = α Im u.) The caller applies 1/r_e and 2π/N.

#include <algorithm>
#include <cmath>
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

/// What one run of frequencies shares: the row's phase and where its data start.
struct GradientRun {
  double my, eyr, eyi;
  double mx0;
  const double* ex;  // phase_x at mx0
  const double* w_d;
  const double* w_b;
  const double* g;  // adjoint at bin0
};

inline GradientRun gradient_run(const GradientInputs& in, const FrequencyRun& run,
                                std::size_t p) {
  GradientRun r;
  r.my = run.my;
  r.eyr = in.phase_y[2 * run.my];
  r.eyi = in.phase_y[2 * run.my + 1];
  r.mx0 = run.mx0;
  r.ex = in.phase_x + 2 * run.mx0;
  r.w_d = in.weights_disc + 2 * p;
  r.w_b = in.weights_bulge + 2 * p;
  r.g = in.adjoint + 2 * static_cast<std::size_t>(run.bin0);
  return r;
}

/// The contribution of frequency j of a run, in portable arithmetic (the AVX2 loop uses it
/// for the frequencies left over after its 4-wide steps).
inline void gradient_frequency(const GradientInputs& in, const GradientRun& r, int j,
                               GradientSums& s) {
  const double mx = r.mx0 + j, my = r.my;
  const double kappa = std::sqrt((in.q[0] * mx + in.q[1] * my) * mx + in.q[2] * my * my);
  const double hr = r.ex[2 * j] * r.eyr - r.ex[2 * j + 1] * r.eyi;
  const double hi = r.ex[2 * j] * r.eyi + r.ex[2 * j + 1] * r.eyr;
  // The render table's cubic and its κ-derivative: the gradient of the values rendered.
  const double t = std::min(kappa * in.inverse_step, static_cast<double>(in.intervals));
  const int i = static_cast<int>(t);
  const double f = t - i;
  const double* c = in.table + 8 * static_cast<std::size_t>(i);
  const double td = c[0] + f * (c[1] + f * (c[2] + f * c[3]));
  const double tb = c[4] + f * (c[5] + f * (c[6] + f * c[7]));
  const double dtd = in.inverse_step * (c[1] + f * (2.0 * c[2] + f * (3.0 * c[3])));
  const double dtb = in.inverse_step * (c[5] + f * (2.0 * c[6] + f * (3.0 * c[7])));
  // u_c = G × w_c × h.
  const double zdr = r.w_d[2 * j] * hr - r.w_d[2 * j + 1] * hi;
  const double zdi = r.w_d[2 * j] * hi + r.w_d[2 * j + 1] * hr;
  const double zbr = r.w_b[2 * j] * hr - r.w_b[2 * j + 1] * hi;
  const double zbi = r.w_b[2 * j] * hi + r.w_b[2 * j + 1] * hr;
  const double gr = r.g[2 * j], gi = r.g[2 * j + 1];
  const double udr = gr * zdr - gi * zdi, udi = gr * zdi + gi * zdr;
  const double ubr = gr * zbr - gi * zbi, ubi = gr * zbi + gi * zbr;
  const double radial = in.flux_disc * dtd * udr + in.flux_bulge * dtb * ubr;
  const double shift = in.flux_disc * td * udi + in.flux_bulge * tb * ubi;
  // κ = 0 only at m = 0, where ∂κ²/∂e vanishes too.
  const double scaled = kappa > 0.0 ? radial * (0.5 / kappa) : 0.0;
  s.e1 += scaled * ((in.q_e1[0] * mx + in.q_e1[1] * my) * mx + in.q_e1[2] * my * my);
  s.e2 += scaled * ((in.q_e2[0] * mx + in.q_e2[1] * my) * mx + in.q_e2[2] * my * my);
  s.size += radial * kappa;
  s.du += shift * (in.shift_u[0] * mx + in.shift_u[1] * my);
  s.dv += shift * (in.shift_v[0] * mx + in.shift_v[1] * my);
  s.flux_disc += td * udr;
  s.flux_bulge += tb * ubr;
}

/// The portable loop.
GradientSums gradient_scalar(const GradientInputs& in);
/// The AVX2 loop (x86-64 only; call only when the CPU supports AVX2). Same sums to rounding
/// (four partial sums per accumulator instead of one).
GradientSums gradient_avx2(const GradientInputs& in);

}  // namespace lensmc::detail
