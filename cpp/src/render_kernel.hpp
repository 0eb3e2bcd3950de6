#pragma once
// Internal: the render loop over the PSF support, in a portable scalar version and an AVX2
// version. Both do the same IEEE operations in the same order on every element (no fused
// multiply-adds, no reassociation), so they give bit-identical stamps; the AVX2 one just does
// four model frequencies at a time.

#include <cstddef>

#include "lensmc/psf_convolver.hpp"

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

/// The portable loop.
void accumulate_scalar(const KernelInputs& in);
/// The AVX2 loop (x86-64 only; call only when the CPU supports AVX2).
void accumulate_avx2(const KernelInputs& in);
/// True when this build has the AVX2 loop and the CPU runs it.
bool avx2_available();

}  // namespace lensmc::detail
