// GalaxyRenderer and PSFConvolver: flux, an analytic point-source reference, positions,
// orientation under the Jacobian, PSF conventions and validation, and thread safety.
//
// Most checks use a Gaussian PSF because its pixel-integrated image is known in closed
// form (erf) and its second moments add to the galaxy's: that turns "looks right" into
// exact numbers for position, size and orientation.
#include <gtest/gtest.h>
#include <lensmc/errors.hpp>
#include <lensmc/galaxy_renderer.hpp>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <memory>
#include <random>
#include <string>
#include <thread>
#include <vector>

using lensmc::Components;
using lensmc::ConvolverConfig;
using lensmc::GalaxyParams;
using lensmc::GalaxyRenderer;
using lensmc::Jacobian;
using lensmc::PSFConvolver;
using lensmc::PSFImage;
using lensmc::RenderWorkspace;
using lensmc::TemplateBank;

namespace {

using Image = std::vector<double>;
using Offsets = std::vector<std::pair<double, double>>;
constexpr double kPi = 3.14159265358979323846;

std::shared_ptr<const TemplateBank> shared_bank() {
  static const auto bank = std::make_shared<const TemplateBank>();  // ~0.1 s: build once
  return bank;
}

/// Unit-sum Gaussian sampled on an ny × nx grid, centred at (cx, cy), widths in grid pixels.
Image gaussian(int nx, int ny, double cx, double cy, double sx, double sy) {
  Image g(static_cast<std::size_t>(nx) * ny);
  double sum = 0.0;
  for (int i = 0; i < ny; ++i)
    for (int j = 0; j < nx; ++j) {
      const double x = (j - cx) / sx, y = (i - cy) / sy;
      sum += g[i * nx + j] = std::exp(-0.5 * (x * x + y * y));
    }
  for (double& v : g) v /= sum;
  return g;
}

/// The PSF used by most tests: oversampled ×3, odd size, centred, axis-aligned elliptical
/// (σx ≠ σy catches a row/column mix-up) with widths of ~2 oversampled pixels.
constexpr int kOver = 3;
constexpr int kPsfSize = 75;
constexpr double kSigmaX = 2.0, kSigmaY = 2.6;  // oversampled pixels
const Image& test_psf() {
  static const Image psf = gaussian(kPsfSize, kPsfSize, 37, 37, kSigmaX, kSigmaY);
  return psf;
}
// Wide enough (σ ≥ 4/3 native px) that its transform is ~1e-16 at the native sampling
// frequency: pixel-sum moments then equal the continuous moments to rounding. With the
// ~0.7 px PSF above, the undersampled image's pixel centroid is biased by ~1e-5 px.
constexpr double kWideX = 4.0, kWideY = 4.6;
const Image& wide_psf() {
  static const Image psf = gaussian(kPsfSize, kPsfSize, 37, 37, kWideX, kWideY);
  return psf;
}
const Image& round_psf() {  // for the symmetry tests, which need a PSF invariant under them
  static const Image psf = gaussian(kPsfSize, kPsfSize, 37, 37, 2.3, 2.3);
  return psf;
}

ConvolverConfig config_for(int stamp, bool pixel_response = true, double threshold = 1e-6) {
  ConvolverConfig c;
  c.stamp_size = stamp;
  c.oversampling = kOver;
  c.pixel_response = pixel_response;
  c.support_threshold = threshold;
  return c;
}

std::shared_ptr<const PSFConvolver> convolver(const Image& psf, int size,
                                              const ConvolverConfig& config,
                                              const Image* bulge = nullptr) {
  const PSFImage image{psf.data(), size, size};
  if (!bulge) return std::make_shared<const PSFConvolver>(image, config);
  const PSFImage bulge_image{bulge->data(), size, size};
  return std::make_shared<const PSFConvolver>(image, config, &bulge_image);
}

/// Render one component and copy it out.
Image render(const GalaxyRenderer& r, const GalaxyParams& p, Components which) {
  RenderWorkspace ws(r.convolver());
  r.render(p, ws, which);
  const int c = which == Components::bulge ? 1 : 0;
  return Image(ws.image(c), ws.image(c) + r.stamp_size() * r.stamp_size());
}

double sum(const Image& im) {
  double s = 0.0;
  for (double v : im) s += v;
  return s;
}

double peak(const Image& im) { return *std::max_element(im.begin(), im.end()); }

double max_abs_difference(const Image& a, const Image& b) {
  double worst = 0.0;
  for (std::size_t i = 0; i < a.size(); ++i) worst = std::max(worst, std::abs(a[i] - b[i]));
  return worst;
}

/// Flux-weighted centroid and central second moments (pixels; x = column, y = row).
struct Moments {
  double x, y, xx, yy, xy;
};
Moments moments(const Image& im, int n) {
  double m0 = 0, mx = 0, my = 0;
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < n; ++j) {
      const double v = im[i * n + j];
      m0 += v;
      mx += v * j;
      my += v * i;
    }
  Moments m{mx / m0, my / m0, 0, 0, 0};
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < n; ++j) {
      const double v = im[i * n + j] / m0, dx = j - m.x, dy = i - m.y;
      m.xx += v * dx * dx;
      m.yy += v * dy * dy;
      m.xy += v * dx * dy;
    }
  return m;
}

/// Pixel position of the galaxy centre: nominal centre N/2 plus J⁻¹ (du, dv).
void expected_centre(const Jacobian& j, int n, double du, double dv, double& x0, double& y0) {
  const double det = j.determinant();
  x0 = n / 2 + (j.dvdy * du - j.dudy * dv) / det;
  y0 = n / 2 + (-j.dvdx * du + j.dudx * dv) / det;
}

/// Flux of a unit-integral Gaussian N(x0, σ²) in the native pixel [x - 1/2, x + 1/2],
/// summed over the periodic images of an N-pixel stamp (a Fourier renderer is periodic).
double pixel_integrated(int x, double x0, double sigma, int n) {
  double total = 0.0;
  for (int k = -1; k <= 1; ++k) {
    const double c = x0 + k * n, s = std::sqrt(2.0) * sigma;
    total += 0.5 * (std::erf((x + 0.5 - c) / s) - std::erf((x - 0.5 - c) / s));
  }
  return total;
}
double sampled(int x, double x0, double sigma, int n) {
  double total = 0.0;
  for (int k = -1; k <= 1; ++k) {
    const double d = (x - x0 - k * n) / sigma;
    total += std::exp(-0.5 * d * d) / (std::sqrt(2.0 * kPi) * sigma);
  }
  return total;
}

/// Largest |image - reference| for a point source at (x0, y0) through an axis-aligned
/// Gaussian PSF of widths (sx, sy) native pixels, pixel-integrated or sampled.
double error_vs_gaussian(const Image& im, int n, double x0, double y0, double sx, double sy,
                         bool pixel_response = true) {
  double worst = 0.0;
  for (int i = 0; i < n; ++i)
    for (int k = 0; k < n; ++k) {
      const double expected = pixel_response
                                  ? pixel_integrated(k, x0, sx, n) * pixel_integrated(i, y0, sy, n)
                                  : sampled(k, x0, sx, n) * sampled(i, y0, sy, n);
      worst = std::max(worst, std::abs(im[i * n + k] - expected));
    }
  return worst;
}

/// <r²> of the truncated profile exp(-r/h), r ≤ R, in units of h²:
/// ∫ r³ e^{-r} / ∫ r e^{-r} over [0, R/h], via the incomplete gamma function of integer order.
double mean_r2_truncated_exponential(double cut) {
  const double e = std::exp(-cut);
  const double num = 6.0 * (1.0 - e * (1 + cut + cut * cut / 2 + cut * cut * cut / 6));
  const double den = 1.0 - e * (1 + cut);
  return num / den;
}

const Jacobian kIdentity{0.1, 0.0, 0.0, 0.1};
// Sheared, rotated, anisotropic and with a negative-parity variant: a J, Jᵀ or J⁻ᵀ mix-up
// moves the galaxy or its axes visibly for these.
const Jacobian kSkewed{0.093, 0.021, -0.017, 0.108};
const Jacobian kMirrored{-0.101, 0.012, 0.009, 0.097};

// ---------------------------------------------------------------------------------------
// (a) Every component holds unit flux: with the pixel top-hat, the native DC bin receives
// only the model's k = 0 term, so this holds to rounding for any galaxy, PSF or Jacobian.
TEST(Render, UnitFluxForManyParameters) {
  const Image& psf = test_psf();
  const Image bulge_psf = gaussian(kPsfSize, kPsfSize, 37, 37, 1.5, 1.5);
  for (int n : {32, 33, 64}) {
    for (bool separate : {false, true}) {
      auto conv = convolver(psf, kPsfSize, config_for(n), separate ? &bulge_psf : nullptr);
      for (const Jacobian& j : {kIdentity, kSkewed, kMirrored}) {
        const GalaxyRenderer r(shared_bank(), conv, j);
        RenderWorkspace ws(*conv);
        for (const GalaxyParams& p :
             {GalaxyParams{0, 0, 0, 0, 0}, GalaxyParams{0.3, -0.2, 0.05, 0.1, -0.2},
              GalaxyParams{-0.7, 0.5, 0.3, -0.3, 0.3}, GalaxyParams{0.0, 0.95, 1.0, 0.05, 0.0},
              GalaxyParams{0.1, 0.1, 2.0, 0.0, 0.2}}) {
          r.render(p, ws, Components::both);
          const std::size_t pixels = static_cast<std::size_t>(n) * n;
          EXPECT_NEAR(sum(Image(ws.image(0), ws.image(0) + pixels)), 1.0, 1e-12)
              << "disc n=" << n << " re=" << p.re;
          EXPECT_NEAR(sum(Image(ws.image(1), ws.image(1) + pixels)), 1.0, 1e-12)
              << "bulge n=" << n << " re=" << p.re;
        }
      }
    }
  }
}

// (b) A point source (re = 0) through a Gaussian PSF is the pixel-integrated Gaussian at
// the offset position, J⁻¹ (du, dv) from the nominal centre: exact up to the PSF's
// sampling aliasing (~1e-11 here). Support threshold 0 so that nothing is left out.
TEST(Render, PointSourceMatchesPixelIntegratedGaussian) {
  const Image& psf = test_psf();
  const double sx = kSigmaX / kOver, sy = kSigmaY / kOver;  // native pixels
  for (int n : {32, 33, 48}) {
    for (bool pixel_response : {true, false}) {
      auto conv = convolver(psf, kPsfSize, config_for(n, pixel_response, 0.0));
      for (const Jacobian& j : {kIdentity, kSkewed, kMirrored}) {
        const GalaxyRenderer r(shared_bank(), conv, j);
        for (const auto& [du, dv] : Offsets{{0.0, 0.0}, {0.137, -0.262}, {-0.3, 0.05}}) {
          const Image im = render(r, GalaxyParams{0.4, -0.3, 0.0, du, dv}, Components::disc);
          double x0, y0;
          expected_centre(j, n, du, dv, x0, y0);
          EXPECT_LT(error_vs_gaussian(im, n, x0, y0, sx, sy, pixel_response), 1e-9 * peak(im))
              << "n=" << n << " pixel_response=" << pixel_response << " du=" << du;
        }
      }
    }
  }
}

// The default support threshold drops frequencies where |PSF FT × pixel| ≤ 1e-6; check
// the documented error bound on the same reference.
TEST(Render, DefaultSupportThresholdStaysWithinItsBound) {
  const int n = 48;
  auto conv = convolver(test_psf(), kPsfSize, config_for(n));
  EXPECT_LT(conv->support_fraction(), 0.5);  // the cut does skip most of the grid
  // ConvolverConfig's documented bound: threshold × (skipped frequencies) / N² of the flux.
  const double kept = static_cast<double>(conv->frequency_count());
  const double bound = 1e-6 * (kept / conv->support_fraction() - kept) / (n * n);
  const GalaxyRenderer r(shared_bank(), conv, kSkewed);
  const Image im = render(r, GalaxyParams{0, 0, 0.0, 0.11, 0.07}, Components::disc);
  double x0, y0;
  expected_centre(kSkewed, n, 0.11, 0.07, x0, y0);
  EXPECT_LT(error_vs_gaussian(im, n, x0, y0, kSigmaX / kOver, kSigmaY / kOver), bound);
}

// (c) The centroid of an extended, elliptical galaxy moves by J⁻¹ (du, dv) pixels, and the
// renderer's astrometric offset adds to the galaxy's. With the wide PSF and no support cut
// this is exact to ~1e-11 px (the default cut alone moves centroids by ~3e-7 px).
TEST(Render, CentroidFollowsInverseJacobian) {
  const int n = 64;
  auto conv = convolver(wide_psf(), kPsfSize, config_for(n, true, 0.0));
  for (const Jacobian& j : {kIdentity, kSkewed, kMirrored}) {
    const GalaxyRenderer r(shared_bank(), conv, j);
    const GalaxyRenderer shifted(shared_bank(), conv, j, 0.04, -0.07);
    for (const auto& [du, dv] : Offsets{{0.0, 0.0}, {0.25, 0.0}, {0.0, -0.25}, {-0.17, 0.29}}) {
      for (Components c : {Components::disc, Components::bulge}) {
        const Moments m = moments(render(r, GalaxyParams{0.2, -0.1, 0.15, du, dv}, c), n);
        double x0, y0;
        expected_centre(j, n, du, dv, x0, y0);
        // 1e-8 px: the render table's cubic interpolation leaves ~3e-9 px.
        EXPECT_NEAR(m.x, x0, 1e-8) << "du=" << du << " dv=" << dv;
        EXPECT_NEAR(m.y, y0, 1e-8) << "du=" << du << " dv=" << dv;
        const Moments s = moments(render(shifted, GalaxyParams{0.2, -0.1, 0.15, du, dv}, c), n);
        expected_centre(j, n, du + 0.04, dv - 0.07, x0, y0);
        EXPECT_NEAR(s.x, x0, 1e-8);
        EXPECT_NEAR(s.y, y0, 1e-8);
      }
    }
  }
}

// (d) Size and orientation. On the tangent plane the galaxy's covariance is
// s r_e² R(φ) diag(1, q²) R(φ)ᵀ (semi-major axis r_e, q = (1-|e|)/(1+|e|), φ = arg(e)/2);
// in pixels it is J⁻¹ C J⁻ᵀ, plus the PSF's and the pixel top-hat's (1/12) variances.
// This pins e1 > 0 to "elongated along u", e2 > 0 to the u = v diagonal, the semi-major-axis
// convention and the mapping through J for any Jacobian, flips and rotations included.
TEST(Render, SecondMomentsFollowEllipticityAndJacobian) {
  const int n = 96;
  auto conv = convolver(wide_psf(), kPsfSize, config_for(n, true, 0.0));
  const double psf_xx = std::pow(kWideX / kOver, 2) + 1.0 / 12.0;
  const double psf_yy = std::pow(kWideY / kOver, 2) + 1.0 / 12.0;
  const TemplateBank& bank = *shared_bank();
  const double rh = bank.config().bulge_size_ratio, ab = bank.config().bulge_sersic_b();
  // Per-axis <x²> = <r²>/2 in units of r_e², for the disc and the bulge (scale r_h / a_b).
  const double s_disc = 0.5 * mean_r2_truncated_exponential(bank.config().disc_truncation);
  const double s_bulge = 0.5 * std::pow(rh / ab, 2) *
                         mean_r2_truncated_exponential(bank.config().bulge_truncation * ab);
  const Jacobian rotated{0.0, 0.1, -0.1, 0.0};  // u along +y, v along -x
  for (const Jacobian& j : {kIdentity, kSkewed, kMirrored, rotated}) {
    const GalaxyRenderer r(shared_bank(), conv, j);
    const double det = j.determinant();
    const double a[4] = {j.dvdy / det, -j.dudy / det, -j.dvdx / det, j.dudx / det};  // J⁻¹
    for (const auto& [e1, e2] : Offsets{{0.0, 0.0}, {0.5, 0.0}, {0.0, 0.5}, {-0.3, 0.4}}) {
      for (Components c : {Components::disc, Components::bulge}) {
        const double re = c == Components::disc ? 0.25 : 1.2;  // both well resolved
        const double s = (c == Components::disc ? s_disc : s_bulge) * re * re;
        const double e = std::hypot(e1, e2), q = (1 - e) / (1 + e), phi = 0.5 * std::atan2(e2, e1);
        const double cs = std::cos(phi), sn = std::sin(phi);
        const double cuu = s * (cs * cs + q * q * sn * sn), cvv = s * (sn * sn + q * q * cs * cs);
        const double cuv = s * (1 - q * q) * cs * sn;
        // J⁻¹ C J⁻ᵀ
        const double t11 = a[0] * cuu + a[1] * cuv, t12 = a[0] * cuv + a[1] * cvv;
        const double t21 = a[2] * cuu + a[3] * cuv, t22 = a[2] * cuv + a[3] * cvv;
        const double xx = t11 * a[0] + t12 * a[1] + psf_xx;
        const double xy = t11 * a[2] + t12 * a[3];
        const double yy = t21 * a[2] + t22 * a[3] + psf_yy;
        const Moments m = moments(render(r, GalaxyParams{e1, e2, re, 0.03, -0.02}, c), n);
        // 1e-7 relative: the render table's cubics leave ~3e-8 (the quintic table 1e-9).
        const double tol = 1e-7 * (xx + yy);
        EXPECT_NEAR(m.xx, xx, tol) << "e=(" << e1 << "," << e2 << ") dudx=" << j.dudx;
        EXPECT_NEAR(m.yy, yy, tol) << "e=(" << e1 << "," << e2 << ") dudx=" << j.dudx;
        EXPECT_NEAR(m.xy, xy, tol) << "e=(" << e1 << "," << e2 << ") dudx=" << j.dudx;
      }
    }
  }
}

// The same statements as exact image symmetries, independent of any moment formula.
TEST(Render, FlippedAndRotatedJacobiansTransformTheImage) {
  const int n = 48, c = n / 2;
  auto conv = convolver(round_psf(), kPsfSize, config_for(n));
  const GalaxyRenderer plain(shared_bank(), conv, kIdentity);
  const GalaxyRenderer flipped(shared_bank(), conv, Jacobian{-0.1, 0.0, 0.0, 0.1});
  const GalaxyRenderer rotated(shared_bank(), conv, Jacobian{0.0, 0.1, -0.1, 0.0});
  const GalaxyParams p{0.45, 0.2, 0.2, 0.07, -0.12};
  const Image a = render(plain, p, Components::disc);
  const Image f = render(flipped, p, Components::disc);
  const Image t = render(rotated, p, Components::disc);
  auto at = [&](const Image& im, int dx, int dy) {  // pixel offset from the centre, periodic
    return im[((c + dy + n) % n) * n + (c + dx + n) % n];
  };
  double flip_error = 0.0, rotation_error = 0.0;
  for (int dy = -c; dy < c; ++dy)
    for (int dx = -c; dx < c; ++dx) {
      // dudx < 0: u = -0.1 dx, so the image is mirrored in x.
      flip_error = std::max(flip_error, std::abs(at(f, dx, dy) - at(a, -dx, dy)));
      // u = 0.1 dy, v = -0.1 dx: the pixel (dx, dy) sees what (dy, -dx) sees unrotated.
      rotation_error = std::max(rotation_error, std::abs(at(t, dx, dy) - at(a, dy, -dx)));
    }
  EXPECT_LT(flip_error, 1e-13 * peak(a));
  EXPECT_LT(rotation_error, 1e-13 * peak(a));
  // And the plain orientation itself: e1 > 0 is longer along x = u, e2 > 0 along x = y.
  const Moments m1 = moments(render(plain, GalaxyParams{0.4, 0, 0.3, 0, 0}, Components::disc), n);
  EXPECT_GT(m1.xx, 1.5 * m1.yy);
  const Moments m2 = moments(render(plain, GalaxyParams{0, 0.4, 0.3, 0, 0}, Components::disc), n);
  EXPECT_GT(m2.xy, 0.2 * m2.xx);
  const Moments r1 = moments(render(rotated, GalaxyParams{0.4, 0, 0.3, 0, 0}, Components::disc), n);
  EXPECT_GT(r1.yy, 1.5 * r1.xx);
}

// (e) An even-sized PSF with an explicit centre is the same PSF as that array padded to an
// odd size (one zero row and column) with its centre on the central pixel. A PSF sampled
// symmetrically about the geometric centre of an even array ((n-1)/2, a half-pixel
// fractional centre) must reproduce the analytic reference as well.
TEST(Render, EvenPsfWithExplicitCentreMatchesOddConvention) {
  const int even = 60, n = 32;
  // Elliptical and tilted so that any transposition or reflection would show.
  Image psf(even * even);
  for (int i = 0; i < even; ++i)
    for (int j = 0; j < even; ++j) {
      const double x = j - even / 2, y = i - even / 2;
      psf[i * even + j] = std::exp(-0.5 * (x * x / 5.0 + y * y / 8.0 + 0.6 * x * y / 6.0));
    }
  Image padded((even + 1) * (even + 1), 0.0);
  for (int i = 0; i < even; ++i)
    std::copy_n(&psf[i * even], even, &padded[i * (even + 1)]);
  const ConvolverConfig config = config_for(n);
  const auto a = std::make_shared<const PSFConvolver>(
      PSFImage{psf.data(), even, even, even / 2.0, even / 2.0}, config);
  const auto b =
      std::make_shared<const PSFConvolver>(PSFImage{padded.data(), even + 1, even + 1}, config);
  const GalaxyParams p{0.3, -0.25, 0.2, 0.05, 0.08};
  for (Components c : {Components::disc, Components::bulge}) {
    const Image ia = render(GalaxyRenderer(shared_bank(), a, kSkewed), p, c);
    const Image ib = render(GalaxyRenderer(shared_bank(), b, kSkewed), p, c);
    EXPECT_LT(max_abs_difference(ia, ib), 1e-14);
  }

  // Geometric-centre convention: the Gaussian peaks between the four central pixels.
  const double mid = 0.5 * (even - 1);
  const Image geometric = gaussian(even, even, mid, mid, kSigmaX, kSigmaY);
  const auto g = std::make_shared<const PSFConvolver>(
      PSFImage{geometric.data(), even, even, mid, mid}, config_for(n, true, 0.0));
  const GalaxyRenderer renderer(shared_bank(), g, kIdentity);
  const Image im = render(renderer, GalaxyParams{0, 0, 0, 0.02, 0.01}, Components::disc);
  EXPECT_LT(error_vs_gaussian(im, n, n / 2 + 0.2, n / 2 + 0.1, kSigmaX / kOver, kSigmaY / kOver),
            1e-9 * peak(im));
}

// (f) Bad PSFs are InvalidArgument naming the argument ("psf" or "bulge_psf").
void expect_rejected(const char* what_is_wrong, const PSFImage& image, const char* name,
                     bool as_bulge) {
  const Image good = test_psf();
  const PSFImage good_image{good.data(), kPsfSize, kPsfSize};
  try {
    if (as_bulge)
      PSFConvolver(good_image, config_for(32), &image);
    else
      PSFConvolver(image, config_for(32));
    ADD_FAILURE() << "no exception for a bad " << name << ": " << what_is_wrong;
  } catch (const lensmc::InvalidArgument& e) {
    const std::string what = e.what();
    EXPECT_EQ(what.rfind(std::string(name) + ":", 0), 0u) << what;
  }
}

TEST(Render, PsfValidationNamesTheArgument) {
  Image nan_psf = test_psf();
  nan_psf[100] = std::nan("");
  Image inf_psf = test_psf();
  inf_psf[5] = INFINITY;
  const Image zero(kPsfSize * kPsfSize, 0.0);
  const Image even = gaussian(40, 40, 20, 20, 2.0, 2.0);
  // Peak 2 native pixels (6 oversampled) right of the declared centre pixel.
  const Image off_centre = gaussian(kPsfSize, kPsfSize, 43, 37, 2.0, 2.0);
  for (bool bulge : {false, true}) {
    const char* name = bulge ? "bulge_psf" : "psf";
    expect_rejected("NaN", PSFImage{nan_psf.data(), kPsfSize, kPsfSize}, name, bulge);
    expect_rejected("infinity", PSFImage{inf_psf.data(), kPsfSize, kPsfSize}, name, bulge);
    expect_rejected("all zero", PSFImage{zero.data(), kPsfSize, kPsfSize}, name, bulge);
    expect_rejected("even size, no centre", PSFImage{even.data(), 40, 40}, name, bulge);
    expect_rejected("off centre", PSFImage{off_centre.data(), kPsfSize, kPsfSize}, name, bulge);
    expect_rejected("null data", PSFImage{nullptr, kPsfSize, kPsfSize}, name, bulge);
    expect_rejected("centre outside", PSFImage{even.data(), 40, 40, 20.0, 45.0}, name, bulge);
  }
  // The same even image is fine once its centre is given.
  EXPECT_NO_THROW(PSFConvolver(PSFImage{even.data(), 40, 40, 20.0, 20.0}, config_for(32)));
}

// Known library bug, reported: pixels that cancel to a rounding-level positive sum (here
// ~2e-15, with a positive peak and negatives far above -5% of it) pass `sum > 0`, and the
// normalisation by that sum yields stamps of ~1e12. Enable once the check compares the sum
// with the total absolute flux.
TEST(Render, PsfWhoseSumCancelsIsRejected) {
  Image cancelling = test_psf();
  for (double& v : cancelling) v -= 1.0 / cancelling.size();
  for (bool bulge : {false, true})
    expect_rejected("zero sum", PSFImage{cancelling.data(), kPsfSize, kPsfSize},
                    bulge ? "bulge_psf" : "psf", bulge);
}

TEST(Render, RejectsBadParameters) {
  auto conv = convolver(test_psf(), kPsfSize, config_for(32));
  const GalaxyRenderer r(shared_bank(), conv, kIdentity);
  RenderWorkspace ws(*conv);
  for (const GalaxyParams& p : {GalaxyParams{1.0, 0, 0.3, 0, 0}, GalaxyParams{0.8, 0.6, 0.3, 0, 0},
                                GalaxyParams{0, 0, -0.1, 0, 0}, GalaxyParams{0, 0, 0.3, NAN, 0}}) {
    try {
      r.render(p, ws);
      ADD_FAILURE() << "accepted e=(" << p.e1 << "," << p.e2 << ") re=" << p.re;
    } catch (const lensmc::InvalidArgument& e) {
      EXPECT_EQ(std::string(e.what()).rfind("params:", 0), 0u) << e.what();
    }
  }
  auto other = convolver(test_psf(), kPsfSize, config_for(48));
  RenderWorkspace wrong(*other);
  EXPECT_THROW(r.render(GalaxyParams{}, wrong), lensmc::InvalidArgument);
  EXPECT_THROW(GalaxyRenderer(shared_bank(), conv, Jacobian{0.1, 0.2, 0.05, 0.1}),
               lensmc::InvalidArgument);  // singular
}

// The scalar and AVX2 render loops promise bit-identical stamps; compare them on stamp
// sizes with odd and even grids, one and two PSFs, and κ beyond the table (re = 2").
TEST(Render, ScalarAndAvx2KernelsAreBitIdentical) {
  namespace d = lensmc::detail;
  struct Restore {
    ~Restore() { d::force_kernel(d::Kernel::automatic); }
  } restore;
  try {
    d::force_kernel(d::Kernel::avx2);
  } catch (const lensmc::InvalidArgument&) {
    GTEST_SKIP() << "no AVX2 on this machine";
  }
  const Image bulge_psf = gaussian(kPsfSize, kPsfSize, 37, 37, 1.7, 2.2);
  std::mt19937_64 rng(99);
  std::uniform_real_distribution<double> e(-0.6, 0.6), off(-0.3, 0.3);
  for (int n : {32, 33, 47, 64}) {
    for (bool separate : {false, true}) {
      auto conv = convolver(test_psf(), kPsfSize, config_for(n), separate ? &bulge_psf : nullptr);
      const GalaxyRenderer r(shared_bank(), conv, kSkewed);
      RenderWorkspace ws(*conv);
      const std::size_t pixels = static_cast<std::size_t>(n) * n;
      for (double re : {0.0, 0.07, 0.4, 2.0}) {
        const GalaxyParams p{e(rng), e(rng), re, off(rng), off(rng)};
        for (Components c : {Components::disc, Components::bulge, Components::both}) {
          Image out[2];
          for (d::Kernel k : {d::Kernel::scalar, d::Kernel::avx2}) {
            d::force_kernel(k);
            r.render(p, ws, c);
            out[k == d::Kernel::avx2].assign(ws.image(c == Components::bulge),
                                             ws.image(c == Components::bulge) + pixels);
          }
          EXPECT_EQ(std::memcmp(out[0].data(), out[1].data(), pixels * sizeof(double)), 0)
              << "n=" << n << " re=" << re << " components=" << static_cast<int>(c);
        }
      }
    }
  }
}

// (g) Thread hammer: 8 threads render 200 parameter sets each, concurrently, with their own
// workspaces but the shared bank and convolvers, while building convolvers of their own
// (FFTW plans made and destroyed concurrently under the planner mutex). Every image must be
// bit-identical to a serial rendering made before the threads start (so that a plan broken
// by a race cannot be its own reference). Each thread also builds a convolver for a stamp
// size never planned before, whose cached inverse-FFT plan is thus created concurrently;
// that one is checked against the analytic point-source image instead.
TEST(Render, ThreadHammerIsBitIdenticalToSerial) {
  constexpr int kThreads = 8, kRenders = 200;
  const Image& psf = test_psf();
  const Image bulge_psf = gaussian(kPsfSize, kPsfSize, 37, 37, 1.7, 2.2);
  const auto shared_conv = convolver(psf, kPsfSize, config_for(48));
  const auto shared_two_psf = convolver(psf, kPsfSize, config_for(40), &bulge_psf);
  const GalaxyRenderer shared_a(shared_bank(), shared_conv, kSkewed);
  const GalaxyRenderer shared_b(shared_bank(), shared_two_psf, kMirrored);

  auto params_for = [](int thread) {
    std::mt19937_64 rng(1234 + thread);
    std::uniform_real_distribution<double> e(-0.6, 0.6), re(0.0, 0.8), off(-0.3, 0.3);
    std::vector<GalaxyParams> out;
    for (int k = 0; k < kRenders; ++k) out.push_back({e(rng), e(rng), re(rng), off(rng), off(rng)});
    return out;
  };
  auto own_size = [](int thread) { return 50 + thread; };  // thread-local convolvers

  // Each thread's output: for every parameter set, both components from the two shared
  // renderers and the disc from its own convolver, appended in order.
  auto work = [&](int thread, std::vector<double>& out) {
    const auto own = convolver(psf, kPsfSize, config_for(own_size(thread)));
    const GalaxyRenderer own_renderer(shared_bank(), own, kIdentity);
    RenderWorkspace wa(*shared_conv), wb(*shared_two_psf), wo(*own);
    for (const GalaxyParams& p : params_for(thread)) {
      for (auto [r, ws] : {std::pair{&shared_a, &wa}, std::pair{&shared_b, &wb}}) {
        r->render(p, *ws, Components::both);
        const int n = r->stamp_size();
        out.insert(out.end(), ws->image(0), ws->image(0) + n * n);
        out.insert(out.end(), ws->image(1), ws->image(1) + n * n);
      }
      own_renderer.render(p, wo, Components::disc);
      const int n = own_renderer.stamp_size();
      out.insert(out.end(), wo.image(0), wo.image(0) + n * n);
    }
  };
  // A point source on a stamp of 100 + thread pixels: error against the analytic image.
  auto fresh_size_error = [&](int thread) {
    const int n = 100 + thread;
    const auto conv = convolver(psf, kPsfSize, config_for(n, true, 0.0));
    const Image im = render(GalaxyRenderer(shared_bank(), conv, kIdentity),
                            GalaxyParams{0, 0, 0, 0.04, -0.03}, Components::disc);
    return error_vs_gaussian(im, n, n / 2 + 0.4, n / 2 - 0.3, kSigmaX / kOver, kSigmaY / kOver) /
           peak(im);
  };

  std::vector<std::vector<double>> serial(kThreads), parallel(kThreads);
  for (int t = 0; t < kThreads; ++t) work(t, serial[t]);
  std::vector<double> fresh_error(kThreads, 1.0);
  std::vector<std::thread> threads;
  for (int t = 0; t < kThreads; ++t)
    threads.emplace_back([&, t] {
      work(t, parallel[t]);
      fresh_error[t] = fresh_size_error(t);
    });
  for (auto& t : threads) t.join();

  for (int t = 0; t < kThreads; ++t) {
    ASSERT_EQ(parallel[t].size(), serial[t].size());
    const std::size_t bytes = serial[t].size() * sizeof(double);
    EXPECT_EQ(std::memcmp(parallel[t].data(), serial[t].data(), bytes), 0)
        << "thread " << t << " differs from the serial run";
    EXPECT_LT(fresh_error[t], 1e-9) << "thread " << t;
  }
}

}  // namespace
