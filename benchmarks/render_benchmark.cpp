// Render speed of GalaxyRenderer::render, one component (disc) and bulge+disc, at the stamp
// sizes of DESIGN.md §8, plus the one-time costs (TemplateBank, PSFConvolver). Prints JSON.
//
// Usage: render_benchmark [--kernel auto|scalar|avx2] [--repeat-seconds S]
//
// The setup mirrors benchmarks/published_render_timing.py so that the two can be compared:
// oversampling 3, 0.1" pixels, an Airy PSF for λ = 800 nm and D = 1.2 m (here with a slight
// ellipticity, as a real PSF has), disc e = (0.3, 0.1), r_e = 0.15", small offsets.
#include <lensmc/lensmc.hpp>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <functional>
#include <memory>
#include <string>
#include <vector>

namespace {

constexpr int kSizes[] = {32, 48, 64, 96, 128, 192, 256};
constexpr int kOversampling = 3;
constexpr double kPixelScale = 0.1;  // arcsec
constexpr double kWavelength = 800e-9, kDiameter = 1.2;  // m
constexpr double kPsfG1 = 0.04, kPsfG2 = 0.02;          // PSF shear (slight ellipticity)
constexpr double kPi = 3.14159265358979323846;

using Clock = std::chrono::steady_clock;

/// Odd-sized (3N + 1), centred, unit-sum Airy image (2 J1(x) / x)² on the oversampled grid,
/// sheared by (kPsfG1, kPsfG2). No pixel response: the convolver applies it.
std::vector<double> airy_psf(int size) {
  const double lam_over_d = kWavelength / kDiameter * 180.0 / kPi * 3600.0;  // arcsec
  const double step = kPixelScale / kOversampling;
  const double c = 0.5 * (size - 1);
  const double norm = 1.0 / std::sqrt(1.0 - kPsfG1 * kPsfG1 - kPsfG2 * kPsfG2);
  std::vector<double> psf(static_cast<std::size_t>(size) * size);
  double sum = 0.0;
  for (int i = 0; i < size; ++i)
    for (int j = 0; j < size; ++j) {
      const double x = (j - c) * step, y = (i - c) * step;
      // Inverse shear of the coordinates: the image is stretched along the shear axis.
      const double xs = norm * ((1.0 - kPsfG1) * x - kPsfG2 * y);
      const double ys = norm * (-kPsfG2 * x + (1.0 + kPsfG1) * y);
      const double v = kPi * std::hypot(xs, ys) / lam_over_d;
      const double a = v == 0.0 ? 1.0 : 2.0 * std::cyl_bessel_j(1.0, v) / v;
      sum += psf[static_cast<std::size_t>(i) * size + j] = a * a;
    }
  for (double& p : psf) p /= sum;
  return psf;
}

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  const std::size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

double seconds_since(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}

/// Median over `repeats` of the mean time of one call, in ms. The calls per repeat are set
/// from a warm-up so that each repeat lasts about `repeat_seconds`.
double time_calls(const std::function<void()>& call, double repeat_seconds, int repeats) {
  auto t0 = Clock::now();
  long warm = 0;
  while (seconds_since(t0) < 0.05 || warm < 10) {
    call();
    ++warm;
  }
  const long calls = std::max(10L, static_cast<long>(repeat_seconds * warm / seconds_since(t0)));
  std::vector<double> per_call;
  for (int r = 0; r < repeats; ++r) {
    t0 = Clock::now();
    for (long k = 0; k < calls; ++k) call();
    per_call.push_back(1e3 * seconds_since(t0) / calls);
  }
  return median(per_call);
}

/// Parameter sets near the published script's disc, all different, so that every call does
/// the full work (there is no cache, but this also keeps branch predictors honest).
std::vector<lensmc::GalaxyParams> parameter_sets(int count) {
  std::vector<lensmc::GalaxyParams> out;
  for (int k = 0; k < count; ++k)
    out.push_back({0.3 + 0.01 * std::sin(k), 0.1 + 0.01 * std::cos(k),
                   0.15 * (1.0 + 0.02 * std::sin(1.7 * k)), 0.013 + 0.002 * std::sin(2.3 * k),
                   -0.021 + 0.002 * std::cos(2.9 * k)});
  return out;
}

std::string json_list(const std::vector<double>& v) {
  std::string s = "[";
  char buffer[32];
  for (std::size_t i = 0; i < v.size(); ++i) {
    std::snprintf(buffer, sizeof buffer, "%s%.6g", i ? ", " : "", v[i]);
    s += buffer;
  }
  return s + "]";
}

const char* kernel_name(lensmc::detail::Kernel k) {
  return k == lensmc::detail::Kernel::avx2 ? "avx2" : "scalar";
}

}  // namespace

int main(int argc, char** argv) {
  namespace d = lensmc::detail;
  double repeat_seconds = 0.1;
  const int repeats = 7;
  for (int a = 1; a < argc; ++a) {
    const std::string arg = argv[a];
    if (arg == "--kernel" && a + 1 < argc) {
      const std::string k = argv[++a];
      d::force_kernel(k == "avx2" ? d::Kernel::avx2 : k == "scalar" ? d::Kernel::scalar
                                                                    : d::Kernel::automatic);
    } else if (arg == "--repeat-seconds" && a + 1 < argc) {
      repeat_seconds = std::atof(argv[++a]);
    } else {
      std::fprintf(stderr, "usage: %s [--kernel auto|scalar|avx2] [--repeat-seconds S]\n", argv[0]);
      return 2;
    }
  }

  std::vector<double> bank_ms;
  std::shared_ptr<const lensmc::TemplateBank> bank;
  for (int r = 0; r < 3; ++r) {
    const auto t0 = Clock::now();
    bank = std::make_shared<const lensmc::TemplateBank>();
    bank_ms.push_back(1e3 * seconds_since(t0));
  }

  const auto params = parameter_sets(257);
  std::vector<double> sizes, psf_sizes, support, first_conv_ms, conv_ms, disc_ms, both_ms;
  double checksum = 0.0;
  for (int n : kSizes) {
    const int psf_size = kOversampling * n + 1;
    const std::vector<double> psf = airy_psf(psf_size);
    const lensmc::PSFImage image{psf.data(), psf_size, psf_size};
    lensmc::ConvolverConfig config;
    config.stamp_size = n;
    config.oversampling = kOversampling;

    // The first convolver of a size also plans its inverse FFT (once per process).
    std::vector<double> build_ms;
    std::shared_ptr<const lensmc::PSFConvolver> conv;
    for (int r = 0; r < 6; ++r) {
      const auto t0 = Clock::now();
      conv = std::make_shared<const lensmc::PSFConvolver>(image, config);
      build_ms.push_back(1e3 * seconds_since(t0));
    }
    first_conv_ms.push_back(build_ms.front());
    conv_ms.push_back(median(std::vector<double>(build_ms.begin() + 1, build_ms.end())));

    const lensmc::Jacobian jacobian{kPixelScale, 0.0, 0.0, kPixelScale};
    const lensmc::GalaxyRenderer renderer(bank, conv, jacobian);
    lensmc::RenderWorkspace ws(*conv);
    std::size_t k = 0;
    auto render = [&](lensmc::Components which) {
      renderer.render(params[k++ % params.size()], ws, which);
      checksum += ws.image(0)[0];  // keeps the work observable
    };
    auto time_render = [&](lensmc::Components which) {
      return time_calls([&] { render(which); }, repeat_seconds, repeats);
    };
    disc_ms.push_back(time_render(lensmc::Components::disc));
    both_ms.push_back(time_render(lensmc::Components::both));

    // Sanity: a real render of unit flux, not an empty loop.
    renderer.render(params[0], ws, lensmc::Components::both);
    double flux = 0.0;
    for (int p = 0; p < n * n; ++p) flux += ws.image(0)[p] + ws.image(1)[p];
    if (std::abs(flux - 2.0) > 1e-9) {
      std::fprintf(stderr, "render at %d px has flux %.12g, expected 2\n", n, flux);
      return 1;
    }
    sizes.push_back(n);
    psf_sizes.push_back(psf_size);
    support.push_back(conv->support_fraction());
  }

  std::printf(
      "{\"sizes\": %s, \"disc_ms\": %s, \"bulge_disc_ms\": %s, \"convolver_first_ms\": %s, "
      "\"convolver_ms\": %s, \"template_bank_ms\": %.6g, \"psf_sizes\": %s, "
      "\"support_fraction\": %s, \"kernel\": \"%s\", \"lensmc_version\": \"%s\", "
      "\"checksum\": %.17g, \"notes\": \"GalaxyRenderer::render into a RenderWorkspace; "
      "oversampling %d, pixel scale %g arcsec, Airy PSF lambda=%.0f nm D=%g m sheared by "
      "g=(%g, %g), odd size 3N+1, exact pixel top-hat, support threshold %g; disc e=(0.3, 0.1) "
      "re=0.15 arcsec varied slightly every call; median of %d repeats of about %g s; "
      "single thread; convolver_ms is the median of 5 rebuilds after the first; "
      "template_bank_ms the median of 3 builds\"}\n",
      json_list(sizes).c_str(), json_list(disc_ms).c_str(), json_list(both_ms).c_str(),
      json_list(first_conv_ms).c_str(), json_list(conv_ms).c_str(), median(bank_ms),
      json_list(psf_sizes).c_str(), json_list(support).c_str(), kernel_name(d::active_kernel()),
      lensmc::version, checksum, kOversampling, kPixelScale, kWavelength * 1e9, kDiameter, kPsfG1,
      kPsfG2, lensmc::ConvolverConfig{}.support_threshold, repeats, repeat_seconds);
  return 0;
}
