// Cost of the likelihood gradient against the value alone, measured in one run on the same
// simulated stamps: Likelihood::marginal against Likelihood::marginal_gradient (and joint
// against joint_gradient for a pair), at 64, 96 and 128 px, 1 and 4 exposures, uniform
// weights (Fourier-space sums) and masked weights (pixel sums). Value and value+gradient are
// timed in alternating blocks, so both see the same machine; each figure is the median over
// the blocks of the wall time per call. Prints one JSON object per line.
//
// Usage: gradient_timing [--seconds S] [--optimiser K] [--only ...]
//   --seconds S   time per configuration and kind (default 0.4)
//   --optimiser K  instead: K simulated galaxies (96 px, 1 exposure, masked), the MAP by the
//                 default derivative-free path and by each gradient algorithm: calls, time,
//                 and the distance of each MAP from a tightly converged reference in units
//                 of the posterior σ (from the Hessian of the analytic gradient).
//   --only STAMP EXPOSURES masked|uniform MODE [CALLS]
//                 run one configuration for profiling (e.g. under valgrind --tool=callgrind):
//                 CALLS (default 2000) calls of MODE value|gradient|both, no timing output.
//
// The PSF is a diffraction pattern of an obscured circular aperture (λ/D = 0.12"), sampled
// ×3 on 0.1" pixels, slightly different per exposure (its width scaled by 1 + 0.03 e), so
// 4 exposures have 4 PSFs and 4 positions, as dithered exposures do.
#include <lensmc/lensmc.hpp>
#include <lensmc/likelihood.hpp>
#include <lensmc/optimiser.hpp>
#include <lensmc/rng.hpp>

#include <Eigen/Dense>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <ctime>
#include <memory>
#include <string>
#include <vector>

namespace {

using Clock = std::chrono::steady_clock;
constexpr double kPi = 3.14159265358979323846;
constexpr int kOver = 3;

double seconds_since(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  const std::size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

/// Obscured-aperture diffraction pattern, (2 J1(x)/x - ε² 2 J1(εx)/(εx))², on a size² grid
/// of 0.1/kOver arcsec pixels centred at size/2.
std::vector<double> airy_psf(int size, double lambda_over_d) {
  const double obscuration = 0.3, pixel = 0.1 / kOver;
  std::vector<double> psf(static_cast<std::size_t>(size) * size);
  for (int i = 0; i < size; ++i)
    for (int j = 0; j < size; ++j) {
      const double r = std::hypot(i - size / 2, j - size / 2) * pixel;
      const double x = kPi * r / lambda_over_d;
      auto jinc = [](double t) { return t < 1e-8 ? 1.0 : 2.0 * std::cyl_bessel_j(1.0, t) / t; };
      const double a = jinc(x) - obscuration * obscuration * jinc(obscuration * x);
      psf[static_cast<std::size_t>(i) * size + j] = a * a;
    }
  return psf;
}

struct Setup {
  std::shared_ptr<const lensmc::TemplateBank> bank;
  std::vector<lensmc::ExposureStamp> exposures;
};

/// `objects` galaxies on a stamp of `stamp` pixels in each of `exposures` exposures; data =
/// model + noise at a peak SNR of about 30; masked: a neighbour's 12 × 12 footprint and a
/// cosmic-ray column are zero weight, and the weight varies by 10 % across the stamp.
/// --same-psf: every exposure gets the first one's PSF (a dithered set of one PSF), so that
/// exposures can share their render passes.
bool g_same_psf = false;

Setup make_setup(int stamp, int exposures, bool masked, int objects) {
  Setup s;
  s.bank = std::make_shared<const lensmc::TemplateBank>();
  lensmc::Rng rng(1234u + 17u * stamp + 5u * exposures + (masked ? 1u : 0u));
  const std::vector<lensmc::GalaxyParams> truth = {{0.2, -0.1, 0.3, 0.0, 0.0},
                                                   {-0.3, 0.25, 0.45, 0.0, 0.0}};
  const int psf_size = kOver * 48;
  for (int e = 0; e < exposures; ++e) {
    lensmc::ConvolverConfig config;
    config.stamp_size = stamp;
    config.oversampling = kOver;
    const std::vector<double> psf = airy_psf(psf_size, 0.12 * (1.0 + (g_same_psf ? 0.0 : 0.03 * e)));
    const lensmc::PSFImage image{psf.data(), psf_size, psf_size, 0.5 * psf_size, 0.5 * psf_size};
    lensmc::ExposureStamp x;
    x.convolver = std::make_shared<const lensmc::PSFConvolver>(image, config);
    x.jacobian = lensmc::Jacobian{0.1, 0.0, 0.0, 0.1};
    const double c = stamp / 2;
    for (int k = 0; k < objects; ++k)
      x.positions.push_back({c + 0.37 * e + 6.0 * k, c - 0.21 * e - 4.0 * k});
    const lensmc::Likelihood model_only(s.bank, {[&] {
      lensmc::ExposureStamp m = x;
      m.data.assign(static_cast<std::size_t>(stamp) * stamp, 0.0);
      m.weight.assign(m.data.size(), 1.0);
      return m;
    }()});
    lensmc::LikelihoodWorkspace ws(model_only);
    std::vector<double> model(static_cast<std::size_t>(stamp) * stamp);
    const std::vector<double> fluxes = {300.0, 100.0, 150.0, 60.0};
    model_only.model(truth.data(), fluxes.data(), 0, ws, model.data());
    x.data.resize(model.size());
    x.weight.assign(model.size(), 1.0);
    for (std::size_t i = 0; i < model.size(); ++i) x.data[i] = model[i] + rng.normal();
    if (masked) {
      for (int i = 0; i < stamp; ++i)
        for (int j = 0; j < stamp; ++j) {
          double& w = x.weight[static_cast<std::size_t>(i) * stamp + j];
          w = 1.0 + 0.1 * std::sin(0.05 * (i + 2 * j));
          if ((i > c + 8 && i < c + 20 && j > c - 20 && j < c - 8) || j == c + 11) w = 0.0;
        }
    }
    s.exposures.push_back(std::move(x));
  }
  return s;
}

struct Timing {
  double value_us = 0, gradient_us = 0;          // wall
  double value_cpu_us = 0, gradient_cpu_us = 0;  // process CPU: steadier on a loaded machine
  long calls = 0;
};

double cpu_seconds() { return static_cast<double>(std::clock()) / CLOCKS_PER_SEC; }

/// Median wall time per call of `value` and of `gradient`, timed in alternating blocks.
template <class V, class G>
Timing time_pair(V&& value, G&& gradient, double seconds) {
  auto t0 = Clock::now();
  long warm = 0;
  while (seconds_since(t0) < 0.03 || warm < 5) {
    value();
    gradient();
    ++warm;
  }
  const int blocks = 9;
  const long calls = std::max(5L, static_cast<long>(seconds / blocks * warm / seconds_since(t0)));
  std::vector<double> v, g, vc, gc;
  for (int b = 0; b < blocks; ++b) {
    t0 = Clock::now();
    double c0 = cpu_seconds();
    for (long c = 0; c < calls; ++c) value();
    v.push_back(1e6 * seconds_since(t0) / calls);
    vc.push_back(1e6 * (cpu_seconds() - c0) / calls);
    t0 = Clock::now();
    c0 = cpu_seconds();
    for (long c = 0; c < calls; ++c) gradient();
    g.push_back(1e6 * seconds_since(t0) / calls);
    gc.push_back(1e6 * (cpu_seconds() - c0) / calls);
  }
  return {median(v), median(g), median(vc), median(gc), calls};
}

std::vector<lensmc::GalaxyParams> jittered(const lensmc::GalaxyParams& p0) {
  std::vector<lensmc::GalaxyParams> params;
  for (int k = 0; k < 97; ++k)
    params.push_back({p0.e1 + 0.01 * std::sin(k), p0.e2 + 0.01 * std::cos(k),
                      p0.re * (1.0 + 0.02 * std::sin(1.7 * k)), p0.du + 0.01 * std::sin(2.3 * k),
                      p0.dv + 0.01 * std::cos(2.9 * k)});
  return params;
}

void run_marginal(int stamp, int exposures, bool masked, double seconds, const char* only,
                  int only_calls = 0) {
  const Setup s = make_setup(stamp, exposures, masked, 1);
  const lensmc::Likelihood l(s.bank, s.exposures);
  lensmc::LikelihoodWorkspace ws(l);
  const auto params = jittered({0.22, -0.12, 0.32, 0.01, -0.01});
  double checksum = 0, g[lensmc::Likelihood::kMarginalParameters];
  std::size_t k = 0, j = 0;
  auto value = [&] { checksum += l.marginal(params[k++ % params.size()], ws); };
  auto gradient = [&] {
    checksum += l.marginal_gradient(params[j++ % params.size()], ws, g) + g[0];
  };
  if (only) {
    const std::string mode = only;
    for (int c = 0; c < only_calls; ++c) {
      if (mode != "gradient") value();
      if (mode != "value") gradient();
    }
    std::printf("{\"checksum\": %.17g}\n", checksum);
    return;
  }
  const Timing t = time_pair(value, gradient, seconds);
  std::printf(
      "{\"form\": \"marginal\", \"stamp\": %d, \"exposures\": %d, \"weights\": \"%s\", "
      "\"value_us\": %.4g, \"value_gradient_us\": %.4g, \"ratio\": %.3f, "
      "\"value_cpu_us\": %.4g, \"value_gradient_cpu_us\": %.4g, \"cpu_ratio\": %.3f, "
      "\"calls\": %ld, \"checksum\": %.6g}\n",
      stamp, exposures, masked ? "masked" : "uniform", t.value_us, t.gradient_us,
      t.gradient_us / t.value_us, t.value_cpu_us, t.gradient_cpu_us,
      t.gradient_cpu_us / t.value_cpu_us, t.calls, checksum);
  std::fflush(stdout);
}

void run_joint(int stamp, int exposures, bool masked, double seconds) {
  const Setup s = make_setup(stamp, exposures, masked, 2);
  const lensmc::Likelihood l(s.bank, s.exposures);
  lensmc::LikelihoodWorkspace ws(l);
  const auto a = jittered({0.22, -0.12, 0.32, 0.01, -0.01});
  const auto b = jittered({-0.28, 0.2, 0.42, -0.01, 0.02});
  const double fluxes[4] = {290.0, 110.0, 140.0, 70.0};
  double checksum = 0, g[2 * lensmc::Likelihood::kJointParameters];
  std::size_t k = 0, j = 0;
  auto value = [&] {
    const lensmc::GalaxyParams p[2] = {a[k % a.size()], b[k % b.size()]};
    ++k;
    checksum += l.joint(p, fluxes, ws);
  };
  auto gradient = [&] {
    const lensmc::GalaxyParams p[2] = {a[j % a.size()], b[j % b.size()]};
    ++j;
    checksum += l.joint_gradient(p, fluxes, ws, g) + g[0];
  };
  const Timing t = time_pair(value, gradient, seconds);
  std::printf(
      "{\"form\": \"joint2\", \"stamp\": %d, \"exposures\": %d, \"weights\": \"%s\", "
      "\"value_us\": %.4g, \"value_gradient_us\": %.4g, \"ratio\": %.3f, "
      "\"value_cpu_us\": %.4g, \"value_gradient_cpu_us\": %.4g, \"cpu_ratio\": %.3f, "
      "\"calls\": %ld, \"checksum\": %.6g}\n",
      stamp, exposures, masked ? "masked" : "uniform", t.value_us, t.gradient_us,
      t.gradient_us / t.value_us, t.value_cpu_us, t.gradient_cpu_us,
      t.gradient_cpu_us / t.value_cpu_us, t.calls, checksum);
  std::fflush(stdout);
}

void run_optimiser(int galaxies) {
  lensmc::Rng rng(777);
  const lensmc::GradientAlgorithm algorithms[] = {lensmc::GradientAlgorithm::none,
                                                  lensmc::GradientAlgorithm::lbfgs,
                                                  lensmc::GradientAlgorithm::tnewton,
                                                  lensmc::GradientAlgorithm::slsqp};
  for (int g = 0; g < galaxies; ++g) {
    // A galaxy of the simulated population: |e| ≤ 0.5, r_e 0.15-0.6", B/T 0-0.5, SNR 10-200.
    const double e = 0.5 * std::sqrt(rng.uniform()), angle = 6.283185307179586 * rng.uniform();
    const double re = 0.15 * std::pow(4.0, rng.uniform()), bt = 0.5 * rng.uniform();
    const double snr = 10.0 * std::pow(20.0, rng.uniform());
    const lensmc::GalaxyParams truth{e * std::cos(angle), e * std::sin(angle), re, 0.01, -0.01};
    Setup s = make_setup(96, 1, true, 1);
    {
      // Re-render the data for this galaxy at this SNR (make_setup's galaxy is fixed).
      lensmc::ExposureStamp& x = s.exposures[0];
      std::vector<double> weight = x.weight;
      x.weight.assign(weight.size(), 1.0);
      x.data.assign(weight.size(), 0.0);
      const lensmc::Likelihood model_only(s.bank, {x});
      lensmc::LikelihoodWorkspace ws(model_only);
      std::vector<double> model(x.data.size());
      const double unit[2] = {1.0 - bt, bt};
      model_only.model(&truth, unit, 0, ws, model.data());
      double norm = 0.0;
      for (double m : model) norm += m * m;
      const double flux = snr / std::sqrt(norm);  // optimal SNR with σ = 1
      for (std::size_t i = 0; i < model.size(); ++i) x.data[i] = flux * model[i] + rng.normal();
      x.weight = weight;
    }
    const lensmc::Likelihood l(s.bank, s.exposures);
    lensmc::LikelihoodWorkspace ws(l);
    long values = 0, gradients = 0;
    auto value = [&](const double* p) {
      ++values;
      return l.marginal({p[0], p[1], p[2], p[3], p[4]}, ws);
    };
    auto both = [&](const double* p, double* gradient) {
      ++gradients;
      return l.marginal_gradient({p[0], p[1], p[2], p[3], p[4]}, ws, gradient);
    };
    Eigen::VectorXd start(5), lower(5), upper(5), step(5);
    start << 0.0, 0.0, 1.3 * re, 0.0, 0.0;
    lower << -0.7, -0.7, 0.0, -0.3, -0.3;  // |e| < 1 everywhere in the box
    upper << 0.7, 0.7, 2.0, 0.3, 0.3;
    step << 0.1, 0.1, 0.1, 0.05, 0.05;
    lensmc::OptimiserConfig tight;
    tight.tolerance = 1e-9;
    tight.simplex_evaluations = 4000;
    tight.simplex_restarts = 10;
    // The reference: the better of a tightly converged simplex and a tightly converged L-BFGS.
    lensmc::OptimiserResult reference = lensmc::maximise(value, start, lower, upper, step, tight, 5);
    lensmc::OptimiserConfig tight_lbfgs;
    tight_lbfgs.gradient_algorithm = lensmc::GradientAlgorithm::lbfgs;
    tight_lbfgs.gradient_tolerance = 1e-10;
    tight_lbfgs.gradient_evaluations = 2000;
    const lensmc::OptimiserResult polished =
        lensmc::maximise(value, both, reference.x, lower, upper, step, tight_lbfgs, 5);
    if (polished.ok && polished.value > reference.value) reference = polished;
    // σ from -H⁻¹, H by central differences of the analytic gradient at the reference.
    Eigen::MatrixXd h(5, 5);
    for (int i = 0; i < 5; ++i) {
      Eigen::VectorXd p = reference.x, q = reference.x;
      p[i] += 1e-5;
      q[i] -= 1e-5;
      if (q[i] < lower[i]) {  // one-sided at a bound
        q[i] = reference.x[i];
        p[i] += 1e-5;
      }
      double gp[5], gq[5];
      both(p.data(), gp);
      both(q.data(), gq);
      for (int j = 0; j < 5; ++j) h(j, i) = (gp[j] - gq[j]) / 2e-5;
    }
    const Eigen::MatrixXd covariance = -(0.5 * (h + h.transpose())).inverse();
    for (lensmc::GradientAlgorithm algorithm : algorithms) {
      lensmc::OptimiserConfig config;
      config.gradient_algorithm = algorithm;
      values = gradients = 0;
      const auto t0 = Clock::now();
      const lensmc::OptimiserResult r = lensmc::maximise(value, both, start, lower, upper, step, config, 5);
      const double ms = 1e3 * seconds_since(t0);
      double worst = 0.0;
      for (int i = 0; i < 5; ++i)
        worst = std::max(worst, std::abs(r.x[i] - reference.x[i]) / std::sqrt(covariance(i, i)));
      std::printf(
          "{\"galaxy\": %d, \"snr\": %.1f, \"re\": %.3f, \"algorithm\": \"%s\", "
          "\"value_calls\": %ld, \"gradient_calls\": %ld, \"ms\": %.3f, "
          "\"max_offset_sigma\": %.4f, \"delta_lnl\": %.3g, \"fallback\": %s}\n",
          g, snr, re, lensmc::to_string(algorithm), values, gradients, ms, worst,
          reference.value - r.value, r.gradient_fallback ? "true" : "false");
      std::fflush(stdout);
    }
  }
}

}  // namespace

int main(int argc, char** argv) {
  double seconds = 0.4;
  for (int a = 1; a < argc; ++a) {
    const std::string arg = argv[a];
    if (arg == "--same-psf") {
      g_same_psf = true;
    } else if (arg == "--seconds" && a + 1 < argc) {
      seconds = std::atof(argv[++a]);
    } else if (arg == "--optimiser" && a + 1 < argc) {
      run_optimiser(std::atoi(argv[++a]));
      return 0;
    } else if (arg == "--only" && a + 4 < argc) {
      const int stamp = std::atoi(argv[a + 1]), exposures = std::atoi(argv[a + 2]);
      const bool masked = std::string(argv[a + 3]) == "masked";
      const int calls = a + 5 < argc ? std::atoi(argv[a + 5]) : 2000;
      run_marginal(stamp, exposures, masked, 0.0, argv[a + 4], calls);
      return 0;
    } else {
      std::fprintf(stderr, "usage: %s [--same-psf] [--seconds S] [--only STAMP EXPOSURES masked|uniform "
                           "value|gradient|both [CALLS]]\n", argv[0]);
      return 2;
    }
  }
  for (int stamp : {64, 96, 128})
    for (int exposures : {1, 4})
      for (bool masked : {false, true}) run_marginal(stamp, exposures, masked, seconds, nullptr);
  for (bool masked : {false, true}) run_joint(96, 1, masked, seconds);
  return 0;
}
