#include "lensmc/galaxy_renderer.hpp"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstring>

#include "lensmc/errors.hpp"
#include "gradient_kernel.hpp"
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

/// The phases of the galaxy's position: nominal centre plus the offset mapped to pixels by
/// J^{-1} (`inverse`, row-major).
void fill_phases(const GalaxyParams& p, const double* inverse, double offset_u, double offset_v,
                 int n, int half, RenderWorkspace& ws) {
  const double du = p.du + offset_u, dv = p.dv + offset_v;
  const double centre = n / 2;
  const double x0 = centre + inverse[0] * du + inverse[1] * dv;
  const double y0 = centre + inverse[2] * du + inverse[3] * dv;
  fill_phase(ws.phase_x(), half, n, x0);
  fill_phase(ws.phase_y(), half, n, y0);
}

/// B = A M² Aᵀ (A = J⁻¹, row-major) for the symmetric M² = [[m11, m12], [m12, m22]], as
/// (b11, b12, b22).
void sandwich(const double* a, double m11, double m12, double m22, double* b) {
  const double am11 = a[0] * m11 + a[1] * m12, am12 = a[0] * m12 + a[1] * m22;
  const double am21 = a[2] * m11 + a[3] * m12, am22 = a[2] * m12 + a[3] * m22;
  b[0] = am11 * a[0] + am12 * a[1];
  b[1] = am11 * a[2] + am12 * a[3];
  b[2] = am21 * a[2] + am22 * a[3];
}

/// κ² = (2π r_e / N)² mᵀ B m with B = J⁻¹ M² J⁻ᵀ, where r_e M maps the unit circle onto the
/// ellipse on the tangent plane (eigenvalues 1 and (1-|e|)/(1+|e|): semi-major axis r_e),
/// as q with κ² = q0 mx² + q1 mx my + q2 my².
void kappa_coefficients(const GalaxyParams& p, const double* inverse, int n, double* q) {
  const double e = std::hypot(p.e1, p.e2);
  const double g = 1.0 / ((1.0 + e) * (1.0 + e));
  const double m11 = g * ((1.0 + p.e1) * (1.0 + p.e1) + p.e2 * p.e2);
  const double m12 = g * 2.0 * p.e2;
  const double m22 = g * ((1.0 - p.e1) * (1.0 - p.e1) + p.e2 * p.e2);
  double b[3];
  sandwich(inverse, m11, m12, m22, b);
  const double s = (2.0 * kPi * p.re / n) * (2.0 * kPi * p.re / n);
  q[0] = s * b[0];
  q[1] = 2.0 * s * b[1];
  q[2] = s * b[2];
}

/// ∂κ²/∂e1 and ∂κ²/∂e2 in the form of kappa_coefficients. At |e| = 0, where |e| has a cone
/// point, its derivative is taken as 0: the mean of the one-sided slopes, which is what
/// central differences converge to.
void kappa_shape_derivatives(const GalaxyParams& p, const double* inverse, int n, double* q_e1,
                             double* q_e2) {
  const double e = std::hypot(p.e1, p.e2);
  const double g = 1.0 / ((1.0 + e) * (1.0 + e));
  const double dg = -2.0 / ((1.0 + e) * (1.0 + e) * (1.0 + e));  // dg/d|e|
  const double de1 = e > 0.0 ? p.e1 / e : 0.0, de2 = e > 0.0 ? p.e2 / e : 0.0;
  const double plus = (1.0 + p.e1) * (1.0 + p.e1) + p.e2 * p.e2;
  const double minus = (1.0 - p.e1) * (1.0 - p.e1) + p.e2 * p.e2;
  const double s = (2.0 * kPi * p.re / n) * (2.0 * kPi * p.re / n);
  double b[3];
  sandwich(inverse, dg * de1 * plus + g * 2.0 * (1.0 + p.e1), dg * de1 * 2.0 * p.e2,
           dg * de1 * minus - g * 2.0 * (1.0 - p.e1), b);
  q_e1[0] = s * b[0];
  q_e1[1] = 2.0 * s * b[1];
  q_e1[2] = s * b[2];
  sandwich(inverse, dg * de2 * plus + g * 2.0 * p.e2, dg * de2 * 2.0 * p.e2 + 2.0 * g,
           dg * de2 * minus + g * 2.0 * p.e2, b);
  q_e2[0] = s * b[0];
  q_e2[1] = 2.0 * s * b[1];
  q_e2[2] = s * b[2];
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

void GalaxyRenderer::check_params(const GalaxyParams& p, const RenderWorkspace& ws) const {
  detail::require(ws.stamp_size() == convolver_->stamp_size(), "workspace",
                  "was made for another stamp size");
  const double e = std::hypot(p.e1, p.e2);
  detail::require(std::isfinite(e) && e < 1.0 && std::isfinite(p.re) && p.re >= 0.0 &&
                      std::isfinite(p.du) && std::isfinite(p.dv),
                  "params", "need finite values with |e| < 1 and re >= 0");
}

void GalaxyRenderer::render_spectrum(const GalaxyParams& p, RenderWorkspace& ws,
                                     Components which) const {
  const GalaxyRenderer* self = this;
  RenderWorkspace* workspace = &ws;
  render_spectra(p, &self, &workspace, 1, which);
}

void GalaxyRenderer::render_spectra(const GalaxyParams& p, const GalaxyRenderer* const* renderers,
                                    RenderWorkspace* const* workspaces, int count,
                                    Components which) {
  detail::require(count >= 1, "count", "must be at least 1");
  const GalaxyRenderer& first = *renderers[0];
  const PSFConvolver& conv = *first.convolver_;
  const int n = conv.stamp_size();
  for (int e = 0; e < count; ++e) {
    renderers[e]->check_params(p, *workspaces[e]);
    detail::require(renderers[e]->stamp_size() == n &&
                        renderers[e]->convolver_->frequency_count() == conv.frequency_count(),
                    "renderers", "must share the stamp size and the PSF support");
  }
  const int half = conv.half_width();
  // κ depends on the shape, the size and the Jacobian, which the renderers share: the
  // first one's coefficients serve all. Each renderer's own phases place the galaxy.
  double q[3];
  kappa_coefficients(p, first.inverse_, n, q);

  const int w = static_cast<int>(which);
  const std::size_t bins = static_cast<std::size_t>(conv.bins());
  detail::KernelInputs in;
  in.runs = conv.runs().data();
  in.run_count = conv.runs().size();
  in.weights_disc = reinterpret_cast<const double*>(conv.weights(0).data());
  in.weights_bulge = reinterpret_cast<const double*>(conv.weights(1).data());
  in.table = first.bank_->render_table();
  in.intervals = first.bank_->render_intervals();
  in.inverse_step = first.bank_->render_inverse_step();
  in.q0 = q[0];
  in.q1 = q[1];
  in.q2 = q[2];
  for (int start = 0; start < count; start += detail::kMaxSharedExposures) {
    in.exposures = std::min(count - start, detail::kMaxSharedExposures);
    for (int k = 0; k < in.exposures; ++k) {
      const GalaxyRenderer& r = *renderers[start + k];
      RenderWorkspace& ws = *workspaces[start + k];
      fill_phases(p, r.inverse_, r.offset_u_, r.offset_v_, n, half, ws);
      in.phase_x[k] = reinterpret_cast<const double*>(ws.phase_x() + half);
      in.phase_y[k] = reinterpret_cast<const double*>(ws.phase_y() + half);
      in.out_disc[k] = (w & 1) ? reinterpret_cast<double*>(ws.spectrum(0)) : nullptr;
      in.out_bulge[k] = (w & 2) ? reinterpret_cast<double*>(ws.spectrum(1)) : nullptr;
      if (in.out_disc[k]) std::fill_n(in.out_disc[k], 2 * bins, 0.0);
      if (in.out_bulge[k]) std::fill_n(in.out_bulge[k], 2 * bins, 0.0);
    }
    if (detail::active_kernel() == detail::Kernel::avx2) {
      detail::accumulate_avx2(in);
    } else {
      detail::accumulate_scalar(in);
    }
  }
}

void GalaxyRenderer::residual_gradient(const GalaxyParams& p, RenderWorkspace& ws,
                                       const std::complex<double>* adjoint, double flux_disc,
                                       double flux_bulge, double* gradient) const {
  const PSFConvolver& conv = *convolver_;
  const int n = conv.stamp_size();
  check_params(p, ws);
  const int half = conv.half_width();
  fill_phases(p, inverse_, offset_u_, offset_v_, n, half, ws);

  detail::GradientInputs in;
  in.runs = conv.runs().data();
  in.run_count = conv.runs().size();
  in.weights_disc = reinterpret_cast<const double*>(conv.weights(0).data());
  in.weights_bulge = reinterpret_cast<const double*>(conv.weights(1).data());
  in.phase_x = reinterpret_cast<const double*>(ws.phase_x() + half);
  in.phase_y = reinterpret_cast<const double*>(ws.phase_y() + half);
  in.table = bank_->render_table();
  in.intervals = bank_->render_intervals();
  in.inverse_step = bank_->render_inverse_step();
  kappa_coefficients(p, inverse_, n, in.q);
  kappa_shape_derivatives(p, inverse_, n, in.q_e1, in.q_e2);
  // x0 = N/2 + a0 du + a1 dv, y0 = N/2 + a2 du + a3 dv.
  in.shift_u[0] = inverse_[0];
  in.shift_u[1] = inverse_[2];
  in.shift_v[0] = inverse_[1];
  in.shift_v[1] = inverse_[3];
  in.adjoint = reinterpret_cast<const double*>(adjoint);
  in.flux_disc = flux_disc;
  in.flux_bulge = flux_bulge;
  const detail::GradientSums sums = detail::active_kernel() == detail::Kernel::avx2
                                        ? detail::gradient_avx2(in)
                                        : detail::gradient_scalar(in);
  const double shift = 2.0 * kPi / n;
  gradient[0] = sums.e1;
  gradient[1] = sums.e2;
  // κ = r_e σ(m): ∂κ/∂r_e = κ / r_e. At r_e = 0 every κ is 0, where T' = 0.
  gradient[2] = p.re > 0.0 ? sums.size / p.re : 0.0;
  gradient[3] = shift * sums.du;
  gradient[4] = shift * sums.dv;
  gradient[5] = sums.flux_disc;
  gradient[6] = sums.flux_bulge;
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
