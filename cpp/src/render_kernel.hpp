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

/// Most exposures one pass of the loop renders at once (see KernelInputs::exposures).
inline constexpr int kMaxSharedExposures = 4;

/// Everything the loop reads and writes. Complex arrays are interleaved (re, im) doubles.
///
/// One pass renders `exposures` spectra that share the PSF weights and the κ² coefficients
/// (exposures with the same PSF transform and Jacobian, which differ only in the galaxy's
/// position, i.e. the phases): κ and the template values are computed once per frequency
/// and applied to each exposure's phase, with the same operations per output element as a
/// pass of its own, so the spectra are bit-identical to rendering the exposures one by one.
struct KernelInputs {
  const FrequencyRun* runs;
  std::size_t run_count;
  const double* weights_disc;   // PSF weights, run order
  const double* weights_bulge;  // may equal weights_disc
  int exposures = 1;            // 1 .. kMaxSharedExposures
  // e^{-2πi m x0 / N} per exposure, indexed by m (already offset to m = 0)
  const double* phase_x[kMaxSharedExposures];
  const double* phase_y[kMaxSharedExposures];
  const double* table;  // TemplateBank::render_table(): disc and bulge cubics interleaved
  int intervals;
  double inverse_step;
  double q0, q1, q2;  // κ² = q0 mx² + q1 mx my + q2 my²
  // Native half-spectra per exposure, zeroed by the caller; null (for every exposure) if the
  // component is not rendered.
  double* out_disc[kMaxSharedExposures];
  double* out_bulge[kMaxSharedExposures];
};

/// What one run of frequencies shares: the row's phase (per exposure), the κ² coefficients
/// along it, and where its weights and native bins start.
struct RunContext {
  double eyr[kMaxSharedExposures], eyi[kMaxSharedExposures];  // phase of the run's my
  double a, b, c;   // κ² = (a mx + b) mx + c
  double mx0;
  const double* ex[kMaxSharedExposures];  // phase_x at mx0
  const double* w_d;
  const double* w_b;
  double* od[kMaxSharedExposures];
  double* ob[kMaxSharedExposures];
};

/// The contribution of frequency j of a run to `Count` exposures, in the portable arithmetic
/// that both kernels use (the AVX2 one for the frequencies left over after its 4-wide steps).
template <bool Disc, bool Bulge, int Count>
inline void accumulate_frequency(const KernelInputs& in, const RunContext& r, int j) {
  const double mx = r.mx0 + j;
  const double kappa = std::sqrt((r.a * mx + r.b) * mx + r.c);
  double vd, vb;
  interpolate_render_table(in.table, in.intervals, in.inverse_step, kappa, vd, vb);
  for (int e = 0; e < Count; ++e) {
    const double hr = r.ex[e][2 * j] * r.eyr[e] - r.ex[e][2 * j + 1] * r.eyi[e];
    const double hi = r.ex[e][2 * j] * r.eyi[e] + r.ex[e][2 * j + 1] * r.eyr[e];
    if constexpr (Disc) {
      r.od[e][2 * j] += vd * (r.w_d[2 * j] * hr - r.w_d[2 * j + 1] * hi);
      r.od[e][2 * j + 1] += vd * (r.w_d[2 * j] * hi + r.w_d[2 * j + 1] * hr);
    }
    if constexpr (Bulge) {
      r.ob[e][2 * j] += vb * (r.w_b[2 * j] * hr - r.w_b[2 * j + 1] * hi);
      r.ob[e][2 * j + 1] += vb * (r.w_b[2 * j] * hi + r.w_b[2 * j + 1] * hr);
    }
  }
}

/// The context of `run` for its `Count` exposures, whose first frequency is number `p` in
/// the weights. (Count is a template argument so that a single exposure pays nothing for
/// the others' slots: this runs once per run, hundreds of times per render.)
template <int Count>
inline RunContext run_context(const KernelInputs& in, const FrequencyRun& run, std::size_t p,
                              bool disc, bool bulge) {
  const double my = run.my;
  RunContext r;
  for (int e = 0; e < Count; ++e) {
    r.eyr[e] = in.phase_y[e][2 * run.my];
    r.eyi[e] = in.phase_y[e][2 * run.my + 1];
    r.ex[e] = in.phase_x[e] + 2 * run.mx0;
    r.od[e] = disc ? in.out_disc[e] + 2 * static_cast<std::size_t>(run.bin0) : nullptr;
    r.ob[e] = bulge ? in.out_bulge[e] + 2 * static_cast<std::size_t>(run.bin0) : nullptr;
  }
  r.a = in.q0;
  r.b = in.q1 * my;
  r.c = in.q2 * my * my;
  r.mx0 = run.mx0;
  r.w_d = in.weights_disc + 2 * p;
  r.w_b = in.weights_bulge + 2 * p;
  return r;
}

/// Run `Loop<Disc, Bulge, Count>::run(in)` for the components and exposure count of `in`
/// (the dispatch both kernels share).
template <template <bool, bool, int> class Loop, bool Disc, bool Bulge>
inline void dispatch_count(const KernelInputs& in) {
  switch (in.exposures) {
    case 1: Loop<Disc, Bulge, 1>::run(in); break;
    case 2: Loop<Disc, Bulge, 2>::run(in); break;
    case 3: Loop<Disc, Bulge, 3>::run(in); break;
    default: Loop<Disc, Bulge, 4>::run(in); break;
  }
}

template <template <bool, bool, int> class Loop>
inline void dispatch(const KernelInputs& in) {
  const bool disc = in.out_disc[0] != nullptr, bulge = in.out_bulge[0] != nullptr;
  if (disc && bulge) {
    dispatch_count<Loop, true, true>(in);
  } else if (disc) {
    dispatch_count<Loop, true, false>(in);
  } else if (bulge) {
    dispatch_count<Loop, false, true>(in);
  }
}

/// The portable loop.
void accumulate_scalar(const KernelInputs& in);
/// The AVX2 loop (x86-64 only; call only when the CPU supports AVX2).
void accumulate_avx2(const KernelInputs& in);
/// True when this build has the AVX2 loop and the CPU runs it.
bool avx2_available();

}  // namespace lensmc::detail
