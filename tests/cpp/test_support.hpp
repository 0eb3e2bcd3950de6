#pragma once
// Helpers shared by the C++ tests.

#include <gtest/gtest.h>
#include <lensmc/errors.hpp>
#include <lensmc/galaxy_renderer.hpp>
#include <lensmc/likelihood.hpp>
#include <lensmc/psf_convolver.hpp>
#include <lensmc/rng.hpp>
#include <lensmc/template_bank.hpp>

#include <array>
#include <cmath>
#include <cstdint>
#include <exception>
#include <memory>
#include <string>
#include <vector>

namespace lensmc::testing {

/// Expect `f()` to throw lensmc::InvalidArgument whose message contains `name` (any other
/// exception, or none, fails the test).
template <class F>
void expect_invalid_argument_naming(F&& f, const std::string& name) {
  try {
    f();
    ADD_FAILURE() << "no exception; expected one naming " << name;
  } catch (const lensmc::InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find(name), std::string::npos)
        << "message \"" << e.what() << "\" does not name " << name;
  } catch (const std::exception& e) {
    ADD_FAILURE() << "not an InvalidArgument: " << e.what();
  }
}

/// The default template bank, built once per test program.
inline std::shared_ptr<const TemplateBank> shared_bank() {
  static const auto bank = std::make_shared<const TemplateBank>();
  return bank;
}

/// A convolver of a round Gaussian PSF of σ = `sigma` arcsec sampled on the ×3 grid of
/// `pixel`-arcsec pixels (45 × 45, odd, unit sum), for stamps of `stamp_size` pixels.
inline std::shared_ptr<const PSFConvolver> round_gaussian_convolver(int stamp_size, double pixel,
                                                                    double sigma = 0.08) {
  const int size = 45;
  const double centre = (size - 1) / 2, step = pixel / 3;
  std::vector<double> psf(size * size);
  double sum = 0;
  for (int i = 0; i < size; ++i)
    for (int j = 0; j < size; ++j) {
      const double r2 = (std::pow(i - centre, 2) + std::pow(j - centre, 2)) * step * step;
      sum += psf[i * size + j] = std::exp(-0.5 * r2 / (sigma * sigma));
    }
  for (double& v : psf) v /= sum;
  ConvolverConfig config;
  config.stamp_size = stamp_size;
  return std::make_shared<const PSFConvolver>(PSFImage{psf.data(), size, size}, config);
}

/// A galaxy of a simulated stamp: its shape and offset, its fluxes and its nominal
/// position (0-based pixels of the stamp).
struct StampGalaxy {
  GalaxyParams params;
  double flux_disc = 0, flux_bulge = 0;
  std::array<double, 2> position = {0, 0};
};

/// A likelihood of one square exposure of `galaxies` (each params' du, dv an offset from its
/// nominal position), rendered with the shared bank and `convolver` on `pixel`-arcsec
/// pixels, plus Gaussian noise of rms `sigma` drawn from `seed`; weights 1/σ².
inline std::unique_ptr<Likelihood> simulate_likelihood(
    const std::vector<StampGalaxy>& galaxies, std::uint64_t seed,
    const std::shared_ptr<const PSFConvolver>& convolver, double pixel, double sigma = 1.0) {
  const int stamp = convolver->stamp_size();
  const Jacobian jacobian{pixel, 0.0, 0.0, pixel};
  const GalaxyRenderer renderer(shared_bank(), convolver, jacobian);
  RenderWorkspace ws(*convolver);
  const int pixels = stamp * stamp;
  std::vector<double> image(pixels, 0.0), disc(pixels), bulge(pixels);
  ExposureStamp x;
  for (const StampGalaxy& g : galaxies) {
    GalaxyParams p = g.params;
    p.du += pixel * (g.position[0] - stamp / 2);
    p.dv += pixel * (g.position[1] - stamp / 2);
    renderer.render(p, ws, disc.data(), bulge.data());
    for (int i = 0; i < pixels; ++i) image[i] += g.flux_disc * disc[i] + g.flux_bulge * bulge[i];
    x.positions.push_back(g.position);
  }
  Rng rng(seed);
  for (double& v : image) v += sigma * rng.normal();
  x.data = image;
  x.weight.assign(pixels, 1.0 / (sigma * sigma));
  x.convolver = convolver;
  x.jacobian = jacobian;
  return std::make_unique<Likelihood>(shared_bank(), std::vector<ExposureStamp>{x});
}

}  // namespace lensmc::testing
