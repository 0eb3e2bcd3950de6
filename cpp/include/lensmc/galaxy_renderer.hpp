#pragma once
/// @file galaxy_renderer.hpp
/// PSF-convolved bulge and disc images of an elliptical galaxy on a native pixel stamp.

#include <complex>
#include <memory>

#include "lensmc/psf_convolver.hpp"
#include "lensmc/template_bank.hpp"

namespace lensmc {

/// Galaxy shape and position on the tangent plane.
///
/// Ellipticity ε = (a - b)/(a + b) e^{2iφ}; the semi-major axis is r_e whatever |ε| (the
/// paper's q_ε = 1 - |ε| convention): GalSim's profile.shear(g1=e1, g2=e2)
/// .dilate(sqrt((1-|ε|)/(1+|ε|))) is the same galaxy. Offsets are from the stamp's nominal
/// centre, pixel (N/2, N/2) (0-based, integer division), in arcsec on the tangent plane.
struct GalaxyParams {
  double e1 = 0.0;
  double e2 = 0.0;
  double re = 0.3;  ///< disc scale length r_e, arcsec
  double du = 0.0;  ///< offset along u, arcsec
  double dv = 0.0;  ///< offset along v, arcsec
};

/// Local affine map from pixel offsets to tangent-plane offsets, arcsec per pixel:
/// (du, dv) = [[dudx, dudy], [dvdx, dvdy]] (dx, dy). x is the column index, y the row index.
/// u points to decreasing RA (west) and v to increasing Dec, so a north-up, east-left image
/// with 0.1" pixels has dudx = dvdy = 0.1.
struct Jacobian {
  double dudx = 0.1, dudy = 0.0, dvdx = 0.0, dvdy = 0.1;
  double determinant() const { return dudx * dvdy - dudy * dvdx; }
  /// Throw InvalidArgument("jacobian: ...") if not finite or (nearly) singular.
  void validate() const;
};

/// Which components to render.
enum class Components : int { disc = 1, bulge = 2, both = 3 };

/// Renders galaxies for one exposure: a shared TemplateBank, a shared PSFConvolver and the
/// exposure's local Jacobian. Rendering is a loop over the PSF's support on the oversampled
/// Fourier grid, already folded to native sampling, then one inverse FFT per component.
/// Immutable and thread-safe; each thread passes its own RenderWorkspace.
class GalaxyRenderer {
 public:
  /// `offset_u`, `offset_v`: an astrometric correction (arcsec) added to every galaxy's offset.
  GalaxyRenderer(std::shared_ptr<const TemplateBank> bank,
                 std::shared_ptr<const PSFConvolver> convolver, const Jacobian& jacobian,
                 double offset_u = 0.0, double offset_v = 0.0);

  /// Render into the workspace: afterwards workspace.image(0) holds the disc and
  /// workspace.image(1) the bulge (those requested), each N × N row-major and of unit flux.
  /// Allocates nothing. Throws InvalidArgument("params: ...") for non-finite parameters,
  /// |ε| ≥ 1 or r_e < 0, and if the workspace is for another stamp size.
  void render(const GalaxyParams& params, RenderWorkspace& workspace,
              Components which = Components::both) const;

  /// Only the Fourier half-spectra: afterwards workspace.spectrum(c) holds, for each component
  /// requested, the N × (N/2 + 1) coefficients X(k) with image(x) = Σ_k X(k) e^{2πi k·x/N}
  /// over the Hermitian-complete k (FFTW's unnormalised inverse real transform). For sums over
  /// pixels that Parseval's theorem can do in Fourier space, this skips the inverse FFTs.
  void render_spectrum(const GalaxyParams& params, RenderWorkspace& workspace,
                       Components which = Components::both) const;

  /// render_spectrum for `count` renderers at once, into workspaces[i] for renderers[i]
  /// (distinct workspaces). The renderers must share the template bank, a PSF transform of
  /// identical content (PSFConvolver::same_transform) and the Jacobian: the galaxy's size and
  /// shape on the Fourier grid (κ and the template values, most of the loop's work) are then
  /// computed once per frequency, from renderers[0]'s Jacobian, and only the phases of each
  /// renderer's position differ. Each spectrum is bit-identical to render_spectrum of its own
  /// renderer when the Jacobians are equal. Throws InvalidArgument as render() does, and
  /// ("renderers: ...") if the stamp sizes or PSF supports differ.
  static void render_spectra(const GalaxyParams& params, const GalaxyRenderer* const* renderers,
                             RenderWorkspace* const* workspaces, int count,
                             Components which = Components::both);

  /// The adjoint of render_spectrum, for gradients of pixel sums without derivative images.
  ///
  /// `adjoint` is G(k) = c_k conj(R̂(k)) on the N × (N/2 + 1) half-spectrum, where R̂ is the
  /// transform of a (weighted residual) image R, normalised as render_spectrum's output, and
  /// c_k the Parseval factors (N² on the kx = 0 and kx = N/2 columns, 2 N² elsewhere), so
  /// that Σ_x R(x) I(x) = Σ_k Re(G(k) Î(k)) for any rendered image I. With the model
  /// M = flux_disc I_disc + flux_bulge I_bulge of this galaxy, writes into gradient[0..6]
  ///   ∂S/∂e1, ∂S/∂e2, ∂S/∂r_e, ∂S/∂du, ∂S/∂dv (at fixed R), Σ_x R I_disc, Σ_x R I_bulge
  /// for S = Σ_x R(x) M(x): the derivatives of the rendered values exactly (the render
  /// table's cubic is differentiated, not the profile's transform). At |e| = 0, where the
  /// q = 1 - |e| convention has a cone point, the e-derivatives are the mean of the one-sided
  /// ones (what central differences converge to). One pass over the PSF support, no FFT,
  /// allocates nothing. Throws InvalidArgument as render() does.
  void residual_gradient(const GalaxyParams& params, RenderWorkspace& workspace,
                         const std::complex<double>* adjoint, double flux_disc,
                         double flux_bulge, double* gradient) const;

  /// Render and copy into caller buffers of N × N doubles (either may be null: not rendered).
  void render(const GalaxyParams& params, RenderWorkspace& workspace, double* disc,
              double* bulge) const;

  int stamp_size() const { return convolver_->stamp_size(); }
  const Jacobian& jacobian() const { return jacobian_; }
  const PSFConvolver& convolver() const { return *convolver_; }
  const TemplateBank& bank() const { return *bank_; }

 private:
  void check_params(const GalaxyParams& params, const RenderWorkspace& workspace) const;

  std::shared_ptr<const TemplateBank> bank_;
  std::shared_ptr<const PSFConvolver> convolver_;
  Jacobian jacobian_;
  double inverse_[4];  // J^{-1}, row-major
  double offset_u_, offset_v_;
};

namespace detail {
/// Implementations of the render loop. They give bit-identical stamps; AVX2 is faster.
enum class Kernel : int { automatic = 0, scalar = 1, avx2 = 2 };
/// Select the loop for the whole process (for tests and benchmarks); automatic picks AVX2
/// where the CPU has it. Throws InvalidArgument if AVX2 is asked for and unavailable.
void force_kernel(Kernel kernel);
/// The loop that renders use now (never automatic).
Kernel active_kernel();
}  // namespace detail

}  // namespace lensmc
