// incomplete_beta and f_distribution_sf against reference values (SciPy 1.17, whose
// betainc/f.sf come from Boost.Math) and against closed forms: I_x(1, 1) = x,
// I_x(a, 1) = x^a, I_x(1, b) = 1 - (1 - x)^b, I_x(½, ½) = (2/π) asin √x, the binomial sum for
// integer a and b, the symmetry I_x(a, b) = 1 - I_{1-x}(b, a), and the closed-form F tails
// for d1 = 2, d2 = 2 and (1, 1).
#include <gtest/gtest.h>
#include <lensmc/errors.hpp>
#include <lensmc/special_functions.hpp>

#include <cmath>
#include <limits>
#include <string>

using lensmc::f_distribution_sf;
using lensmc::incomplete_beta;

namespace {

constexpr double kPi = 3.14159265358979323846;

void expect_relative(double value, double expected, double tolerance, const std::string& what) {
  EXPECT_LE(std::abs(value - expected), tolerance * std::abs(expected))
      << what << ": " << value << " vs " << expected;
}

/// I_x(a, b) for integer a, b ≥ 1: P(Binomial(a + b - 1, x) ≥ a), in long double.
long double binomial_tail(int a, int b, long double x) {
  const int n = a + b - 1;
  long double sum = 0;
  for (int j = a; j <= n; ++j) {
    const long double log_c = std::lgamma(n + 1.0L) - std::lgamma(j + 1.0L) - std::lgamma(n - j + 1.0L);
    sum += std::exp(log_c + j * std::log(x) + (n - j) * std::log1p(-x));
  }
  return sum;
}

}  // namespace

TEST(SpecialFunctions, FDistributionScipyReferences) {
  struct Ref {
    double f, d1, d2, sf;
  };
  const Ref refs[] = {
      // The three given with the brief.
      {1.1, 4000, 3000, 0.0027034264746114522},
      {0.9, 10, 20, 0.5503079782652496},
      {3.0, 5, 7, 0.0922465610205496},
      // The regime of the measurement F-test: thousands of degrees of freedom, a statistic
      // near 1, and deep tails (a bad fit).
      {1.5, 4000, 3000, 5.228961273167345e-32},
      {0.8, 4000, 3000, 0.999999999973502},
      {1.02, 100000, 50000, 0.005342879050119102},
      {2.5, 4081, 3800, 3.385888637464756e-174},
      {0.97, 200, 20000, 0.605899184610988},
      {1.0, 30000, 25000, 0.5001464077979003},
      // Small degrees of freedom.
      {1.0, 1, 1, 0.5000000000000001},
      {50, 3, 4, 0.0012539627866552715},
      {1e-3, 6, 9, 0.9999999920852799},
      {1.3, 1, 1000, 0.25448622959715306},
  };
  for (const Ref& r : refs) {
    const std::string what = "F sf(" + std::to_string(r.f) + "; " + std::to_string(r.d1) + ", " +
                             std::to_string(r.d2) + ")";
    expect_relative(f_distribution_sf(r.f, r.d1, r.d2), r.sf, 1e-9, what);
  }
}

TEST(SpecialFunctions, IncompleteBetaScipyReferences) {
  struct Ref {
    double a, b, x, value;
  };
  const Ref refs[] = {
      {0.5, 0.5, 0.3, 0.36901011956554536},
      {0.01, 0.02, 0.5, 0.6667194610412723},
      {100, 200, 0.3, 0.10884306564490986},
      {1e4, 1e4, 0.505, 0.9213529911183369},
      {2, 3, 1e-10, 5.9999999992e-20},
      {5, 0.1, 0.999, 0.38710164062500535},
      {0.3, 40, 0.001, 0.4193450007349808},
      {30, 30, 0.5, 0.5},
      {1500, 2000, 0.42, 0.1527323903680533},
      {7.5, 2.25, 0.8, 0.5360556250715174},
      {2000, 1500, 0.6, 0.9997046528159742},
      {0.5, 1e5, 2e-6, 0.47291043326986115},
  };
  for (const Ref& r : refs) {
    const std::string what = "I_" + std::to_string(r.x) + "(" + std::to_string(r.a) + ", " +
                             std::to_string(r.b) + ")";
    expect_relative(incomplete_beta(r.a, r.b, r.x), r.value, 1e-10, what);
  }
}

TEST(SpecialFunctions, IncompleteBetaClosedForms) {
  for (int i = 0; i <= 200; ++i) {
    const double x = i / 200.0;
    const std::string at = " at x = " + std::to_string(x);
    EXPECT_NEAR(incomplete_beta(1, 1, x), x, 1e-15) << "I_x(1,1)" << at;
    for (const double a : {0.1, 0.5, 2.0, 7.3, 50.0}) {
      const double xa = std::pow(x, a);
      EXPECT_NEAR(incomplete_beta(a, 1, x), xa, 1e-12 * std::max(xa, 1e-300) + 1e-300)
          << "I_x(a,1), a = " << a << at;
      const double one_b = 1.0 - std::pow(1.0 - x, a);
      EXPECT_NEAR(incomplete_beta(1, a, x), one_b, 1e-14) << "I_x(1,b), b = " << a << at;
    }
    EXPECT_NEAR(incomplete_beta(0.5, 0.5, x), 2.0 / kPi * std::asin(std::sqrt(x)), 1e-14)
        << "I_x(1/2,1/2)" << at;
  }
  // Integer parameters: the binomial tail.
  for (int a = 1; a <= 40; a += 3)
    for (int b = 1; b <= 40; b += 4)
      for (const double x : {1e-3, 0.1, 0.37, 0.5, 0.81, 0.999}) {
        const double expected = static_cast<double>(binomial_tail(a, b, x));
        EXPECT_NEAR(incomplete_beta(a, b, x), expected, 1e-13 + 1e-11 * expected)
            << "a " << a << " b " << b << " x " << x;
      }
  // Ends.
  EXPECT_EQ(incomplete_beta(3.5, 2.5, 0.0), 0.0);
  EXPECT_EQ(incomplete_beta(3.5, 2.5, 1.0), 1.0);
}

TEST(SpecialFunctions, IncompleteBetaSymmetryAndMonotonicity) {
  for (const double a : {0.05, 0.7, 1.0, 3.3, 25.0, 480.0, 3000.0})
    for (const double b : {0.05, 0.9, 2.0, 11.0, 160.0, 2200.0}) {
      double previous = -1.0;
      for (int i = 0; i <= 100; ++i) {
        const double x = i / 100.0;
        const double v = incomplete_beta(a, b, x);
        ASSERT_TRUE(std::isfinite(v)) << a << " " << b << " " << x;
        EXPECT_GE(v, 0.0);
        EXPECT_LE(v, 1.0);
        EXPECT_GE(v, previous - 1e-15) << "not monotonic: a " << a << " b " << b << " x " << x;
        previous = v;
        // The prefactor exp(lgamma(a+b) - lgamma(a) - lgamma(b) + ...) carries an absolute
        // error of ~ε lgamma(a+b) (≈ 1e-12 at a + b ≈ 3000): tolerance to match.
        EXPECT_NEAR(v, 1.0 - incomplete_beta(b, a, 1.0 - x), 5e-12)
            << "symmetry: a " << a << " b " << b << " x " << x;
      }
    }
}

TEST(SpecialFunctions, FDistributionClosedForms) {
  for (const double f : {1e-6, 0.01, 0.3, 1.0, 2.7, 10.0, 123.0, 1e5}) {
    const std::string at = " at f = " + std::to_string(f);
    // d1 = 2: sf = (1 + 2 f / d2)^(-d2/2).
    for (const double d2 : {1.0, 3.0, 10.0, 250.0}) {
      const double expected = std::pow(1.0 + 2.0 * f / d2, -0.5 * d2);
      EXPECT_NEAR(f_distribution_sf(f, 2.0, d2), expected, 1e-13 * expected + 1e-300)
          << "d1 = 2, d2 = " << d2 << at;
    }
    // d2 = 2: cdf = (d1 f / (d1 f + 2))^(d1/2).
    for (const double d1 : {1.0, 4.0, 17.0}) {
      const double expected = 1.0 - std::pow(d1 * f / (d1 * f + 2.0), 0.5 * d1);
      EXPECT_NEAR(f_distribution_sf(f, d1, 2.0), expected, 1e-13) << "d2 = 2, d1 = " << d1 << at;
    }
    // (1, 1): the square of a Cauchy variable, sf = 1 - (2/π) atan √f.
    EXPECT_NEAR(f_distribution_sf(f, 1.0, 1.0), 1.0 - 2.0 / kPi * std::atan(std::sqrt(f)), 1e-13)
        << "(1, 1)" << at;
  }
  // Reciprocal symmetry: P(F(d1,d2) > f) = 1 - P(F(d2,d1) > 1/f).
  for (const double f : {0.2, 0.9, 1.1, 4.0})
    for (const double d1 : {3.0, 40.0, 3000.0})
      for (const double d2 : {5.0, 700.0, 4000.0})
        EXPECT_NEAR(f_distribution_sf(f, d1, d2), 1.0 - f_distribution_sf(1.0 / f, d2, d1), 5e-12)
            << f << " " << d1 << " " << d2;
  // Ends.
  EXPECT_EQ(f_distribution_sf(0.0, 4, 5), 1.0);
  EXPECT_EQ(f_distribution_sf(-1.0, 4, 5), 1.0);
  EXPECT_EQ(f_distribution_sf(std::numeric_limits<double>::infinity(), 4, 5), 0.0);
}

TEST(SpecialFunctions, BadArgumentsThrow) {
  const double nan = std::numeric_limits<double>::quiet_NaN();
  EXPECT_THROW(incomplete_beta(0.0, 1.0, 0.5), lensmc::InvalidArgument);
  EXPECT_THROW(incomplete_beta(1.0, -1.0, 0.5), lensmc::InvalidArgument);
  EXPECT_THROW(incomplete_beta(nan, 1.0, 0.5), lensmc::InvalidArgument);
  EXPECT_THROW(incomplete_beta(1.0, 1.0, 1.5), lensmc::InvalidArgument);
  EXPECT_THROW(incomplete_beta(1.0, 1.0, -0.1), lensmc::InvalidArgument);
  EXPECT_THROW(incomplete_beta(1.0, 1.0, nan), lensmc::InvalidArgument);
  EXPECT_THROW(f_distribution_sf(1.0, 0.0, 3.0), lensmc::InvalidArgument);
  EXPECT_THROW(f_distribution_sf(1.0, 3.0, -2.0), lensmc::InvalidArgument);
  EXPECT_THROW(f_distribution_sf(1.0, nan, 3.0), lensmc::InvalidArgument);
}

TEST(SpecialFunctions, NaNStatisticIsNotAPValueOfOne) {
  // A NaN statistic has no p-value: the result must be NaN (or an InvalidArgument), never a
  // confident "consistent with the background" 1.0 (DESIGN §4: no silent garbage).
  const double nan = std::numeric_limits<double>::quiet_NaN();
  try {
    const double p = f_distribution_sf(nan, 100.0, 200.0);
    EXPECT_TRUE(std::isnan(p)) << "f_distribution_sf(NaN, 100, 200) returned " << p;
  } catch (const lensmc::InvalidArgument&) {
  }
}
