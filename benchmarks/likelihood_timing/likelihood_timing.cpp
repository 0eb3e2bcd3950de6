// Time of one flux-marginalised bulge+disc likelihood evaluation, Likelihood::marginal,
// with a reused LikelihoodWorkspace (as the optimiser and the sampler call it): median over
// 7 repeats of the wall (steady_clock) and CPU (std::clock) time per call. Prints JSON.
//
// Usage: likelihood_timing INPUT [--repeat-seconds S]
//
// INPUT is the little-endian binary file written by measure_speed.py:
//   int32 psf_size; psf_size² float64 (the x3-oversampled PSF, even size, centre at size/2);
//   int32 stamp; stamp² float64 data; float64 sigma; float64 x, y (object position, pixels);
//   float64 e1, e2, re, du, dv (the parameters around which the calls are made).
// The weight is 1/sigma² everywhere (so the likelihood uses its Fourier-space sums).
#include <lensmc/lensmc.hpp>
#include <lensmc/likelihood.hpp>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <ctime>
#include <fstream>
#include <memory>
#include <string>
#include <vector>

namespace {

using Clock = std::chrono::steady_clock;

double seconds_since(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  const std::size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

template <typename T>
T read(std::ifstream& in) {
  T value{};
  in.read(reinterpret_cast<char*>(&value), sizeof value);
  if (!in) throw std::runtime_error("truncated input file");
  return value;
}

std::vector<double> read_doubles(std::ifstream& in, std::size_t n) {
  std::vector<double> v(n);
  in.read(reinterpret_cast<char*>(v.data()), static_cast<std::streamsize>(n * sizeof(double)));
  if (!in) throw std::runtime_error("truncated input file");
  return v;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 2) {
    std::fprintf(stderr, "usage: %s INPUT [--repeat-seconds S]\n", argv[0]);
    return 2;
  }
  double repeat_seconds = 0.2;
  const int repeats = 7;
  for (int a = 2; a < argc; ++a) {
    const std::string arg = argv[a];
    if (arg == "--repeat-seconds" && a + 1 < argc) {
      repeat_seconds = std::atof(argv[++a]);
    } else {
      std::fprintf(stderr, "unknown argument %s\n", arg.c_str());
      return 2;
    }
  }

  std::ifstream in(argv[1], std::ios::binary);
  if (!in) {
    std::fprintf(stderr, "cannot open %s\n", argv[1]);
    return 2;
  }
  const int psf_size = read<std::int32_t>(in);
  const std::vector<double> psf = read_doubles(in, static_cast<std::size_t>(psf_size) * psf_size);
  const int stamp = read<std::int32_t>(in);
  const std::vector<double> data = read_doubles(in, static_cast<std::size_t>(stamp) * stamp);
  const double sigma = read<double>(in);
  const double x = read<double>(in), y = read<double>(in);
  const std::vector<double> p0 = read_doubles(in, 5);

  auto bank = std::make_shared<const lensmc::TemplateBank>();
  lensmc::ConvolverConfig config;
  config.stamp_size = stamp;
  config.oversampling = 3;
  const lensmc::PSFImage image{psf.data(), psf_size, psf_size, 0.5 * psf_size, 0.5 * psf_size};
  auto convolver = std::make_shared<const lensmc::PSFConvolver>(image, config);

  lensmc::ExposureStamp exposure;
  exposure.data = data;
  exposure.weight.assign(data.size(), 1.0 / (sigma * sigma));
  exposure.convolver = convolver;
  exposure.jacobian = lensmc::Jacobian{0.1, 0.0, 0.0, 0.1};
  exposure.positions = {{x, y}};
  const lensmc::Likelihood likelihood(bank, {exposure});
  lensmc::LikelihoodWorkspace ws(likelihood);

  // Parameter sets near p0, all different, so that every call does the full work.
  std::vector<lensmc::GalaxyParams> params;
  for (int k = 0; k < 97; ++k)
    params.push_back({p0[0] + 0.01 * std::sin(k), p0[1] + 0.01 * std::cos(k),
                      p0[2] * (1.0 + 0.02 * std::sin(1.7 * k)), p0[3] + 0.01 * std::sin(2.3 * k),
                      p0[4] + 0.01 * std::cos(2.9 * k)});
  double checksum = 0.0;
  std::size_t k = 0;
  auto call = [&] {
    lensmc::FluxSolution s;
    checksum += likelihood.marginal(params[k++ % params.size()], ws, &s) + s.flux[0];
  };

  auto t0 = Clock::now();
  long warm = 0;
  while (seconds_since(t0) < 0.05 || warm < 10) {
    call();
    ++warm;
  }
  const long calls = std::max(10L, static_cast<long>(repeat_seconds * warm / seconds_since(t0)));
  std::vector<double> per_call, per_call_cpu;
  for (int r = 0; r < repeats; ++r) {
    t0 = Clock::now();
    const std::clock_t c0 = std::clock();
    for (long c = 0; c < calls; ++c) call();
    per_call_cpu.push_back(1e6 * static_cast<double>(std::clock() - c0) / CLOCKS_PER_SEC / calls);
    per_call.push_back(1e6 * seconds_since(t0) / calls);
  }

  // One-time costs, for reference: a LikelihoodWorkspace and a Likelihood (data transform).
  std::vector<double> ws_us, lik_us;
  for (int r = 0; r < 21; ++r) {
    t0 = Clock::now();
    lensmc::LikelihoodWorkspace extra(likelihood);
    ws_us.push_back(1e6 * seconds_since(t0));
    t0 = Clock::now();
    const lensmc::Likelihood again(bank, {exposure});
    lik_us.push_back(1e6 * seconds_since(t0));
  }

  std::printf(
      "{\"stamp\": %d, \"psf_size\": %d, \"marginal_us\": %.6g, \"marginal_us_min\": %.6g, "
      "\"marginal_cpu_us\": %.6g, "
      "\"workspace_us\": %.6g, \"likelihood_build_us\": %.6g, \"fourier_sums\": %s, "
      "\"calls_per_repeat\": %ld, \"repeats\": %d, \"lensmc_version\": \"%s\", "
      "\"checksum\": %.17g}\n",
      stamp, psf_size, median(per_call), *std::min_element(per_call.begin(), per_call.end()),
      median(per_call_cpu),
      median(ws_us), median(lik_us), likelihood.fourier_sums(0) ? "true" : "false", calls,
      repeats, lensmc::version, checksum);
  return 0;
}
