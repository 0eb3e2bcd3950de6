// The random-number generator behind every chain (lensmc::Rng): xoshiro256** against an
// independent transcription of the reference code, pinned golden values, the moments of its
// uniform and normal deviates, copies that continue identically, and per-object streams that
// are reproducible and unrelated.
//
// The moment test uses a fixed seed, so it is deterministic; set
// LENSMC_SAMPLER_TEST_SEED=<n> to rerun it with another stream (the tolerances are meant to
// hold for any seed).
#include <gtest/gtest.h>
#include <lensmc/rng.hpp>

#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <set>

namespace {

using lensmc::Rng;

std::uint64_t test_seed() {
  const char* text = std::getenv("LENSMC_SAMPLER_TEST_SEED");
  return text ? std::strtoull(text, nullptr, 10) : 0;
}

Rng rng_for(std::uint64_t object_id) { return Rng::for_object(1000 + test_seed(), object_id); }

double normal_cdf(double x) { return 0.5 * std::erfc(-x / std::sqrt(2.0)); }

/// xoshiro256** and SplitMix64 transcribed from the authors' reference C code
/// (prng.di.unimi.it), as an independent check of lensmc::Rng.
struct ReferenceXoshiro {
  std::uint64_t s[4];
  explicit ReferenceXoshiro(std::uint64_t seed) {
    std::uint64_t x = seed;
    for (auto& word : s) {
      std::uint64_t z = (x += 0x9e3779b97f4a7c15);
      z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9;
      z = (z ^ (z >> 27)) * 0x94d049bb133111eb;
      word = z ^ (z >> 31);
    }
  }
  static std::uint64_t rotl(const std::uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }
  std::uint64_t next() {
    const std::uint64_t result = rotl(s[1] * 5, 7) * 9;
    const std::uint64_t t = s[1] << 17;
    s[2] ^= s[0];
    s[3] ^= s[1];
    s[1] ^= s[2];
    s[0] ^= s[3];
    s[2] ^= t;
    s[3] = rotl(s[3], 45);
    return result;
  }
};

TEST(SamplerRng, MatchesReferenceXoshiro256StarStar) {
  // SplitMix64's first output from seed 0, as published.
  EXPECT_EQ(lensmc::detail::mix64(0x9E3779B97F4A7C15ull), 0xE220A8397B1DCDAFull);
  for (std::uint64_t seed : {0ull, 1ull, 12345ull, 0xFFFFFFFFFFFFFFFFull}) {
    Rng rng(seed);
    ReferenceXoshiro reference(seed);
    for (int i = 0; i < 1000; ++i) ASSERT_EQ(rng.next(), reference.next()) << seed << " " << i;
  }
}

// Pinned values: if these change, every stored result stops being reproducible.
TEST(SamplerRng, GoldenValuesArePinned) {
  Rng rng(12345);
  EXPECT_EQ(rng.next(), 0xBE6A36374160D49Bull);
  EXPECT_EQ(rng.next(), 0x214AAA0637A688C6ull);
  EXPECT_EQ(rng.next(), 0xF69D16DE9954D388ull);
  Rng object = Rng::for_object(2024, 17);
  EXPECT_EQ(object.next(), 0xC90FD6EA34A02272ull);
  EXPECT_EQ(object.next(), 0xA9E2151EF1460231ull);
  EXPECT_EQ(Rng(12345).uniform(), 0x1.7cd46c6e82c1ap-1);
  // Normals go through libm's log: allow for a last-bit difference on another platform.
  Rng normals(12345);
  const double expected[] = {0x1.87d441d454dbfp-2, -0x1.2947ddbdf918cp-1, 0x1.c5bf541d85808p-6,
                             -0x1.f6f030cda551ep-3};
  for (double e : expected) EXPECT_NEAR(normals.normal(), e, 4e-16 * std::abs(e));
}

TEST(SamplerRng, UniformAndNormalMoments) {
  Rng rng(rng_for(1));
  const int n = 1000000;
  double sum_u = 0.0, sum_x = 0.0, sum_x2 = 0.0, sum_x4 = 0.0;
  int tail = 0;
  for (int i = 0; i < n; ++i) {
    const double u = rng.uniform();
    ASSERT_TRUE(u >= 0.0 && u < 1.0);
    sum_u += u;
    const double x = rng.normal();
    sum_x += x;
    sum_x2 += x * x;
    sum_x4 += x * x * x * x;
    tail += std::abs(x) > 2.0;
  }
  EXPECT_NEAR(sum_u / n, 0.5, 4.0 * std::sqrt(1.0 / 12 / n));
  EXPECT_NEAR(sum_x / n, 0.0, 4.0 / std::sqrt(n));
  EXPECT_NEAR(sum_x2 / n, 1.0, 4.0 * std::sqrt(2.0 / n));
  EXPECT_NEAR(sum_x4 / n, 3.0, 4.0 * std::sqrt(96.0 / n));
  const double p = 2.0 * normal_cdf(-2.0);
  EXPECT_NEAR(static_cast<double>(tail) / n, p, 4.0 * std::sqrt(p * (1 - p) / n));
}

TEST(SamplerRng, CopiesContinueIdenticallyIncludingTheCachedNormal) {
  Rng a(77);
  a.normal();  // leaves the pair's second deviate cached
  Rng b = a;
  EXPECT_TRUE(a == b);
  for (int i = 0; i < 10; ++i) EXPECT_EQ(a.normal(), b.normal());
  b.next();
  EXPECT_TRUE(a != b);
}

TEST(SamplerRng, ObjectStreamsAreReproducibleAndUnrelated) {
  EXPECT_TRUE(Rng::for_object(5, 9) == Rng::for_object(5, 9));
  EXPECT_TRUE(Rng::for_object(5, 9) != Rng::for_object(6, 9));
  EXPECT_TRUE(Rng::for_object(5, 9) != Rng(5));
  EXPECT_TRUE(Rng::for_object(5, 9) != Rng(9));
  std::set<std::uint64_t> first_outputs;
  for (std::uint64_t id = 0; id < 1000; ++id) first_outputs.insert(Rng::for_object(5, id).next());
  EXPECT_EQ(first_outputs.size(), 1000u);
  // Neighbouring ids: the uniform streams are uncorrelated (|r| < 5/√n for every pair).
  const int n = 10000;
  for (std::uint64_t id = 0; id < 50; ++id) {
    Rng a = Rng::for_object(5, id), b = Rng::for_object(5, id + 1);
    double sab = 0, sa = 0, sb = 0, saa = 0, sbb = 0;
    for (int i = 0; i < n; ++i) {
      const double x = a.uniform(), y = b.uniform();
      sab += x * y, sa += x, sb += y, saa += x * x, sbb += y * y;
    }
    const double cov = sab / n - sa * sb / n / n;
    const double r = cov / std::sqrt((saa / n - sa * sa / n / n) * (sbb / n - sb * sb / n / n));
    EXPECT_LT(std::abs(r), 5.0 / std::sqrt(n)) << "ids " << id << ", " << id + 1;
  }
}

}  // namespace
