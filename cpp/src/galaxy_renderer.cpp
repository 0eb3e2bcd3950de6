#include "lensmc/galaxy_renderer.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>

#include "lensmc/errors.hpp"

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

/// Sum the model over the PSF support into the native half-spectra. Mode: 1 disc, 2 bulge,
/// 3 both with one PSF, 4 both with separate PSFs.
template <int Mode>
void accumulate(const PSFConvolver& conv, const TemplateBank& bank, const double q[3],
                const std::complex<double>* phase_x, const std::complex<double>* phase_y,
                std::complex<double>* out_disc, std::complex<double>* out_bulge) {
  // Complex products are written out on real and imaginary parts: std::complex's operator*
  // handles infinities through a library call, which would dominate this loop.
  const ModelFrequency* freq = conv.frequencies().data();
  const std::size_t count = conv.frequencies().size();
  const double* wd = reinterpret_cast<const double*>(conv.weights(0).data());
  const double* wb = reinterpret_cast<const double*>(conv.weights(1).data());
  const double* px = reinterpret_cast<const double*>(phase_x + conv.half_width());
  const double* py = reinterpret_cast<const double*>(phase_y + conv.half_width());
  const double* td = bank.coefficients(Component::disc);
  const double* tb = bank.coefficients(Component::bulge);
  const std::size_t intervals = bank.intervals();
  const double inv_step = bank.inverse_step();
  double* sd = reinterpret_cast<double*>(out_disc);
  double* sb = reinterpret_cast<double*>(out_bulge);
  const std::size_t bins = static_cast<std::size_t>(conv.bins());
  if constexpr (Mode != 2) std::fill_n(sd, 2 * bins, 0.0);
  if constexpr (Mode != 1) std::fill_n(sb, 2 * bins, 0.0);
  for (std::size_t p = 0; p < count; ++p) {
    const int ix = freq[p].mx, iy = freq[p].my;
    const double mx = ix, my = iy;
    const double kappa = std::sqrt((q[0] * mx + q[1] * my) * mx + q[2] * my * my);
    const double* ex = px + 2 * ix;
    const double* ey = py + 2 * iy;
    const double hr = ex[0] * ey[0] - ex[1] * ey[1];
    const double hi = ex[0] * ey[1] + ex[1] * ey[0];
    const std::size_t bin = 2 * static_cast<std::size_t>(freq[p].bin);
    if constexpr (Mode != 2) {
      const double v = detail::interpolate_template(td, intervals, inv_step, kappa);
      const double* w = wd + 2 * p;
      sd[bin] += v * (w[0] * hr - w[1] * hi);
      sd[bin + 1] += v * (w[0] * hi + w[1] * hr);
    }
    if constexpr (Mode != 1) {
      const double v = detail::interpolate_template(tb, intervals, inv_step, kappa);
      const double* w = (Mode == 3 ? wd : wb) + 2 * p;
      sb[bin] += v * (w[0] * hr - w[1] * hi);
      sb[bin + 1] += v * (w[0] * hi + w[1] * hr);
    }
  }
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

void GalaxyRenderer::render(const GalaxyParams& p, RenderWorkspace& ws, Components which) const {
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

  std::complex<double>* sd = ws.spectrum(0);
  std::complex<double>* sb = ws.spectrum(1);
  const int w = static_cast<int>(which);
  if (w == 1) {
    accumulate<1>(conv, *bank_, q, ws.phase_x(), ws.phase_y(), sd, sb);
  } else if (w == 2) {
    accumulate<2>(conv, *bank_, q, ws.phase_x(), ws.phase_y(), sd, sb);
  } else if (conv.separate_bulge_psf()) {
    accumulate<4>(conv, *bank_, q, ws.phase_x(), ws.phase_y(), sd, sb);
  } else {
    accumulate<3>(conv, *bank_, q, ws.phase_x(), ws.phase_y(), sd, sb);
  }
  if (w & 1) conv.inverse_fft(sd, ws.image(0));
  if (w & 2) conv.inverse_fft(sb, ws.image(1));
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
