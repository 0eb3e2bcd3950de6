#pragma once
/// @file psf_convolver.hpp
/// The PSF on the model's Fourier grid, with the pixel response, and the fold-and-transform
/// that turns an oversampled Fourier model into a native pixel stamp.

#include <complex>
#include <cstdint>
#include <memory>
#include <vector>

namespace lensmc {

/// An oversampled PSF image, row-major (ny rows of nx pixels), borrowed for the call.
///
/// Convention: pixel (row i, column j) is centred at native-pixel offset
/// ((j - centre_x) / oversampling, (i - centre_y) / oversampling) from the PSF centre.
/// The image is the PSF *without* the pixel response (the convolver applies the exact
/// native-pixel top-hat). A negative centre means "the central pixel": allowed only for odd
/// sizes, because an even-sized array has none; pass the centre explicitly for even sizes
/// (e.g. n/2 for the N/2 convention, (n-1)/2 for the geometric centre).
struct PSFImage {
  const double* data = nullptr;
  int ny = 0;
  int nx = 0;
  double centre_x = -1.0;
  double centre_y = -1.0;
};

/// Settings of a PSFConvolver.
struct ConvolverConfig {
  /// Side of the square native-pixel stamp, N.
  int stamp_size = 64;
  /// Integer oversampling of the model grid (and of the PSF image), o.
  int oversampling = 3;
  /// Convolve with the native pixel's top-hat response (a sinc in Fourier space).
  bool pixel_response = true;
  /// Model frequencies where |PSF FT × pixel response| (relative to its value 1 at k = 0)
  /// is at most this are skipped: the render loop visits only the PSF's support. The pixel
  /// error this causes is bounded by threshold × (skipped frequencies) / N² of the total
  /// flux; measured on a truncated Airy PSF image it is 4e-8 of the peak at the default,
  /// with a quarter of the grid visited. 0 keeps every frequency.
  double support_threshold = 1e-6;
  /// Largest allowed distance, in native pixels, between the PSF's centroid (measured within
  /// 3 native pixels of the declared centre) and the declared centre.
  double max_centroid_offset = 0.5;

  /// Throw InvalidArgument naming the first field that is out of range.
  void validate() const;
};

/// A run of model frequencies inside the PSF support that are consecutive along x and fold
/// onto consecutive native half-spectrum bins: frequency (mx0 + j, my) adds to bin bin0 + j
/// for 0 ≤ j < length, where bin = ky (N/2 + 1) + kx. Frequencies are in cycles per stamp.
/// Runs let the render loop read and write contiguously, so the compiler can vectorise it.
struct FrequencyRun {
  std::int32_t my;
  std::int32_t mx0;
  std::int32_t bin0;
  std::int32_t length;
};

/// Immutable PSF Fourier transform(s) on the model grid of one stamp size and oversampling,
/// with the pixel response, the fold onto native sampling and the inverse-FFT plan.
///
/// Construction validates the PSF (finite, positive sum, centring) and normalises it to unit
/// sum (the sum it had is kept in input_sum()). Optionally a separate bulge PSF. One
/// convolver serves every object of an exposure that uses this stamp size and PSF; it is
/// read-only after construction and safe to share between threads. Each thread needs its
/// own RenderWorkspace.
class PSFConvolver {
 public:
  /// Build from the disc PSF (used for the bulge as well unless `bulge_psf` is given).
  /// Throws InvalidArgument naming "psf", "bulge_psf" or the config field at fault.
  PSFConvolver(const PSFImage& psf, const ConvolverConfig& config,
               const PSFImage* bulge_psf = nullptr);
  ~PSFConvolver();
  PSFConvolver(const PSFConvolver&) = delete;
  PSFConvolver& operator=(const PSFConvolver&) = delete;

  const ConvolverConfig& config() const { return config_; }
  int stamp_size() const { return config_.stamp_size; }
  int oversampling() const { return config_.oversampling; }
  /// Half-width of the model frequency grid, floor(o N / 2).
  int half_width() const { return half_width_; }
  /// Sum of the PSF image(s) before normalisation: [disc, bulge].
  double input_sum(int component) const { return input_sum_[component]; }
  /// True when the bulge has its own PSF.
  bool separate_bulge_psf() const { return separate_bulge_; }
  /// Fraction of the model grid inside the PSF support (what the render loop visits).
  double support_fraction() const;

  /// Hot-path data: the model frequencies inside the support, as runs in scan order.
  const std::vector<FrequencyRun>& runs() const { return runs_; }
  /// Number of model frequencies in all runs (the render loop's trip count).
  std::size_t frequency_count() const { return weights_[0].size(); }
  /// Number of native half-spectrum bins, N (N/2 + 1).
  int bins() const { return config_.stamp_size * (config_.stamp_size / 2 + 1); }
  /// PSF × pixel response × fold weight / N² at each model frequency (in run order), for the
  /// component (0 disc, 1 bulge).
  const std::vector<std::complex<double>>& weights(int component) const {
    return weights_[separate_bulge_ ? component : 0];
  }
  /// True when `other` renders exactly as this one does: the same stamp size, oversampling,
  /// pixel response, support and PSF weights, bit for bit (e.g. two exposures' convolvers
  /// built from the same PSF image). Such convolvers can share a render pass
  /// (GalaxyRenderer::render_spectra). O(support) comparisons.
  bool same_transform(const PSFConvolver& other) const;
  /// Inverse real FFT of the folded half-spectrum `spectrum` (N × (N/2+1), destroyed) into
  /// `image` (N × N, row-major). Both must come from a RenderWorkspace of this convolver.
  void inverse_fft(std::complex<double>* spectrum, double* image) const;

 private:
  ConvolverConfig config_;
  int half_width_ = 0;
  bool separate_bulge_ = false;
  double input_sum_[2] = {0.0, 0.0};
  std::vector<FrequencyRun> runs_;
  std::vector<std::complex<double>> weights_[2];
  std::size_t candidates_ = 0;
  void* plan_ = nullptr;  // fftw_plan, owned by the process-wide plan cache
};

/// Per-thread scratch buffers for rendering with one convolver's stamp size.
/// Allocated once (aligned for FFTW); reusing it keeps the render loop allocation-free.
class RenderWorkspace {
 public:
  explicit RenderWorkspace(const PSFConvolver& convolver);
  ~RenderWorkspace();
  RenderWorkspace(const RenderWorkspace&) = delete;
  RenderWorkspace& operator=(const RenderWorkspace&) = delete;

  int stamp_size() const { return n_; }
  std::complex<double>* spectrum(int component) { return spectrum_[component]; }
  double* image(int component) { return image_[component]; }
  /// Phase factors e^{-2πi m x0 / N} for m in [-half_width, half_width] along x and y.
  std::complex<double>* phase_x() { return phase_x_.data(); }
  std::complex<double>* phase_y() { return phase_y_.data(); }

 private:
  int n_;
  std::complex<double>* spectrum_[2] = {nullptr, nullptr};
  double* image_[2] = {nullptr, nullptr};
  std::vector<std::complex<double>> phase_x_, phase_y_;
};

}  // namespace lensmc
