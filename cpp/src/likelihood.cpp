#include "lensmc/likelihood.hpp"

#include <Eigen/Core>

#include <algorithm>
#include <cmath>
#include <complex>
#include <limits>
#include <string>

#include "fftw_plans.hpp"
#include "lensmc/errors.hpp"

namespace lensmc {

namespace {

using ConstArray = Eigen::Map<const Eigen::ArrayXd>;

std::string field(std::size_t e, const char* name) {
  return "exposures[" + std::to_string(e) + "]." + name;
}

/// The half-spectrum D̂ of the weighted data, normalised like the renderer's spectra
/// (wd(x) = Σ_k D̂(k) e^{2πi k·x/N}), and the Parseval factors: Σ_x a(x) b(x) is
/// Σ over the half-spectrum of c_k Re(A conj B), c_k = N² on the kx = 0 and kx = N/2
/// columns (each holds both k and -k) and 2 N² elsewhere (-k is in the other half).
void set_up_fourier_sums(std::size_t n, const std::vector<double>& wd, std::vector<double>& dhat,
                         std::vector<double>& parseval) {
  const std::size_t columns = n / 2 + 1, bins = n * columns;
  auto* image = static_cast<double*>(fftw_malloc(sizeof(double) * n * n));
  auto* spectrum = static_cast<fftw_complex*>(fftw_malloc(sizeof(fftw_complex) * bins));
  if (!image || !spectrum) {
    fftw_free(image);
    fftw_free(spectrum);
    throw Error("out of memory for the data transform");
  }
  std::copy(wd.begin(), wd.end(), image);
  fftw_execute_dft_r2c(detail::forward_real_plan(static_cast<int>(n)), image, spectrum);
  const double norm = 1.0 / (static_cast<double>(n) * n);
  dhat.resize(2 * bins);
  parseval.resize(2 * bins);
  for (std::size_t b = 0; b < bins; ++b) {
    dhat[2 * b] = spectrum[b][0] * norm;
    dhat[2 * b + 1] = spectrum[b][1] * norm;
    const std::size_t kx = b % columns;
    const bool self_paired = kx == 0 || (n % 2 == 0 && kx == n / 2);
    parseval[2 * b] = parseval[2 * b + 1] = (self_paired ? 1.0 : 2.0) * n * n;
  }
  fftw_free(image);
  fftw_free(spectrum);
}


/// The adjoint of an exposure with uniform weight w: G = c conj(D̂ - w M̂) from the model's
/// half-spectrum M̂ = a X + b Y (interleaved; `out` may be `x`, and `y` null when b = 0).
void uniform_adjoint(const std::vector<double>& dhat, const std::vector<double>& parseval,
                     double w, double a, const double* x, double b, const double* y,
                     double* out) {
  for (std::size_t i = 0; i < dhat.size(); i += 2) {
    const double mr = y ? a * x[i] + b * y[i] : a * x[i];
    const double mi = y ? a * x[i + 1] + b * y[i + 1] : a * x[i + 1];
    out[i] = parseval[i] * (dhat[i] - w * mr);
    out[i + 1] = -parseval[i + 1] * (dhat[i + 1] - w * mi);
  }
}

/// The adjoint of a masked exposure from the weighted residual R = W D - W M, held in
/// `residual` (N × N, FFTW-aligned): its transform into `spectrum` (N × (N/2+1), aligned),
/// then G = c conj(R̂) in place. FFTW's unnormalised forward transform is N² R̂, and the
/// Parseval factor c is N² or 2 N², so G is conj(FFT R) on the self-paired columns and
/// twice that elsewhere.
void masked_adjoint(int n, double* residual, std::complex<double>* spectrum) {
  fftw_execute_dft_r2c(detail::forward_real_plan(n), residual,
                       reinterpret_cast<fftw_complex*>(spectrum));
  const int columns = n / 2 + 1;
  for (int ky = 0; ky < n; ++ky) {
    std::complex<double>* row = spectrum + static_cast<std::size_t>(ky) * columns;
    for (int kx = 0; kx < columns; ++kx) {
      const bool self_paired = kx == 0 || (n % 2 == 0 && kx == n / 2);
      row[kx] = (self_paired ? 1.0 : 2.0) * std::conj(row[kx]);
    }
  }
}

/// Largest group of exposures rendered in one pass.
constexpr std::size_t detail_max_group = 4;

/// Jacobians equal to within 1e-8 of their largest entry: the same local map up to the
/// noise of fitting it from a WCS (at RA ~ 150 deg a double holds a position to ~1e-10",
/// so dithered exposures of one WCS give Jacobians that differ at ~1e-9 relative). A shared
/// render pass uses the first one's: κ then differs from an exposure's own by < 1e-8
/// relative, far below the template table's interpolation error; with equal Jacobians the
/// shared pass is bit-identical to separate ones.
bool same_jacobian(const Jacobian& a, const Jacobian& b) {
  const double scale = std::max({std::abs(a.dudx), std::abs(a.dudy), std::abs(a.dvdx),
                                 std::abs(a.dvdy)});
  const double tol = 1e-8 * scale;
  return std::abs(a.dudx - b.dudx) <= tol && std::abs(a.dudy - b.dudy) <= tol &&
         std::abs(a.dvdx - b.dvdx) <= tol && std::abs(a.dvdy - b.dvdy) <= tol;
}

/// Keep a gradient only when it and the value are all finite; otherwise every entry is NaN.
void finish_gradient(double value, double* gradient, std::size_t size) {
  bool finite = std::isfinite(value);
  for (std::size_t i = 0; i < size && finite; ++i) finite = std::isfinite(gradient[i]);
  if (!finite) std::fill_n(gradient, size, std::numeric_limits<double>::quiet_NaN());
}
}  // namespace

void Prior::validate() const {
  using detail::require;
  require(std::isfinite(e_max) && e_max > 0 && e_max < 1, "prior.e_max", "must be in (0, 1)");
  require(std::isfinite(re_min) && re_min >= 0, "prior.re_min", "must be finite and >= 0");
  require(std::isfinite(re_max) && re_max > re_min, "prior.re_max", "must exceed re_min");
  require(std::isfinite(offset_max) && offset_max > 0, "prior.offset_max", "must be positive");
  require(std::isfinite(flux_min), "prior.flux_min", "must be finite");
}

LikelihoodWorkspace::LikelihoodWorkspace(const Likelihood& likelihood) {
  for (int e = 0; e < likelihood.exposures(); ++e) {
    const ExposureStamp& x = likelihood.exposure(e);
    render_.push_back(std::make_unique<RenderWorkspace>(*x.convolver));
    model_.emplace_back(x.data.size(), 0.0);
    spectrum_.emplace_back(2 * static_cast<std::size_t>(x.convolver->bins()), 0.0);
  }
}

Likelihood::Likelihood(std::shared_ptr<const TemplateBank> bank,
                       std::vector<ExposureStamp> exposures, const Prior& prior,
                       bool fourier_sums)
    : bank_(std::move(bank)), exposures_(std::move(exposures)), prior_(prior) {
  using detail::require;
  require(bank_ != nullptr, "bank", "must not be null");
  require(!exposures_.empty(), "exposures", "need at least one exposure");
  prior_.validate();
  objects_ = static_cast<int>(exposures_[0].positions.size());
  require(objects_ >= 1, "exposures[0].positions", "need at least one object position");
  for (std::size_t e = 0; e < exposures_.size(); ++e) {
    ExposureStamp& x = exposures_[e];
    require(x.convolver != nullptr, field(e, "convolver").c_str(), "must not be null");
    const std::size_t n = static_cast<std::size_t>(x.convolver->stamp_size());
    require(x.data.size() == n * n, field(e, "data").c_str(),
            "must hold stamp_size² = " + std::to_string(n * n) + " pixels");
    require(x.weight.size() == n * n, field(e, "weight").c_str(),
            "must hold stamp_size² = " + std::to_string(n * n) + " pixels");
    require(static_cast<int>(x.positions.size()) == objects_, field(e, "positions").c_str(),
            "every exposure must give one position per object");
    try {
      x.jacobian.validate();
    } catch (const InvalidArgument& error) {
      throw InvalidArgument(field(e, "") + error.what());
    }
    require(std::isfinite(x.astrometric_du) && std::isfinite(x.astrometric_dv),
            field(e, "astrometric_du/dv").c_str(), "must be finite");
    std::vector<double> wd(n * n);
    for (std::size_t i = 0; i < n * n; ++i) {
      require(std::isfinite(x.weight[i]) && x.weight[i] >= 0, field(e, "weight").c_str(),
              "must be finite and >= 0");
      if (x.weight[i] > 0) {
        require(std::isfinite(x.data[i]), field(e, "data").c_str(),
                "must be finite where the weight is positive");
        ++unmasked_;
        wd[i] = x.weight[i] * x.data[i];
        data_chi2_ += wd[i] * x.data[i];
      } else {
        wd[i] = 0.0;  // NaN data under zero weight must not leak into the sums
      }
    }
    const bool uniform = fourier_sums && x.weight[0] > 0 &&
                         std::all_of(x.weight.begin(), x.weight.end(),
                                     [&](double w) { return w == x.weight[0]; });
    uniform_weight_.push_back(uniform ? x.weight[0] : 0.0);
    data_spectrum_.emplace_back();
    parseval_.emplace_back();
    if (uniform) set_up_fourier_sums(n, wd, data_spectrum_.back(), parseval_.back());
    weighted_data_.push_back(std::move(wd));
    // Each object's renderer carries its nominal offset from the stamp centre, mapped to the
    // tangent plane, plus the exposure's astrometric correction.
    const double centre = static_cast<double>(n / 2);
    std::vector<std::unique_ptr<GalaxyRenderer>> row;
    for (const auto& pos : x.positions) {
      require(std::isfinite(pos[0]) && std::isfinite(pos[1]), field(e, "positions").c_str(),
              "must be finite");
      const double dx = pos[0] - centre, dy = pos[1] - centre;
      const Jacobian& j = x.jacobian;
      row.push_back(std::make_unique<GalaxyRenderer>(
          bank_, x.convolver, j, j.dudx * dx + j.dudy * dy + x.astrometric_du,
          j.dvdx * dx + j.dvdy * dy + x.astrometric_dv));
    }
    renderers_.push_back(std::move(row));
  }
  // Exposures whose renders can share a pass: the same PSF transform and (to rounding) the
  // same Jacobian, e.g. dithered exposures of one PSF. Each joins the first earlier group
  // it matches.
  for (std::size_t e = 0; e < exposures_.size(); ++e) {
    bool joined = false;
    for (auto& group : render_groups_) {
      const ExposureStamp& first = exposures_[static_cast<std::size_t>(group[0])];
      if (first.convolver->same_transform(*exposures_[e].convolver) &&
          same_jacobian(first.jacobian, exposures_[e].jacobian)) {
        group.push_back(static_cast<int>(e));
        joined = true;
        break;
      }
    }
    if (!joined) render_groups_.push_back({static_cast<int>(e)});
  }
}

void Likelihood::render_spectra(const GalaxyParams& params, LikelihoodWorkspace& ws,
                                int object) const {
  const GalaxyRenderer* renderers[detail_max_group];
  RenderWorkspace* workspaces[detail_max_group];
  for (const auto& group : render_groups_) {
    for (std::size_t start = 0; start < group.size(); start += detail_max_group) {
      const std::size_t count = std::min(group.size() - start, detail_max_group);
      for (std::size_t i = 0; i < count; ++i) {
        const auto e = static_cast<std::size_t>(group[start + i]);
        renderers[i] = renderers_[e][static_cast<std::size_t>(object)].get();
        workspaces[i] = ws.render_[e].get();
      }
      GalaxyRenderer::render_spectra(params, renderers, workspaces, static_cast<int>(count),
                                     Components::both);
    }
  }
}

FluxNormalEquations Likelihood::normal_equations(const GalaxyParams& params,
                                                 LikelihoodWorkspace& ws, int object) const {
  FluxNormalEquations eq;
  eq.data_chi2 = data_chi2_;
  render_spectra(params, ws, object);
  for (std::size_t e = 0; e < exposures_.size(); ++e) {
    RenderWorkspace& rw = *ws.render_[e];
    if (uniform_weight_[e] > 0.0) {
      const Eigen::Index size = static_cast<Eigen::Index>(parseval_[e].size());
      const ConstArray disc(reinterpret_cast<const double*>(rw.spectrum(0)), size);
      const ConstArray bulge(reinterpret_cast<const double*>(rw.spectrum(1)), size);
      const ConstArray c(parseval_[e].data(), size), dc(data_spectrum_[e].data(), size);
      const double w = uniform_weight_[e];
      eq.rho[0] += (c * dc * disc).sum();
      eq.rho[1] += (c * dc * bulge).sum();
      eq.fisher[0][0] += w * (c * disc * disc).sum();
      eq.fisher[0][1] += w * (c * disc * bulge).sum();
      eq.fisher[1][1] += w * (c * bulge * bulge).sum();
      continue;
    }
    const PSFConvolver& convolver = *exposures_[e].convolver;
    convolver.inverse_fft(rw.spectrum(0), rw.image(0));
    convolver.inverse_fft(rw.spectrum(1), rw.image(1));
    const Eigen::Index pixels = static_cast<Eigen::Index>(weighted_data_[e].size());
    const ConstArray disc(rw.image(0), pixels), bulge(rw.image(1), pixels);
    const ConstArray w(exposures_[e].weight.data(), pixels);
    const ConstArray wd(weighted_data_[e].data(), pixels);
    eq.rho[0] += (wd * disc).sum();
    eq.rho[1] += (wd * bulge).sum();
    eq.fisher[0][0] += (w * disc * disc).sum();
    eq.fisher[0][1] += (w * disc * bulge).sum();
    eq.fisher[1][1] += (w * bulge * bulge).sum();
  }
  eq.fisher[1][0] = eq.fisher[0][1];
  return eq;
}

double Likelihood::marginal(const GalaxyParams& params, LikelihoodWorkspace& ws,
                            FluxSolution* solution) const {
  const FluxSolution s = solve_fluxes(normal_equations(params, ws, 0));
  if (solution) *solution = s;
  return -0.5 * data_chi2_ + s.gain;
}

void Likelihood::model(const GalaxyParams* params, const double* fluxes, int e,
                       LikelihoodWorkspace& ws, double* out) const {
  const Eigen::Index pixels = static_cast<Eigen::Index>(weighted_data_[e].size());
  Eigen::Map<Eigen::ArrayXd> m(out, pixels);
  m.setZero();
  RenderWorkspace& rw = *ws.render_[e];
  for (int k = 0; k < objects_; ++k) {
    renderers_[e][k]->render(params[k], rw, Components::both);
    m += fluxes[2 * k] * ConstArray(rw.image(0), pixels) +
         fluxes[2 * k + 1] * ConstArray(rw.image(1), pixels);
  }
}

double Likelihood::joint(const GalaxyParams* params, const double* fluxes,
                         LikelihoodWorkspace& ws) const {
  // The group model of each exposure, object by object (each object's renders shared
  // between the exposures that can share them): its half-spectrum where the weight is
  // uniform, its image otherwise.
  for (std::size_t e = 0; e < exposures_.size(); ++e) {
    if (uniform_weight_[e] > 0.0) {
      std::fill(ws.spectrum_[e].begin(), ws.spectrum_[e].end(), 0.0);
    } else {
      std::fill(ws.model_[e].begin(), ws.model_[e].end(), 0.0);
    }
  }
  for (int k = 0; k < objects_; ++k) {
    render_spectra(params[k], ws, k);
    for (std::size_t e = 0; e < exposures_.size(); ++e) {
      RenderWorkspace& rw = *ws.render_[e];
      if (uniform_weight_[e] > 0.0) {
        const Eigen::Index size = static_cast<Eigen::Index>(parseval_[e].size());
        Eigen::Map<Eigen::ArrayXd> model(ws.spectrum_[e].data(), size);
        model += fluxes[2 * k] * ConstArray(reinterpret_cast<const double*>(rw.spectrum(0)), size) +
                 fluxes[2 * k + 1] * ConstArray(reinterpret_cast<const double*>(rw.spectrum(1)), size);
        continue;
      }
      const PSFConvolver& convolver = *exposures_[e].convolver;
      convolver.inverse_fft(rw.spectrum(0), rw.image(0));
      convolver.inverse_fft(rw.spectrum(1), rw.image(1));
      const Eigen::Index pixels = static_cast<Eigen::Index>(ws.model_[e].size());
      Eigen::Map<Eigen::ArrayXd> m(ws.model_[e].data(), pixels);
      m += fluxes[2 * k] * ConstArray(rw.image(0), pixels) +
           fluxes[2 * k + 1] * ConstArray(rw.image(1), pixels);
    }
  }
  double chi2 = 0.0;
  for (std::size_t e = 0; e < exposures_.size(); ++e) {
    if (uniform_weight_[e] > 0.0) {
      // The χ² terms of the model's half-spectrum by Parseval.
      const Eigen::Index size = static_cast<Eigen::Index>(parseval_[e].size());
      const ConstArray model(ws.spectrum_[e].data(), size);
      const ConstArray c(parseval_[e].data(), size), dc(data_spectrum_[e].data(), size);
      chi2 += -2.0 * (c * dc * model).sum() + uniform_weight_[e] * (c * model * model).sum();
      continue;
    }
    const std::vector<double>& buffer = ws.model_[e];
    const Eigen::Index pixels = static_cast<Eigen::Index>(buffer.size());
    const ConstArray m(buffer.data(), pixels), w(exposures_[e].weight.data(), pixels);
    const ConstArray wd(weighted_data_[e].data(), pixels);
    // χ² = DᵀWD - 2 Mᵀ W D + Mᵀ W M, without forming D - M where D may be NaN under W = 0.
    chi2 += -2.0 * (m * wd).sum() + (w * m * m).sum();
  }
  return -0.5 * (data_chi2_ + chi2);
}

double Likelihood::marginal_gradient(const GalaxyParams& params, LikelihoodWorkspace& ws,
                                     double* gradient, FluxSolution* solution) const {
  FluxSolution s;
  const double value = marginal(params, ws, &s);
  if (solution) *solution = s;
  std::fill_n(gradient, kMarginalParameters, 0.0);
  // With no flux free (every ρ ≤ 0) the model is empty and ln L is flat nearby.
  if (s.active != 0) {
    // Envelope theorem: at the NNLS optimum the fluxes' own variation does not change ln L,
    // so ∂ ln L/∂θ = Σ_x W (D - M) ∂M/∂θ with the fluxes held at their solution; the
    // collapsed one-component fits are the same with the other flux 0.
    const double fd = s.flux[0], fb = s.flux[1];
    for (std::size_t e = 0; e < exposures_.size(); ++e) {
      RenderWorkspace& rw = *ws.render_[e];
      // marginal() left this exposure's component spectra (Fourier sums) or images (pixel
      // sums) in the workspace: the residual's adjoint is formed from them in place.
      auto* adjoint = reinterpret_cast<double*>(rw.spectrum(0));
      if (uniform_weight_[e] > 0.0) {
        const auto* bulge = reinterpret_cast<const double*>(rw.spectrum(1));
        uniform_adjoint(data_spectrum_[e], parseval_[e], uniform_weight_[e], fd, adjoint, fb,
                        bulge, adjoint);
      } else {
        double* residual = rw.image(0);
        const double* image_b = rw.image(1);
        const std::vector<double>& w = exposures_[e].weight;
        const std::vector<double>& wd = weighted_data_[e];
        for (std::size_t i = 0; i < wd.size(); ++i)
          residual[i] = wd[i] - w[i] * (fd * residual[i] + fb * image_b[i]);
        masked_adjoint(rw.stamp_size(), residual, rw.spectrum(0));
      }
      double part[kJointParameters];
      renderers_[e][0]->residual_gradient(params, rw, rw.spectrum(0), fd, fb, part);
      for (int i = 0; i < kMarginalParameters; ++i) gradient[i] += part[i];
    }
  }
  finish_gradient(value, gradient, kMarginalParameters);
  return value;
}

double Likelihood::joint_gradient(const GalaxyParams* params, const double* fluxes,
                                  LikelihoodWorkspace& ws, double* gradient) const {
  const double value = joint(params, fluxes, ws);
  const std::size_t size = static_cast<std::size_t>(kJointParameters) * objects_;
  std::fill_n(gradient, size, 0.0);
  for (std::size_t e = 0; e < exposures_.size(); ++e) {
    RenderWorkspace& rw = *ws.render_[e];
    // joint() left the group model of this exposure in the workspace: its half-spectrum
    // (Fourier sums) or its image (pixel sums).
    const std::complex<double>* adjoint;
    if (uniform_weight_[e] > 0.0) {
      double* model = ws.spectrum_[e].data();
      uniform_adjoint(data_spectrum_[e], parseval_[e], uniform_weight_[e], 1.0, model, 0.0,
                      nullptr, model);
      adjoint = reinterpret_cast<const std::complex<double>*>(model);
    } else {
      double* residual = rw.image(0);
      const std::vector<double>& m = ws.model_[e];
      const std::vector<double>& w = exposures_[e].weight;
      const std::vector<double>& wd = weighted_data_[e];
      for (std::size_t i = 0; i < wd.size(); ++i) residual[i] = wd[i] - w[i] * m[i];
      masked_adjoint(rw.stamp_size(), residual, rw.spectrum(0));
      adjoint = rw.spectrum(0);
    }
    for (int k = 0; k < objects_; ++k) {
      double part[kJointParameters];
      renderers_[e][k]->residual_gradient(params[k], rw, adjoint, fluxes[2 * k],
                                          fluxes[2 * k + 1], part);
      for (int i = 0; i < kJointParameters; ++i) gradient[kJointParameters * k + i] += part[i];
    }
  }
  finish_gradient(value, gradient, size);
  return value;
}

}  // namespace lensmc
