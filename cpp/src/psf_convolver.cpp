#include "lensmc/psf_convolver.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <string>

#include "fftw_plans.hpp"
#include "lensmc/errors.hpp"

namespace lensmc {

namespace {

constexpr double kPi = 3.14159265358979323846;

double sinc_pi(double x) {  // sin(π x) / (π x)
  if (x == 0.0) return 1.0;
  return std::sin(kPi * x) / (kPi * x);
}

int positive_mod(int a, int n) { return ((a % n) + n) % n; }

/// Check one PSF image and return its centre and sum; `name` is the argument's name.
struct CheckedPSF {
  double cx, cy, sum;
};

CheckedPSF check_psf(const PSFImage& psf, const ConvolverConfig& config, const char* name) {
  using detail::require;
  require(psf.data != nullptr, name, "no pixel data");
  require(psf.ny >= 1 && psf.nx >= 1, name, "empty image");
  const long n = static_cast<long>(psf.ny) * psf.nx;
  double sum = 0.0, absolute = 0.0, peak = -INFINITY, low = INFINITY;
  for (long i = 0; i < n; ++i) {
    const double v = psf.data[i];
    require(std::isfinite(v), name, "contains NaN or infinite pixels");
    sum += v;
    absolute += std::abs(v);
    peak = std::max(peak, v);
    low = std::min(low, v);
  }
  // Relative to the absolute sum, so that pixels cancelling to a rounding-level sum (which
  // would be "normalised" by 1e-15) are caught too.
  require(sum > 1e-3 * absolute && peak > 0.0, name, "must have a positive sum");
  require(low >= -0.05 * peak, name,
          "has pixels below -5% of its peak; expected an (almost) non-negative PSF image");
  auto centre = [&](double given, int size, const char* axis) {
    if (given < 0.0) {
      require(size % 2 == 1, name,
              std::string("even size ") + std::to_string(size) + " along " + axis +
                  " has no central pixel: pass the centre explicitly (size/2 for the N/2 "
                  "convention, (size-1)/2 for the geometric centre)");
      return 0.5 * (size - 1);
    }
    require(given <= size - 1, name, std::string("centre outside the image along ") + axis);
    return given;
  };
  const double cx = centre(psf.centre_x, psf.nx, "x");
  const double cy = centre(psf.centre_y, psf.ny, "y");
  // Centroid within 3 native pixels of the declared centre: a wrong centre shifts every model.
  const double radius = 3.0 * config.oversampling;
  double m0 = 0.0, mx = 0.0, my = 0.0;
  for (int i = 0; i < psf.ny; ++i) {
    for (int j = 0; j < psf.nx; ++j) {
      const double dx = j - cx, dy = i - cy;
      if (dx * dx + dy * dy > radius * radius) continue;
      const double v = psf.data[static_cast<long>(i) * psf.nx + j];
      m0 += v;
      mx += v * dx;
      my += v * dy;
    }
  }
  require(m0 > 0.0, name, "no positive flux within 3 native pixels of the declared centre");
  const double offset = std::hypot(mx / m0, my / m0) / config.oversampling;
  require(offset <= config.max_centroid_offset, name,
          "centroid is " + std::to_string(offset) +
              " native pixels from the declared centre (allowed: max_centroid_offset = " +
              std::to_string(config.max_centroid_offset) + ")");
  return {cx, cy, sum};
}

/// The PSF's Fourier transform P(m) at model frequencies m / N cycles per native pixel,
/// m ∈ [-H, H]², as a (2H+1)² row-major array (index (my + H)(2H+1) + mx + H).
///
/// The image is wrapped onto the L = oN periodic model grid around its integer centre pixel,
/// transformed, and the fractional part of the centre applied as a phase: this is exactly the
/// transform of the PSF samples at these frequencies, for any image size.
std::vector<std::complex<double>> psf_transform(const PSFImage& psf, const CheckedPSF& checked,
                                                int length, int half) {
  const int icx = static_cast<int>(std::lround(checked.cx));
  const int icy = static_cast<int>(std::lround(checked.cy));
  const double fx = checked.cx - icx, fy = checked.cy - icy;
  auto* grid = static_cast<fftw_complex*>(fftw_malloc(sizeof(fftw_complex) * length * length));
  if (!grid) throw Error("out of memory for the PSF transform");
  std::fill_n(&grid[0][0], 2L * length * length, 0.0);
  for (int i = 0; i < psf.ny; ++i) {
    const int row = positive_mod(i - icy, length);
    for (int j = 0; j < psf.nx; ++j) {
      const int col = positive_mod(j - icx, length);
      grid[static_cast<long>(row) * length + col][0] +=
          psf.data[static_cast<long>(i) * psf.nx + j] / checked.sum;
    }
  }
  {
    std::lock_guard<std::mutex> lock(detail::fftw_planner_mutex());
    fftw_plan plan = fftw_plan_dft_2d(length, length, grid, grid, FFTW_FORWARD, FFTW_ESTIMATE);
    if (!plan) {
      fftw_free(grid);
      throw Error("FFTW could not plan the PSF transform");
    }
    fftw_execute(plan);
    fftw_destroy_plan(plan);
  }
  const int side = 2 * half + 1;
  std::vector<std::complex<double>> out(static_cast<std::size_t>(side) * side);
  for (int my = -half; my <= half; ++my) {
    for (int mx = -half; mx <= half; ++mx) {
      const auto& g = grid[static_cast<long>(positive_mod(my, length)) * length +
                           positive_mod(mx, length)];
      const double shift = 2.0 * kPi * (mx * fx + my * fy) / length;
      out[static_cast<std::size_t>(my + half) * side + (mx + half)] =
          std::complex<double>(g[0], g[1]) * std::polar(1.0, shift);
    }
  }
  fftw_free(grid);
  return out;
}

}  // namespace

void ConvolverConfig::validate() const {
  using detail::require;
  require(stamp_size >= 4 && stamp_size <= 4096, "stamp_size", "must be in [4, 4096] pixels");
  require(oversampling >= 1 && oversampling <= 16, "oversampling", "must be an integer in [1, 16]");
  require(std::isfinite(support_threshold) && support_threshold >= 0 && support_threshold <= 1e-2,
          "support_threshold", "must be in [0, 1e-2]");
  require(std::isfinite(max_centroid_offset) && max_centroid_offset > 0, "max_centroid_offset",
          "must be positive");
}

PSFConvolver::PSFConvolver(const PSFImage& psf, const ConvolverConfig& config,
                           const PSFImage* bulge_psf)
    : config_(config) {
  config_.validate();
  const int n = config_.stamp_size;
  const int length = config_.oversampling * n;
  half_width_ = length / 2;
  const int half = half_width_;
  const int side = 2 * half + 1;

  const CheckedPSF disc = check_psf(psf, config_, "psf");
  input_sum_[0] = input_sum_[1] = disc.sum;
  std::vector<std::complex<double>> transform[2];
  transform[0] = psf_transform(psf, disc, length, half);
  separate_bulge_ = bulge_psf != nullptr;
  if (separate_bulge_) {
    const CheckedPSF bulge = check_psf(*bulge_psf, config_, "bulge_psf");
    input_sum_[1] = bulge.sum;
    transform[1] = psf_transform(*bulge_psf, bulge, length, half);
  }
  const int components = separate_bulge_ ? 2 : 1;

  // Per-axis factors: the pixel top-hat's sinc, and half weight on the two Nyquist
  // frequencies ±L/2 of an even grid, which are one frequency counted twice.
  std::vector<double> axis(side);
  for (int m = -half; m <= half; ++m) {
    double a = config_.pixel_response ? sinc_pi(static_cast<double>(m) / n) : 1.0;
    if (length % 2 == 0 && std::abs(m) == half) a *= 0.5;
    axis[m + half] = a;
  }

  // Keep the frequencies that land on the native half-spectrum (kx ≤ N/2) and lie in the
  // PSF support, in scan order, grouped into runs of consecutive frequencies and bins.
  const int bins_x = n / 2 + 1;
  const double norm = 1.0 / (static_cast<double>(n) * n);
  std::size_t candidates = 0;
  for (int my = -half; my <= half; ++my) {
    for (int mx = -half; mx <= half; ++mx) {
      const int kx = positive_mod(mx, n), ky = positive_mod(my, n);
      if (kx > n / 2) continue;  // the other half of a Hermitian spectrum
      ++candidates;
      const std::size_t at = static_cast<std::size_t>(my + half) * side + (mx + half);
      const double factor = axis[mx + half] * axis[my + half];
      double magnitude = 0.0;
      for (int c = 0; c < components; ++c)
        magnitude = std::max(magnitude, std::abs(transform[c][at] * factor));
      if (!(mx == 0 && my == 0) && magnitude <= config_.support_threshold) continue;
      const int bin = ky * bins_x + kx;
      FrequencyRun* last = runs_.empty() ? nullptr : &runs_.back();
      if (last && last->my == my && last->mx0 + last->length == mx &&
          last->bin0 + last->length == bin) {
        ++last->length;
      } else {
        runs_.push_back({my, mx, bin, 1});
      }
      for (int c = 0; c < components; ++c) weights_[c].push_back(transform[c][at] * factor * norm);
    }
  }
  candidates_ = candidates;
  plan_ = detail::inverse_real_plan(n);
}

PSFConvolver::~PSFConvolver() = default;

double PSFConvolver::support_fraction() const {
  return candidates_ ? static_cast<double>(frequency_count()) / candidates_ : 0.0;
}

bool PSFConvolver::same_transform(const PSFConvolver& other) const {
  if (this == &other) return true;
  // Bitwise, so that a shared render pass is exactly what each would do alone.
  const auto same_bits = [](const std::vector<std::complex<double>>& a,
                            const std::vector<std::complex<double>>& b) {
    return a.size() == b.size() &&
           (a.empty() || std::memcmp(a.data(), b.data(), a.size() * sizeof(a[0])) == 0);
  };
  const auto same_runs = [](const FrequencyRun& a, const FrequencyRun& b) {
    return a.my == b.my && a.mx0 == b.mx0 && a.bin0 == b.bin0 && a.length == b.length;
  };
  return config_.stamp_size == other.config_.stamp_size &&
         config_.oversampling == other.config_.oversampling &&
         config_.pixel_response == other.config_.pixel_response &&
         separate_bulge_ == other.separate_bulge_ && runs_.size() == other.runs_.size() &&
         std::equal(runs_.begin(), runs_.end(), other.runs_.begin(), same_runs) &&
         same_bits(weights_[0], other.weights_[0]) && same_bits(weights_[1], other.weights_[1]);
}

void PSFConvolver::inverse_fft(std::complex<double>* spectrum, double* image) const {
  fftw_execute_dft_c2r(static_cast<fftw_plan>(plan_), reinterpret_cast<fftw_complex*>(spectrum),
                       image);
}

RenderWorkspace::RenderWorkspace(const PSFConvolver& convolver) : n_(convolver.stamp_size()) {
  const std::size_t half_spectrum = static_cast<std::size_t>(n_) * (n_ / 2 + 1);
  const std::size_t pixels = static_cast<std::size_t>(n_) * n_;
  for (int c = 0; c < 2; ++c) {
    spectrum_[c] = reinterpret_cast<std::complex<double>*>(
        fftw_malloc(sizeof(fftw_complex) * half_spectrum));
    image_[c] = static_cast<double*>(fftw_malloc(sizeof(double) * pixels));
    if (!spectrum_[c] || !image_[c]) {
      this->~RenderWorkspace();
      throw Error("out of memory for a render workspace");
    }
  }
  phase_x_.resize(2 * convolver.half_width() + 1);
  phase_y_.resize(2 * convolver.half_width() + 1);
}

RenderWorkspace::~RenderWorkspace() {
  for (int c = 0; c < 2; ++c) {
    fftw_free(spectrum_[c]);
    fftw_free(image_[c]);
    spectrum_[c] = nullptr;
    image_[c] = nullptr;
  }
}

}  // namespace lensmc
