#pragma once
// Internal: the render loop over the PSF support, in a portable scalar version and an AVX2
// version. Both do the same IEEE operations in the same order on every element (no fused
// multiply-adds, no reassociation), so they give bit-identical stamps; the AVX2 one just does
// four model frequencies at a time.

#include <cmath>
#include <cstddef>

#include "lensmc/psf_convolver.hpp"
#include "lensmc/template_bank.hpp"

namespace lensmc::detail {

/// Everything the loop reads and writes. Complex arrays are interleaved (re, im) doubles.
struct KernelInputs {
  const FrequencyRun* runs;
  std::size_t run_count;
  const double* weights_disc;   // PSF weights, run order
  const double* weights_bulge;  // may equal weights_disc
  const double* phase_x;        // e^{-2πi m x0 / N}, indexed by m (already offset to m = 0)
  const double* phase_y;
  const double* table;  // TemplateBank::render_table(): disc and bulge cubics interleaved
  int intervals;
  double inverse_step;
  double q0, q1, q2;  // κ² = q0 mx² + q1 mx my + q2 my²
  double* out_disc;   // native half-spectra, zeroed by the caller; null if not rendered
  double* out_bulge;
};

/// What one run of frequencies shares: the row's phase, the κ² coefficients along it, and
/// where its weights and native bins start.
struct RunContext {
  double eyr, eyi;  // phase of the run's my
  double a, b, c;   // κ² = (a mx + b) mx + c
  double mx0;
  const double* ex;  // phase_x at mx0
  const double* w_d;
  const double* w_b;
  double* od;
  double* ob;
};

/// The contribution of frequency j of a run, in the portable arithmetic that both kernels
/// use (the AVX2 one for the frequencies left over after its 4-wide steps).
template <bool Disc, bool Bulge>
inline void accumulate_frequency(const KernelInputs& in, const RunContext& r, int j) {
  const double mx = r.mx0 + j;
  const double kappa = std::sqrt((r.a * mx + r.b) * mx + r.c);
  const double hr = r.ex[2 * j] * r.eyr - r.ex[2 * j + 1] * r.eyi;
  const double hi = r.ex[2 * j] * r.eyi + r.ex[2 * j + 1] * r.eyr;
  double vd, vb;
  interpolate_render_table(in.table, in.intervals, in.inverse_step, kappa, vd, vb);
  if constexpr (Disc) {
    r.od[2 * j] += vd * (r.w_d[2 * j] * hr - r.w_d[2 * j + 1] * hi);
    r.od[2 * j + 1] += vd * (r.w_d[2 * j] * hi + r.w_d[2 * j + 1] * hr);
  }
  if constexpr (Bulge) {
    r.ob[2 * j] += vb * (r.w_b[2 * j] * hr - r.w_b[2 * j + 1] * hi);
    r.ob[2 * j + 1] += vb * (r.w_b[2 * j] * hi + r.w_b[2 * j + 1] * hr);
  }
}

/// The context of `run`, whose first frequency is number `p` in the weights.
inline RunContext run_context(const KernelInputs& in, const FrequencyRun& run, std::size_t p,
                              bool disc, bool bulge) {
  const double my = run.my;
  RunContext r;
  r.eyr = in.phase_y[2 * run.my];
  r.eyi = in.phase_y[2 * run.my + 1];
  r.a = in.q0;
  r.b = in.q1 * my;
  r.c = in.q2 * my * my;
  r.mx0 = run.mx0;
  r.ex = in.phase_x + 2 * run.mx0;
  r.w_d = in.weights_disc + 2 * p;
  r.w_b = in.weights_bulge + 2 * p;
  r.od = disc ? in.out_disc + 2 * static_cast<std::size_t>(run.bin0) : nullptr;
  r.ob = bulge ? in.out_bulge + 2 * static_cast<std::size_t>(run.bin0) : nullptr;
  return r;
}

/// The portable loop.
void accumulate_scalar(const KernelInputs& in);
/// The AVX2 loop (x86-64 only; call only when the CPU supports AVX2).
void accumulate_avx2(const KernelInputs& in);
/// True when this build has the AVX2 loop and the CPU runs it.
bool avx2_available();

}  // namespace lensmc::detail
