#include "lensmc/galaxy_renderer.hpp"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstring>

#include "lensmc/errors.hpp"
#include "render_kernel.hpp"

namespace lensmc {

namespace {

constexpr double kPi = 3.14159265358979323846;

/// phase[m + H] = e^{-2πi m x0 / N} for m ∈ [-H, H], by recurrence from m = 0 outwards,
/// re-seeded exactly every 32 steps so the rounding error stays ~1e-15.
void fill_phase(std::complex<double>* phase, int half, int n, double x0) {
  const double omega = -2.0 * kPi * x0 / n;
  const std::complex<double> step = std::polar(1.0, omega);
  std::complex<double> value(1.0, 0.0);
  phase[half] = value;
  for (int m = 1; m <= half; ++m) {
    value = (m % 32 == 0) ? std::polar(1.0, omega * m) : value * step;
    phase[half + m] = value;
    phase[half - m] = std::conj(value);
  }
}

std::atomic<int>& kernel_choice() {
  static std::atomic<int> choice{static_cast<int>(detail::Kernel::automatic)};
  return choice;
}

}  // namespace

void Jacobian::validate() const {
  detail::require(std::isfinite(dudx) && std::isfinite(dudy) && std::isfinite(dvdx) &&
                      std::isfinite(dvdy),
                  "jacobian", "entries must be finite");
  const double scale = std::max({std::abs(dudx), std::abs(dudy), std::abs(dvdx), std::abs(dvdy)});
  detail::require(scale > 0 && std::abs(determinant()) > 1e-6 * scale * scale, "jacobian",
                  "is singular or nearly so (|det| <= 1e-6 max|J|^2)");
}

GalaxyRenderer::GalaxyRenderer(std::shared_ptr<const TemplateBank> bank,
                               std::shared_ptr<const PSFConvolver> convolver,
                               const Jacobian& jacobian, double offset_u, double offset_v)
    : bank_(std::move(bank)),
      convolver_(std::move(convolver)),
      jacobian_(jacobian),
      offset_u_(offset_u),
      offset_v_(offset_v) {
  detail::require(bank_ != nullptr, "bank", "must not be null");
  detail::require(convolver_ != nullptr, "convolver", "must not be null");
  jacobian_.validate();
  detail::require(std::isfinite(offset_u) && std::isfinite(offset_v), "offset",
                  "astrometric offsets must be finite");
  const double det = jacobian_.determinant();
  inverse_[0] = jacobian_.dvdy / det;
  inverse_[1] = -jacobian_.dudy / det;
  inverse_[2] = -jacobian_.dvdx / det;
  inverse_[3] = jacobian_.dudx / det;
}

void GalaxyRenderer::render_spectrum(const GalaxyParams& p, RenderWorkspace& ws,
                                     Components which) const {
  const PSFConvolver& conv = *convolver_;
  const int n = conv.stamp_size();
  detail::require(ws.stamp_size() == n, "workspace", "was made for another stamp size");
  const double e = std::hypot(p.e1, p.e2);
  detail::require(std::isfinite(e) && e < 1.0 && std::isfinite(p.re) && p.re >= 0.0 &&
                      std::isfinite(p.du) && std::isfinite(p.dv),
                  "params", "need finite values with |e| < 1 and re >= 0");

  // Position: nominal centre plus the offset mapped to pixels by J^{-1}.
  const double du = p.du + offset_u_, dv = p.dv + offset_v_;
  const double centre = n / 2;
  const double x0 = centre + inverse_[0] * du + inverse_[1] * dv;
  const double y0 = centre + inverse_[2] * du + inverse_[3] * dv;
  const int half = conv.half_width();
  fill_phase(ws.phase_x(), half, n, x0);
  fill_phase(ws.phase_y(), half, n, y0);

  // κ² = (2π r_e / N)² mᵀ B m with B = J⁻¹ M² J⁻ᵀ, where r_e M maps the unit circle onto the
  // ellipse on the tangent plane (eigenvalues 1 and (1-|e|)/(1+|e|): semi-major axis r_e).
  const double g = 1.0 / ((1.0 + e) * (1.0 + e));
  const double m11 = g * ((1.0 + p.e1) * (1.0 + p.e1) + p.e2 * p.e2);
  const double m12 = g * 2.0 * p.e2;
  const double m22 = g * ((1.0 - p.e1) * (1.0 - p.e1) + p.e2 * p.e2);
  const double* a = inverse_;  // B = A M² Aᵀ with A = J⁻¹
  const double am11 = a[0] * m11 + a[1] * m12, am12 = a[0] * m12 + a[1] * m22;
  const double am21 = a[2] * m11 + a[3] * m12, am22 = a[2] * m12 + a[3] * m22;
  const double b11 = am11 * a[0] + am12 * a[1];
  const double b12 = am11 * a[2] + am12 * a[3];
  const double b22 = am21 * a[2] + am22 * a[3];
  const double s = (2.0 * kPi * p.re / n) * (2.0 * kPi * p.re / n);
  const double q[3] = {s * b11, 2.0 * s * b12, s * b22};


  const int w = static_cast<int>(which);
  const std::size_t bins = static_cast<std::size_t>(conv.bins());
  detail::KernelInputs in;
  in.runs = conv.runs().data();
  in.run_count = conv.runs().size();
  in.weights_disc = reinterpret_cast<const double*>(conv.weights(0).data());
  in.weights_bulge = reinterpret_cast<const double*>(conv.weights(1).data());
  in.phase_x = reinterpret_cast<const double*>(ws.phase_x() + half);
  in.phase_y = reinterpret_cast<const double*>(ws.phase_y() + half);
  in.table = bank_->render_table();
  in.intervals = bank_->render_intervals();
  in.inverse_step = bank_->render_inverse_step();
  in.q0 = q[0];
  in.q1 = q[1];
  in.q2 = q[2];
  in.out_disc = (w & 1) ? reinterpret_cast<double*>(ws.spectrum(0)) : nullptr;
  in.out_bulge = (w & 2) ? reinterpret_cast<double*>(ws.spectrum(1)) : nullptr;
  if (in.out_disc) std::fill_n(in.out_disc, 2 * bins, 0.0);
  if (in.out_bulge) std::fill_n(in.out_bulge, 2 * bins, 0.0);
  if (detail::active_kernel() == detail::Kernel::avx2) {
    detail::accumulate_avx2(in);
  } else {
    detail::accumulate_scalar(in);
  }
}

void GalaxyRenderer::render(const GalaxyParams& p, RenderWorkspace& ws, Components which) const {
  render_spectrum(p, ws, which);
  const int w = static_cast<int>(which);
  if (w & 1) convolver_->inverse_fft(ws.spectrum(0), ws.image(0));
  if (w & 2) convolver_->inverse_fft(ws.spectrum(1), ws.image(1));
}

void GalaxyRenderer::render(const GalaxyParams& p, RenderWorkspace& ws, double* disc,
                            double* bulge) const {
  const int which = (disc ? 1 : 0) | (bulge ? 2 : 0);
  if (which == 0) return;
  render(p, ws, static_cast<Components>(which));
  const std::size_t pixels = static_cast<std::size_t>(stamp_size()) * stamp_size();
  if (disc) std::memcpy(disc, ws.image(0), pixels * sizeof(double));
  if (bulge) std::memcpy(bulge, ws.image(1), pixels * sizeof(double));
}

}  // namespace lensmc

namespace lensmc::detail {

void force_kernel(Kernel kernel) {
  require(kernel != Kernel::avx2 || avx2_available(), "kernel", "AVX2 is not available here");
  kernel_choice().store(static_cast<int>(kernel));
}

Kernel active_kernel() {
  const auto choice = static_cast<Kernel>(kernel_choice().load(std::memory_order_relaxed));
  if (choice != Kernel::automatic) return choice;
  static const Kernel best = avx2_available() ? Kernel::avx2 : Kernel::scalar;
  return best;
}

}  // namespace lensmc::detail
