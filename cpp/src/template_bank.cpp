#include "lensmc/template_bank.hpp"

#include <algorithm>
#include <cmath>
#include <complex>
#include <functional>

#include "lensmc/errors.hpp"
#include "quadrature.hpp"

namespace lensmc {

namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr int kRuleOrder = 16;

/// A circular profile in units of the disc scale length: I(r) = exp(-b (r / s)^(1/n)), r ≤ R.
struct Profile {
  double b, s, n, R;
  double operator()(double r) const { return std::exp(-b * std::pow(r / s, 1.0 / n)); }
  /// Flux of the untruncated profile, 2π n s² Γ(2n) / b^(2n).
  double untruncated_flux() const {
    return 2.0 * kPi * n * s * s * std::tgamma(2.0 * n) / std::pow(b, 2.0 * n);
  }
};

Profile make_profile(const ProfileConfig& c, Component component) {
  if (component == Component::disc) return {1.0, 1.0, 1.0, c.disc_truncation};
  const double rh = c.bulge_size_ratio;
  return {c.bulge_sersic_b(), rh, c.bulge_sersic_index, c.bulge_truncation * rh};
}

/// Projection of the truncated profile onto a line, A(x) = ∫ I(sqrt(x² + y²)) dy over the
/// chord |y| ≤ sqrt(R² - x²), for 0 < x < R. With y = x sinh(s) the integrand is smooth even
/// for cuspy profiles.
double projection(const Profile& profile, const detail::GaussLegendre& rule, double x) {
  const double top = std::acosh(profile.R / x);
  constexpr int panels = 8;
  const double width = top / panels;
  double sum = 0.0;
  for (int p = 0; p < panels; ++p) {
    const double mid = (p + 0.5) * width;
    for (std::size_t i = 0; i < rule.nodes.size(); ++i) {
      const double r = x * std::cosh(mid + 0.5 * width * rule.nodes[i]);
      sum += rule.weights[i] * profile(r) * r;
    }
  }
  return 2.0 * 0.5 * width * sum;
}

/// Quadrature nodes x_j and weights c_j (including the projection A(x_j)) such that
/// T_raw(κ) = Σ_j c_j cos(κ x_j) for every κ ≤ kappa_top.
///
/// T(κ) = 2 ∫_0^R A(x) cos(κ x) dx with x = R sin θ, which turns the square-root edge of the
/// chord at x = R into a smooth integrand; panels are narrow enough for the oscillation at
/// kappa_top and graded geometrically towards θ = 0, where A has an x² log x term.
void cosine_rule(const Profile& profile, const detail::GaussLegendre& rule, double kappa_top,
                 std::vector<double>& x, std::vector<double>& c) {
  const double half_pi = 0.5 * kPi;
  // κ R dθ ≤ 6 per 16-point panel keeps the oscillatory quadrature error near rounding.
  const int panels = std::max(8, static_cast<int>(std::ceil(kappa_top * profile.R * half_pi / 6.0)));
  const double width = half_pi / panels;
  std::vector<double> edges = {0.0};
  for (int level = 12; level >= 1; --level) edges.push_back(width * std::ldexp(1.0, -level));
  for (int p = 1; p <= panels; ++p) edges.push_back(p * width);
  std::vector<double> theta, weight;
  detail::append_composite(rule, edges, theta, weight);
  x.resize(theta.size());
  c.resize(theta.size());
  for (std::size_t j = 0; j < theta.size(); ++j) {
    x[j] = profile.R * std::sin(theta[j]);
    c[j] = 2.0 * profile.R * std::cos(theta[j]) * weight[j] * projection(profile, rule, x[j]);
  }
}

/// Values, first and second derivatives of T_raw on κ_i = i h for i in [first, last).
///
/// The phases e^{iκ_i x_j} follow the recurrence e^{iκ_{i+1} x_j} = e^{iκ_i x_j} e^{ih x_j},
/// and each κ's three sums run over j in order. Four consecutive κ are summed in one pass
/// over j (four independent chains of additions instead of one, which the processor
/// overlaps); the phases and every sum see the same operations in the same order as one κ
/// at a time, so the tables are bit for bit those of the plain loop. The complex products
/// are written out (as the compiler's own, without its NaN fix-up: the phases have modulus
/// 1).
void tabulate(const std::vector<double>& x, const std::vector<double>& c, double h,
              std::size_t first, std::size_t last, double* value, double* d1, double* d2) {
  const std::size_t n = x.size();
  // c_j x_j and c_j x_j x_j, as the plain loop's left-to-right products form them.
  std::vector<double> re(n), im(n), step_re(n), step_im(n), cx(n), cxx(n);
  for (std::size_t j = 0; j < n; ++j) {
    const std::complex<double> phase = std::polar(1.0, static_cast<double>(first) * h * x[j]);
    const std::complex<double> step = std::polar(1.0, h * x[j]);
    re[j] = phase.real();
    im[j] = phase.imag();
    step_re[j] = step.real();
    step_im[j] = step.imag();
    cx[j] = c[j] * x[j];
    cxx[j] = cx[j] * x[j];
  }
  // (a + ib)(c + id) = (ac - bd) + i(ad + bc), as std::complex computes it.
  const auto advance = [&](std::size_t j, double& pr, double& pi) {
    const double r = pr * step_re[j] - pi * step_im[j];
    const double i = pr * step_im[j] + pi * step_re[j];
    pr = r;
    pi = i;
  };
  std::size_t i = first;
  constexpr std::size_t kBlock = 4;
  for (; i + kBlock <= last; i += kBlock) {
    double s0[kBlock] = {}, s1[kBlock] = {}, s2[kBlock] = {};
    for (std::size_t j = 0; j < n; ++j) {
      double pr = re[j], pi = im[j];
      const double cj = c[j], cxj = cx[j], cxxj = cxx[j];
      for (std::size_t b = 0; b < kBlock; ++b) {
        s0[b] += cj * pr;
        s1[b] -= cxj * pi;
        s2[b] -= cxxj * pr;
        advance(j, pr, pi);
      }
      re[j] = pr;
      im[j] = pi;
    }
    for (std::size_t b = 0; b < kBlock; ++b) {
      value[i + b] = s0[b];
      d1[i + b] = s1[b];
      d2[i + b] = s2[b];
    }
  }
  for (; i < last; ++i) {
    double s0 = 0.0, s1 = 0.0, s2 = 0.0;
    for (std::size_t j = 0; j < n; ++j) {
      s0 += c[j] * re[j];
      s1 -= cx[j] * im[j];
      s2 -= cxx[j] * re[j];
      advance(j, re[j], im[j]);
    }
    value[i] = s0;
    d1[i] = s1;
    d2[i] = s2;
  }
}

}  // namespace

ProfileConfig ProfileConfig::paper() {
  ProfileConfig c;
  c.disc_truncation = 4.5;
  c.bulge_sersic_index = 1.0;
  c.bulge_size_ratio = 0.15;
  c.bulge_truncation = 4.5;
  return c;
}

void ProfileConfig::validate() const {
  using detail::require;
  require(std::isfinite(disc_truncation) && disc_truncation > 0.5 && disc_truncation <= 50,
          "disc_truncation", "must be in (0.5, 50] scale lengths");
  require(std::isfinite(bulge_sersic_index) && bulge_sersic_index >= 0.3 && bulge_sersic_index <= 6.2,
          "bulge_sersic_index", "must be in [0.3, 6.2]");
  require(std::isfinite(bulge_size_ratio) && bulge_size_ratio > 0 && bulge_size_ratio <= 10,
          "bulge_size_ratio", "must be in (0, 10]");
  require(std::isfinite(bulge_truncation) && bulge_truncation > 0.5 && bulge_truncation <= 50,
          "bulge_truncation", "must be in (0.5, 50] half-light radii");
  require(std::isfinite(kappa_max) && kappa_max >= 1 && kappa_max <= 5000, "kappa_max",
          "must be in [1, 5000]");
  require(std::isfinite(kappa_step) && kappa_step > 0 && kappa_step <= 0.2 &&
              kappa_max / kappa_step <= 1e6,
          "kappa_step", "must be in (0, 0.2] with at most 1e6 intervals up to kappa_max");
}

TemplateBank::TemplateBank(const ProfileConfig& config) : config_(config) {
  config_.validate();
  const double h = config_.kappa_step;
  intervals_ = static_cast<std::size_t>(std::ceil(config_.kappa_max / h));
  inverse_step_ = 1.0 / h;
  const std::size_t points = intervals_ + 1;
  const auto rule = detail::gauss_legendre(kRuleOrder);

  for (int comp = 0; comp < 2; ++comp) {
    const Profile profile = make_profile(config_, static_cast<Component>(comp));
    std::vector<double> value(points), d1(points), d2(points);
    // Blocks of κ with quadrature sized for each block's top: the work grows with κ.
    std::size_t first = 0;
    double top = 10.0;
    while (first < points) {
      const std::size_t last = std::min(points, static_cast<std::size_t>(std::floor(top / h)) + 1);
      std::vector<double> x, c;
      cosine_rule(profile, rule, last * h, x, c);
      tabulate(x, c, h, first, last, value.data(), d1.data(), d2.data());
      first = last;
      top *= 2.0;
    }
    const double flux = value[0];
    flux_fraction_[comp] = flux / profile.untruncated_flux();
    // Quintic Hermite coefficients per interval, in the local variable f ∈ [0, 1].
    auto& coef = coefficients_[comp];
    coef.assign(kCoefficients * (intervals_ + 1), 0.0);
    for (std::size_t i = 0; i < intervals_; ++i) {
      const double y0 = value[i] / flux, y1 = value[i + 1] / flux;
      const double g0 = d1[i] * h / flux, g1 = d1[i + 1] * h / flux;
      const double s0 = d2[i] * h * h / flux, s1 = d2[i + 1] * h * h / flux;
      const double delta = y1 - y0 - g0 - 0.5 * s0;
      const double dg = g1 - g0 - s0;
      const double ds = s1 - s0;
      double* p = coef.data() + kCoefficients * i;
      p[0] = y0;
      p[1] = g0;
      p[2] = 0.5 * s0;
      p[3] = 10.0 * delta - 4.0 * dg + 0.5 * ds;
      p[4] = -15.0 * delta + 7.0 * dg - ds;
      p[5] = 6.0 * delta - 3.0 * dg + 0.5 * ds;
    }
  }
  build_render_table();
}

void TemplateBank::build_render_table() {
  // Values and κ-derivatives of the quintic at the fine nodes, then one cubic Hermite piece
  // per fine interval; derivatives are scaled to the fine local variable (× h_fine).
  const int r = kRenderRefinement;
  const std::size_t fine = intervals_ * r;
  std::vector<double> value[2], slope[2];
  for (int comp = 0; comp < 2; ++comp) {
    value[comp].resize(fine + 1);
    slope[comp].resize(fine + 1);
    const double* coef = coefficients_[comp].data();
    for (std::size_t j = 0; j <= fine; ++j) {
      const std::size_t i = std::min(j / r, intervals_ - 1);
      const double f = static_cast<double>(j - i * r) / r;
      const double* c = coef + kCoefficients * i;
      value[comp][j] = c[0] + f * (c[1] + f * (c[2] + f * (c[3] + f * (c[4] + f * c[5]))));
      const double d = c[1] + f * (2 * c[2] + f * (3 * c[3] + f * (4 * c[4] + f * 5 * c[5])));
      slope[comp][j] = d / r;
    }
  }
  render_table_.assign(8 * (fine + 1), 0.0);
  for (std::size_t j = 0; j < fine; ++j) {
    for (int comp = 0; comp < 2; ++comp) {
      const double y0 = value[comp][j], y1 = value[comp][j + 1];
      const double g0 = slope[comp][j], g1 = slope[comp][j + 1];
      double* c = render_table_.data() + 8 * j + 4 * comp;
      c[0] = y0;
      c[1] = g0;
      c[2] = 3.0 * (y1 - y0) - 2.0 * g0 - g1;
      c[3] = 2.0 * (y0 - y1) + g0 + g1;
    }
  }
}

double TemplateBank::render_value(Component component, double kappa) const {
  detail::require(std::isfinite(kappa) && kappa >= 0, "kappa", "must be finite and >= 0");
  double disc = 0.0, bulge = 0.0;
  detail::interpolate_render_table(render_table(), render_intervals(), render_inverse_step(),
                                   kappa, disc, bulge);
  return component == Component::disc ? disc : bulge;
}

double TemplateBank::value(Component component, double kappa) const {
  detail::require(std::isfinite(kappa) && kappa >= 0, "kappa", "must be finite and >= 0");
  return detail::interpolate_template(coefficients(component), intervals_, inverse_step_, kappa);
}

double TemplateBank::exact(Component component, double kappa) const {
  detail::require(std::isfinite(kappa) && kappa >= 0, "kappa", "must be finite and >= 0");
  const Profile profile = make_profile(config_, component);
  const auto rule = detail::gauss_legendre(kRuleOrder);
  std::vector<double> x, c;
  cosine_rule(profile, rule, std::max(kappa, 10.0), x, c);
  double sum = 0.0, flux = 0.0;
  for (std::size_t j = 0; j < x.size(); ++j) {
    sum += c[j] * std::cos(kappa * x[j]);
    flux += c[j];
  }
  return sum / flux;
}

double TemplateBank::truncated_flux_fraction(Component component) const {
  return flux_fraction_[static_cast<int>(component)];
}

}  // namespace lensmc
