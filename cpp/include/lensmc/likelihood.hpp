#pragma once
/// @file likelihood.hpp
/// Gaussian likelihood of one object group over its exposures: flux-marginalised for a single
/// object, joint with free fluxes for groups (Sect. 2.2 and App. B of the paper).

#include <array>
#include <memory>
#include <vector>

#include "lensmc/flux_fit.hpp"
#include "lensmc/galaxy_renderer.hpp"
#include "lensmc/prior.hpp"

namespace lensmc {

/// The pixels of one exposure around an object group, and how to model them.
struct ExposureStamp {
  /// Background-subtracted data, N × N row-major, in the flux units of the fit (e⁻/s).
  std::vector<double> data;
  /// Inverse-variance weight per pixel; 0 marks a pixel to ignore (masked, off-image, NaN).
  std::vector<double> weight;
  /// PSF of this exposure on the Fourier grid of this stamp's size.
  std::shared_ptr<const PSFConvolver> convolver;
  /// Local WCS Jacobian at the group (pixel → tangent plane, arcsec/pixel).
  Jacobian jacobian;
  /// Astrometric correction (arcsec) added to every object's position in this exposure.
  double astrometric_du = 0.0;
  double astrometric_dv = 0.0;
  /// Nominal position (x, y) of each object in this stamp, 0-based pixels.
  std::vector<std::array<double, 2>> positions;
};

class Likelihood;

/// Per-thread scratch buffers for a Likelihood; reusing one keeps evaluations allocation-free.
class LikelihoodWorkspace {
 public:
  explicit LikelihoodWorkspace(const Likelihood& likelihood);

 private:
  friend class Likelihood;
  std::vector<std::unique_ptr<RenderWorkspace>> render_;  // one per exposure
  std::vector<std::vector<double>> model_;                // one model stamp per exposure
  std::vector<std::vector<double>> spectrum_;             // one model half-spectrum per exposure
};

/// Likelihood of the data of one object group (1..N objects, 1..M exposures).
///
/// Immutable after construction; evaluation is thread-safe with one LikelihoodWorkspace per
/// thread. All log-likelihoods are -½ χ² including the data term -½ Dᵀ W D, so differences
/// between calls are likelihood ratios and -2 ln L is the χ² of the fit.
///
/// In an exposure whose weight is the same everywhere (nothing masked: the common case of a
/// stamp with one noise level) the pixel sums are done in Fourier space by Parseval's theorem,
/// on the model's half-spectrum, which saves the inverse FFTs; the data's transform is taken
/// once here. Both ways agree to rounding (tested); `fourier_sums = false` forces pixels.
class Likelihood {
 public:
  /// Throws InvalidArgument naming the field at fault ("exposures[i].weight", ...): sizes must
  /// match the convolver's stamp size, weights must be finite and ≥ 0, data finite where the
  /// weight is positive, every exposure must list the same number (≥ 1) of positions.
  Likelihood(std::shared_ptr<const TemplateBank> bank, std::vector<ExposureStamp> exposures,
             const Prior& prior = Prior{}, bool fourier_sums = true);

  int objects() const { return objects_; }
  int exposures() const { return static_cast<int>(exposures_.size()); }
  const Prior& prior() const { return prior_; }
  const TemplateBank& bank() const { return *bank_; }
  const ExposureStamp& exposure(int e) const { return exposures_[e]; }
  /// Number of pixels with positive weight, over all exposures.
  long unmasked_pixels() const { return unmasked_; }
  /// Dᵀ W D over all exposures: the χ² of an empty model.
  double data_chi2() const { return data_chi2_; }
  /// True when exposure `e` has one weight everywhere and its sums are done in Fourier space.
  bool fourier_sums(int e) const { return uniform_weight_[e] > 0.0; }

  /// Normal equations of the disc and bulge fluxes of object `object` alone at `params`.
  FluxNormalEquations normal_equations(const GalaxyParams& params, LikelihoodWorkspace& ws,
                                       int object = 0) const;

  /// Flux-marginalised ln L of a single-object likelihood: the fluxes are the non-negative
  /// least-squares solution (returned in `solution` if given).
  double marginal(const GalaxyParams& params, LikelihoodWorkspace& ws,
                  FluxSolution* solution = nullptr) const;

  /// Joint ln L = -½ χ² of all objects with given fluxes; `params` has objects() entries,
  /// `fluxes` 2 objects() (disc, bulge per object).
  double joint(const GalaxyParams* params, const double* fluxes, LikelihoodWorkspace& ws) const;

  /// Number of sampled parameters of the flux-marginalised form: e1, e2, r_e, du, dv.
  static constexpr int kMarginalParameters = 5;
  /// Number of parameters per object of the joint form: e1, e2, r_e, du, dv, flux_disc,
  /// flux_bulge.
  static constexpr int kJointParameters = 7;

  /// marginal() and its gradient: returns the same ln L, bit for bit, and writes
  /// ∂ ln L/∂(e1, e2, r_e, du, dv) into gradient[0..4].
  ///
  /// By the envelope theorem the fluxes are held at their non-negative least-squares
  /// solution (a collapsed one-component fit keeps the other flux at 0; with no flux free
  /// the gradient is 0). The derivatives are those of the rendered model exactly, summed in
  /// Fourier space: one adjoint pass over the PSF support per exposure, plus one forward FFT
  /// of the weighted residual in a masked exposure. The fit is piecewise smooth: where the
  /// active set of the flux fit changes, this is the derivative of the branch taken. If the
  /// value or any derivative is not finite, every gradient entry is NaN (test entry 0).
  /// Allocates nothing; thread-safe with one workspace per thread. Throws InvalidArgument for
  /// parameters that marginal() rejects.
  double marginal_gradient(const GalaxyParams& params, LikelihoodWorkspace& ws,
                           double* gradient, FluxSolution* solution = nullptr) const;

  /// joint() and its gradient: returns the same ln L, bit for bit, and writes, for each object
  /// k, ∂ ln L/∂(e1, e2, r_e, du, dv, flux_disc, flux_bulge) into
  /// gradient[kJointParameters k .. kJointParameters k + 6]. As marginal_gradient, every entry
  /// is NaN if the value or any derivative is not finite; allocation-free and thread-safe.
  double joint_gradient(const GalaxyParams* params, const double* fluxes,
                        LikelihoodWorkspace& ws, double* gradient) const;

  /// The model of all objects in exposure `e` (N × N) into `out`.
  void model(const GalaxyParams* params, const double* fluxes, int e, LikelihoodWorkspace& ws,
             double* out) const;

 /// Exposures rendered in one shared pass (GalaxyRenderer::render_spectra): groups of
  /// exposure indices with the same PSF transform and the same Jacobian (to 1e-8 of its
  /// largest entry), in exposure order. A group of one renders alone.
  const std::vector<std::vector<int>>& render_groups() const { return render_groups_; }

 private:
  /// The disc and bulge half-spectra of object `object` in every exposure's workspace.
  void render_spectra(const GalaxyParams& params, LikelihoodWorkspace& ws, int object) const;

  std::shared_ptr<const TemplateBank> bank_;
  std::vector<ExposureStamp> exposures_;
  std::vector<std::vector<double>> weighted_data_;              // W D per exposure
  // Fourier-space sums (exposures with uniform weight): the weight (0: use pixel sums), the
  // half-spectrum of W D and the Parseval factor of each half-spectrum entry, both stored as
  // interleaved (re, im) doubles so that a sum is one elementwise product.
  std::vector<double> uniform_weight_;
  std::vector<std::vector<double>> data_spectrum_;
  std::vector<std::vector<double>> parseval_;
  std::vector<std::vector<std::unique_ptr<GalaxyRenderer>>> renderers_;  // [exposure][object]
  // Exposures whose renders share one pass (same PSF transform and Jacobian), in order.
  std::vector<std::vector<int>> render_groups_;
  Prior prior_;
  int objects_ = 0;
  long unmasked_ = 0;
  double data_chi2_ = 0.0;
};

}  // namespace lensmc
