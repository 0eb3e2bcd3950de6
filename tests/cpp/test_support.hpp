#pragma once
// Helpers shared by the C++ tests.

#include <gtest/gtest.h>
#include <lensmc/errors.hpp>
#include <lensmc/psf_convolver.hpp>
#include <lensmc/template_bank.hpp>

#include <cmath>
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

}  // namespace lensmc::testing
