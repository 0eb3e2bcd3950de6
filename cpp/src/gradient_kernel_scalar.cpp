#include <algorithm>
#include <cmath>

#include "gradient_kernel.hpp"

namespace lensmc::detail {

GradientSums gradient_scalar(const GradientInputs& in) {
  GradientSums s;
  const bool shared_psf = in.weights_bulge == in.weights_disc;
  const double top = static_cast<double>(in.intervals);
  std::size_t p = 0;
  for (std::size_t r = 0; r < in.run_count; ++r) {
    const FrequencyRun& run = in.runs[r];
    const double my = run.my;
    const double eyr = in.phase_y[2 * run.my], eyi = in.phase_y[2 * run.my + 1];
    const double* ex = in.phase_x + 2 * run.mx0;
    const double* wd = in.weights_disc + 2 * p;
    const double* wb = in.weights_bulge + 2 * p;
    const double* g = in.adjoint + 2 * static_cast<std::size_t>(run.bin0);
    for (int j = 0; j < run.length; ++j) {
      const double mx = run.mx0 + j;
      const double kappa = std::sqrt((in.q[0] * mx + in.q[1] * my) * mx + in.q[2] * my * my);
      const double hr = ex[2 * j] * eyr - ex[2 * j + 1] * eyi;
      const double hi = ex[2 * j] * eyi + ex[2 * j + 1] * eyr;
      // The render table's cubic and its κ-derivative: the gradient of the values rendered.
      const double t = std::min(kappa * in.inverse_step, top);
      const int i = static_cast<int>(t);
      const double f = t - i;
      const double* c = in.table + 8 * static_cast<std::size_t>(i);
      const double td = c[0] + f * (c[1] + f * (c[2] + f * c[3]));
      const double tb = c[4] + f * (c[5] + f * (c[6] + f * c[7]));
      const double dtd = in.inverse_step * (c[1] + f * (2.0 * c[2] + f * 3.0 * c[3]));
      const double dtb = in.inverse_step * (c[5] + f * (2.0 * c[6] + f * 3.0 * c[7]));
      // u_c = G × w_c × h.
      const double zdr = wd[2 * j] * hr - wd[2 * j + 1] * hi;
      const double zdi = wd[2 * j] * hi + wd[2 * j + 1] * hr;
      double zbr = zdr, zbi = zdi;
      if (!shared_psf) {
        zbr = wb[2 * j] * hr - wb[2 * j + 1] * hi;
        zbi = wb[2 * j] * hi + wb[2 * j + 1] * hr;
      }
      const double gr = g[2 * j], gi = g[2 * j + 1];
      const double udr = gr * zdr - gi * zdi, udi = gr * zdi + gi * zdr;
      const double ubr = gr * zbr - gi * zbi, ubi = gr * zbi + gi * zbr;
      const double radial = in.flux_disc * dtd * udr + in.flux_bulge * dtb * ubr;
      const double shift = in.flux_disc * td * udi + in.flux_bulge * tb * ubi;
      // κ = 0 only at m = 0, where ∂κ²/∂e vanishes too.
      const double half_inverse = kappa > 0.0 ? 0.5 / kappa : 0.0;
      const double re = radial * half_inverse;
      s.e1 += re * ((in.q_e1[0] * mx + in.q_e1[1] * my) * mx + in.q_e1[2] * my * my);
      s.e2 += re * ((in.q_e2[0] * mx + in.q_e2[1] * my) * mx + in.q_e2[2] * my * my);
      s.size += radial * kappa;
      s.du += shift * (in.shift_u[0] * mx + in.shift_u[1] * my);
      s.dv += shift * (in.shift_v[0] * mx + in.shift_v[1] * my);
      s.flux_disc += td * udr;
      s.flux_bulge += tb * ubr;
    }
    p += static_cast<std::size_t>(run.length);
  }
  return s;
}

}  // namespace lensmc::detail
