#pragma once
/// @file rng.hpp
/// The library's random-number engine: an explicit, seeded object with no global state.
///
/// Reproducibility contract: the same seed gives the same sequence of integers, uniforms and
/// normals in every process, thread and run. Integers and uniforms are exact integer
/// arithmetic; normals use only std::log and std::sqrt (sqrt is correctly rounded by IEEE 754;
/// log comes from the platform's libm, so a different libm could in principle change the
/// last bit of a normal deviate, never the integer stream).

#include <cstdint>
#include <limits>

namespace lensmc {

/// xoshiro256** (Blackman & Vigna 2018), seeded through SplitMix64.
///
/// Period 2^256 - 1, passes BigCrush, and is a few nanoseconds per draw. Not for
/// cryptography. One Rng per object (see for_object()) keeps results independent of the
/// order in which objects are processed and of the number of worker threads.
/// Satisfies the UniformRandomBitGenerator requirements, so it also works with <random>.
class Rng {
 public:
  using result_type = std::uint64_t;

  /// Seed the four state words with the first four outputs of SplitMix64 started at `seed`
  /// (the seeding the xoshiro authors recommend; it never yields the all-zero state).
  explicit Rng(std::uint64_t seed);

  /// The stream for one object of one run. (run_seed, object_id) is hashed with the
  /// SplitMix64 finaliser, a bijection with full avalanche, so neighbouring ids (or seeds)
  /// give unrelated streams, and for a fixed run_seed distinct ids give distinct seeds.
  static Rng for_object(std::uint64_t run_seed, std::uint64_t object_id);

  /// Next 64 random bits.
  std::uint64_t next() {
    const std::uint64_t result = rotl(state_[1] * 5, 7) * 9;
    const std::uint64_t t = state_[1] << 17;
    state_[2] ^= state_[0];
    state_[3] ^= state_[1];
    state_[1] ^= state_[2];
    state_[0] ^= state_[3];
    state_[2] ^= t;
    state_[3] = rotl(state_[3], 45);
    return result;
  }
  std::uint64_t operator()() { return next(); }
  static constexpr std::uint64_t min() { return 0; }
  static constexpr std::uint64_t max() { return std::numeric_limits<std::uint64_t>::max(); }

  /// Uniform deviate in [0, 1): the top 53 bits of next() times 2^-53 (exact, every value a
  /// multiple of 2^-53).
  double uniform() { return static_cast<double>(next() >> 11) * 0x1.0p-53; }

  /// Standard normal deviate by Marsaglia's polar method. Each accepted pair of uniforms
  /// yields two deviates; the second is cached and returned by the next call, so the cache is
  /// part of the state (copies of an Rng continue identically).
  double normal();

  /// Same state (including the cached normal deviate).
  bool operator==(const Rng& other) const;
  bool operator!=(const Rng& other) const { return !(*this == other); }

 private:
  static std::uint64_t rotl(std::uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }

  std::uint64_t state_[4];
  double cached_normal_ = 0.0;
  bool has_cached_normal_ = false;
};

namespace detail {
/// SplitMix64's output function (Steele, Lea & Flood 2014; Stafford's "Mix13" constants):
/// a bijection of 64-bit words in which every input bit affects every output bit.
inline std::uint64_t mix64(std::uint64_t z) {
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  return z ^ (z >> 31);
}
}  // namespace detail

}  // namespace lensmc
