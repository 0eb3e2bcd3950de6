#include "render_kernel.hpp"

#include <cmath>

#include "lensmc/template_bank.hpp"

namespace lensmc::detail {

namespace {

template <bool Disc, bool Bulge>
void run_loop(const KernelInputs& in) {
  const double* wd = in.weights_disc;
  const double* wb = in.weights_bulge;
  std::size_t p = 0;
  for (std::size_t r = 0; r < in.run_count; ++r) {
    const FrequencyRun& run = in.runs[r];
    const double my = run.my;
    const double eyr = in.phase_y[2 * run.my], eyi = in.phase_y[2 * run.my + 1];
    // κ² = q0 mx² + q1 mx my + q2 my² = (q0 mx + b) mx + c along the run.
    const double a = in.q0, b = in.q1 * my, c = in.q2 * my * my;
    const double* ex = in.phase_x + 2 * run.mx0;
    const double* w_d = wd + 2 * p;
    const double* w_b = wb + 2 * p;
    double* od = in.out_disc + 2 * static_cast<std::size_t>(run.bin0) * Disc;
    double* ob = in.out_bulge + 2 * static_cast<std::size_t>(run.bin0) * Bulge;
    const double mx0 = run.mx0;
    for (int j = 0; j < run.length; ++j) {
      const double mx = mx0 + j;
      const double kappa = std::sqrt((a * mx + b) * mx + c);
      const double hr = ex[2 * j] * eyr - ex[2 * j + 1] * eyi;
      const double hi = ex[2 * j] * eyi + ex[2 * j + 1] * eyr;
      double vd, vb;
      interpolate_render_table(in.table, in.intervals, in.inverse_step, kappa, vd, vb);
      if constexpr (Disc) {
        od[2 * j] += vd * (w_d[2 * j] * hr - w_d[2 * j + 1] * hi);
        od[2 * j + 1] += vd * (w_d[2 * j] * hi + w_d[2 * j + 1] * hr);
      }
      if constexpr (Bulge) {
        ob[2 * j] += vb * (w_b[2 * j] * hr - w_b[2 * j + 1] * hi);
        ob[2 * j + 1] += vb * (w_b[2 * j] * hi + w_b[2 * j + 1] * hr);
      }
    }
    p += static_cast<std::size_t>(run.length);
  }
}

}  // namespace

void accumulate_scalar(const KernelInputs& in) {
  if (in.out_disc && in.out_bulge) {
    run_loop<true, true>(in);
  } else if (in.out_disc) {
    run_loop<true, false>(in);
  } else if (in.out_bulge) {
    run_loop<false, true>(in);
  }
}

}  // namespace lensmc::detail
