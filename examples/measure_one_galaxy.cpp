// measure_one_galaxy: how a C++ processing element embeds lensmc to measure one object group.
//
// It uses only the installed public API (find_package(lensmc) + lensmc::lensmc):
//   1. build the PSF convolver of an exposure from an oversampled PSF image;
//   2. (here) simulate a noisy stamp of one galaxy with the library's own renderer — in a real
//      pipeline the stamp, weights and local WCS come from the exposure instead;
//   3. describe the exposure (data, inverse-variance weights, PSF, local WCS Jacobian, the
//      object's pixel position) and construct a Likelihood;
//   4. call measure_group and read the per-object results and flags.
//
// Usage: measure_one_galaxy [seed]
// Exit status: 0 on a clean measurement, 1 if the measurement is flagged as failed or far
// from the simulated truth, 2 if the library rejected an argument.
#include <lensmc/errors.hpp>           // lensmc::Error, lensmc::InvalidArgument
#include <lensmc/flags.hpp>            // kFlagTable: every flag's name, bit and meaning
#include <lensmc/galaxy_renderer.hpp>  // GalaxyRenderer, GalaxyParams, Jacobian
#include <lensmc/likelihood.hpp>       // ExposureStamp, Likelihood
#include <lensmc/measure.hpp>          // MeasureConfig, measure_group, ObjectMeasurement
#include <lensmc/psf_convolver.hpp>    // PSFImage, ConvolverConfig, PSFConvolver
#include <lensmc/rng.hpp>              // Rng: the library's seeded random numbers
#include <lensmc/template_bank.hpp>    // TemplateBank
#include <lensmc/version.hpp>          // lensmc::version

#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <memory>
#include <string>
#include <vector>

namespace {

constexpr int kStamp = 64;           // native pixels on a side
constexpr int kOversampling = 3;     // the PSF image and the model grid are 3x finer
constexpr double kPixelScale = 0.1;  // arcsec per native pixel

/// A Moffat PSF (beta = 3, FWHM 0.18") on the oversampled grid: odd size, centred on the
/// central pixel, WITHOUT the pixel response (the convolver applies the exact pixel top-hat).
/// A real pipeline passes its PSF model image here instead. The convolver normalises the
/// image to unit sum and validates it (finite, positive sum, centred).
std::vector<double> moffat_psf(int size) {
  const double beta = 3.0, fwhm = 0.18;  // arcsec
  const double alpha = fwhm / (2.0 * std::sqrt(std::pow(2.0, 1.0 / beta) - 1.0));
  const double step = kPixelScale / kOversampling, centre = (size - 1) / 2;
  std::vector<double> psf(static_cast<std::size_t>(size) * size);
  for (int i = 0; i < size; ++i)
    for (int j = 0; j < size; ++j) {
      const double r = std::hypot(i - centre, j - centre) * step;
      psf[i * size + j] = std::pow(1.0 + (r / alpha) * (r / alpha), -beta);
    }
  return psf;
}

/// Names of the set flag bits, from the library's flag table (engine and pipeline flags).
std::string describe(std::uint32_t flags) {
  std::string text;
  for (const lensmc::FlagSpec& flag : lensmc::kFlagTable)
    if (flags & flag.bit) text += std::string(text.empty() ? "" : ",") + flag.name;
  return text.empty() ? "none" : text;
}

}  // namespace

int main(int argc, char** argv) {
  const std::uint64_t seed = argc > 1 ? std::strtoull(argv[1], nullptr, 10) : 1;
  try {
    // --- Process start-up: build once, share read-only between threads and objects. ------
    // The radial templates of the disc and bulge profiles (the paper's defaults).
    const auto bank = std::make_shared<const lensmc::TemplateBank>();

    // --- Per exposure: the PSF on this stamp size's Fourier grid. --------------------------
    // One convolver serves every object of the exposure measured on 64-pixel stamps; cache it.
    const int psf_size = 3 * 25;  // odd: the centre is the central pixel
    const std::vector<double> psf = moffat_psf(psf_size);
    lensmc::ConvolverConfig convolver_config;
    convolver_config.stamp_size = kStamp;
    convolver_config.oversampling = kOversampling;
    const auto convolver = std::make_shared<const lensmc::PSFConvolver>(
        lensmc::PSFImage{psf.data(), psf_size, psf_size}, convolver_config);

    // Local WCS at the object: pixel offsets -> tangent-plane arcsec. Here north up, east
    // left, 0.1" pixels; a pipeline fits it from the exposure's WCS around the group.
    const lensmc::Jacobian jacobian{kPixelScale, 0.0, 0.0, kPixelScale};

    // --- Simulate one galaxy (stands in for cutting a stamp out of an exposure). -----------
    // Shape and position: ellipticity (e1, e2), disc scale length r_e (arcsec), and an
    // offset from the stamp's nominal centre, pixel (N/2, N/2), in arcsec.
    const lensmc::GalaxyParams truth{0.25, -0.10, 0.35, 0.02, -0.01};
    const double flux_disc = 800.0, flux_bulge = 200.0;  // e-/s
    const double sigma = 1.0;                            // pixel noise, e-/s
    const lensmc::GalaxyRenderer renderer(bank, convolver, jacobian);
    lensmc::RenderWorkspace workspace(*convolver);
    std::vector<double> disc(kStamp * kStamp), bulge(kStamp * kStamp);
    renderer.render(truth, workspace, disc.data(), bulge.data());  // unit-flux components

    lensmc::Rng noise(seed);
    lensmc::ExposureStamp stamp;
    stamp.data.resize(kStamp * kStamp);
    for (int i = 0; i < kStamp * kStamp; ++i)
      stamp.data[i] = flux_disc * disc[i] + flux_bulge * bulge[i] + sigma * noise.normal();
    // Inverse-variance weights; 0 marks pixels to ignore (masked, other objects, off-image).
    // Data under a zero weight are never read, so NaN there is fine.
    stamp.weight.assign(kStamp * kStamp, 1.0 / (sigma * sigma));
    stamp.weight[5 * kStamp + 7] = 0.0;  // e.g. a cosmic ray
    stamp.data[5 * kStamp + 7] = NAN;
    stamp.convolver = convolver;
    stamp.jacobian = jacobian;
    // Nominal pixel position of each object of the group (0-based, pixel centres at
    // integers); the fit's offsets are measured from here.
    stamp.positions = {{kStamp / 2.0, kStamp / 2.0}};
    // Per-exposure astrometric correction (arcsec), for dithered exposures of one group.
    stamp.astrometric_du = 0.0;
    stamp.astrometric_dv = 0.0;

    // --- Per group: the likelihood over all exposures of the group (here one). -------------
    // The constructor validates everything and throws InvalidArgument naming the field.
    const lensmc::Likelihood likelihood(bank, {stamp});

    // --- Measure. -----------------------------------------------------------------------------
    lensmc::MeasureConfig config;  // the paper's defaults: 500 burn-in + 200 kept samples
    config.seed = 2024;            // run seed; each group's stream is (seed, first object id)
    const std::vector<std::uint64_t> ids = {1001};
    const std::vector<lensmc::ObjectMeasurement> results =
        lensmc::measure_group(likelihood, ids, config);

    // --- Read the result. Per-object problems are flags, never exceptions. -----------------
    const lensmc::ObjectMeasurement& m = results.at(0);
    std::printf("lensmc %s: measured object %llu\n", lensmc::version,
                static_cast<unsigned long long>(m.id));
    std::printf("  e1 = %+.4f +- %.4f   (truth %+.4f)\n", m.e1, std::sqrt(m.e_covariance(0, 0)),
                truth.e1);
    std::printf("  e2 = %+.4f +- %.4f   (truth %+.4f)\n", m.e2, std::sqrt(m.e_covariance(1, 1)),
                truth.e2);
    std::printf("  r_e = %.4f\"  (truth %.4f\")   offset = (%+.4f, %+.4f)\"\n", m.re, truth.re,
                m.du, m.dv);
    std::printf("  flux = %.1f e-/s (truth %.1f), bulge fraction %.3f (truth %.3f)\n", m.flux,
                flux_disc + flux_bulge, m.bulge_fraction, flux_bulge / (flux_disc + flux_bulge));
    std::printf("  SNR %.1f, chi2/dof %.4f, F-test p %.3g, shear weight %.3f\n", m.snr,
                m.chi2 / m.dof, m.ftest_pvalue, m.weight);
    std::printf("  MCMC: acceptance %.3f, likelihood calls %ld (optimiser %ld)\n", m.acceptance,
                m.likelihood_calls, m.optimiser_calls);
    std::printf("  flags: %s (definitions version %d)\n", describe(m.flags).c_str(),
                lensmc::kFlagsVersion);

    // A sanity verdict for this demonstration (and for the ctest that runs it).
    const std::uint32_t failure = lensmc::kFlagNoData | lensmc::kFlagOptimiserFailed |
                                  lensmc::kFlagSamplerFailed | lensmc::kFlagNonFinite;
    const double error = std::hypot(m.e1 - truth.e1, m.e2 - truth.e2);
    const bool ok = (m.flags & failure) == 0 && std::isfinite(m.e1) && std::isfinite(m.e2) &&
                    error < 0.05;
    std::printf("%s\n", ok ? "OK" : "FAILED: flagged, non-finite or far from the truth");
    return ok ? 0 : 1;
  } catch (const lensmc::InvalidArgument& e) {  // a bad argument: the message names it
    std::fprintf(stderr, "invalid argument: %s\n", e.what());
    return 2;
  } catch (const lensmc::Error& e) {
    std::fprintf(stderr, "lensmc error: %s\n", e.what());
    return 2;
  }
}
