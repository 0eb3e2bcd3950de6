#include "lensmc/rng.hpp"

#include <cmath>

namespace lensmc {

namespace {
constexpr std::uint64_t kGoldenGamma = 0x9E3779B97F4A7C15ull;  // SplitMix64's increment
// Domain separation for for_object(): the fractional bits of sqrt(2), so that
// for_object(s, i) is not Rng(s) or Rng(i) in disguise.
constexpr std::uint64_t kRunSeedSalt = 0x6A09E667F3BCC909ull;
}  // namespace

Rng::Rng(std::uint64_t seed) {
  // SplitMix64: x += gamma; output mix64(x).
  for (auto& word : state_) {
    seed += kGoldenGamma;
    word = detail::mix64(seed);
  }
}

Rng Rng::for_object(std::uint64_t run_seed, std::uint64_t object_id) {
  // Each step is a bijection of the varying input, so distinct ids cannot collide.
  const std::uint64_t run_key = detail::mix64(run_seed ^ kRunSeedSalt);
  return Rng(detail::mix64(run_key + detail::mix64(object_id + kGoldenGamma)));
}

double Rng::normal() {
  if (has_cached_normal_) {
    has_cached_normal_ = false;
    return cached_normal_;
  }
  // Marsaglia polar method: a uniform point in the unit disc (acceptance π/4); its angle
  // and radius give two independent normals with one log and one sqrt, no trigonometry.
  double u, v, s;
  do {
    u = 2.0 * uniform() - 1.0;
    v = 2.0 * uniform() - 1.0;
    s = u * u + v * v;
  } while (s >= 1.0 || s == 0.0);
  const double factor = std::sqrt(-2.0 * std::log(s) / s);
  cached_normal_ = v * factor;
  has_cached_normal_ = true;
  return u * factor;
}

bool Rng::operator==(const Rng& other) const {
  for (int i = 0; i < 4; ++i)
    if (state_[i] != other.state_[i]) return false;
  if (has_cached_normal_ != other.has_cached_normal_) return false;
  // Compare the cached value only when it is live; bit pattern, so this is exact.
  return !has_cached_normal_ || cached_normal_ == other.cached_normal_;
}

}  // namespace lensmc
