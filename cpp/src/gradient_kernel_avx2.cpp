// The AVX2 adjoint loop: four model frequencies at a time, four partial sums per
// accumulator. CMake compiles this file with -mavx2 on x86-64; elsewhere it falls back to
// the portable loop.
#include "gradient_kernel.hpp"

#if defined(__AVX2__)

#include <immintrin.h>

namespace lensmc::detail {

namespace {

/// (a × b) for two interleaved complex pairs: (ar br - ai bi, ar bi + ai br).
inline __m256d complex_multiply(__m256d a, __m256d b) {
  const __m256d b_re = _mm256_movedup_pd(b);
  const __m256d b_im = _mm256_permute_pd(b, 0b1111);
  const __m256d a_swapped = _mm256_permute_pd(a, 0b0101);
  return _mm256_addsub_pd(_mm256_mul_pd(a, b_re), _mm256_mul_pd(a_swapped, b_im));
}

/// Real and imaginary parts of four complex values held as pairs (0, 1) and (2, 3), in the
/// lane order (0, 2, 1, 3) that unpacking gives: the loop keeps its per-frequency vectors
/// (mx, κ, templates) in that order too, which saves the cross-lane permutes.
inline void split(__m256d u01, __m256d u23, __m256d& re, __m256d& im) {
  re = _mm256_unpacklo_pd(u01, u23);
  im = _mm256_unpackhi_pd(u01, u23);
}

/// Template values and κ-derivatives (in units of the table's step) of both components at
/// four κ, from the render table's rows (disc cubic, bulge cubic), loaded whole and
/// transposed into coefficient vectors.
inline void interpolate4(const double* table, __m256d kappa, __m256d inverse_step, __m256d top,
                         __m256d& td, __m256d& tb, __m256d& dtd, __m256d& dtb) {
  const __m256d t = _mm256_min_pd(_mm256_mul_pd(kappa, inverse_step), top);
  const __m128i i = _mm256_cvttpd_epi32(t);
  const __m256d f = _mm256_sub_pd(t, _mm256_cvtepi32_pd(i));
  alignas(16) int index[4];
  _mm_store_si128(reinterpret_cast<__m128i*>(index), i);
  const double* row[4];
  for (int l = 0; l < 4; ++l) row[l] = table + 8 * static_cast<std::size_t>(index[l]);
  const __m256d two = _mm256_set1_pd(2.0), three = _mm256_set1_pd(3.0);
  auto cubic = [&](int offset, __m256d& value, __m256d& slope) {
    const __m256d r0 = _mm256_loadu_pd(row[0] + offset), r1 = _mm256_loadu_pd(row[1] + offset);
    const __m256d r2 = _mm256_loadu_pd(row[2] + offset), r3 = _mm256_loadu_pd(row[3] + offset);
    const __m256d t0 = _mm256_unpacklo_pd(r0, r1), t1 = _mm256_unpackhi_pd(r0, r1);
    const __m256d t2 = _mm256_unpacklo_pd(r2, r3), t3 = _mm256_unpackhi_pd(r2, r3);
    const __m256d c0 = _mm256_permute2f128_pd(t0, t2, 0x20);
    const __m256d c1 = _mm256_permute2f128_pd(t1, t3, 0x20);
    const __m256d c2 = _mm256_permute2f128_pd(t0, t2, 0x31);
    const __m256d c3 = _mm256_permute2f128_pd(t1, t3, 0x31);
    value = _mm256_add_pd(
        c0, _mm256_mul_pd(f, _mm256_add_pd(c1, _mm256_mul_pd(f, _mm256_add_pd(c2, _mm256_mul_pd(f, c3))))));
    // dT/dκ without its factor inverse_step, which the caller applies to the sums.
    slope = _mm256_add_pd(c1, _mm256_mul_pd(f, _mm256_add_pd(_mm256_mul_pd(two, c2),
                                                              _mm256_mul_pd(f, _mm256_mul_pd(three, c3)))));
  };
  cubic(0, td, dtd);
  cubic(4, tb, dtb);
}

double horizontal_sum(__m256d v) {
  alignas(32) double lanes[4];
  _mm256_store_pd(lanes, v);
  return (lanes[0] + lanes[1]) + (lanes[2] + lanes[3]);
}

}  // namespace

GradientSums gradient_avx2(const GradientInputs& in) {
  const __m256d inverse_step = _mm256_set1_pd(in.inverse_step);
  const __m256d top = _mm256_set1_pd(static_cast<double>(in.intervals));
  const __m256d lane = _mm256_set_pd(3.0, 1.0, 2.0, 0.0);  // frequencies j + (0, 2, 1, 3)
  const __m256d zero = _mm256_setzero_pd(), half = _mm256_set1_pd(0.5);
  const __m256d flux_d = _mm256_set1_pd(in.flux_disc), flux_b = _mm256_set1_pd(in.flux_bulge);
  const bool shared_psf = in.weights_bulge == in.weights_disc;
  __m256d a_e1 = zero, a_e2 = zero, a_size = zero, a_du = zero, a_dv = zero, a_fd = zero,
          a_fb = zero;
  GradientSums tail;
  std::size_t p = 0;
  for (std::size_t r = 0; r < in.run_count; ++r) {
    const FrequencyRun& frequencies = in.runs[r];
    const GradientRun run = gradient_run(in, frequencies, p);
    const double my = run.my;
    const __m256d ey = _mm256_set_pd(run.eyi, run.eyr, run.eyi, run.eyr);
    const __m256d qa = _mm256_set1_pd(in.q[0]), qb = _mm256_set1_pd(in.q[1] * my);
    const __m256d qc = _mm256_set1_pd(in.q[2] * my * my);
    // Along a run my is fixed, so the polynomial factors of the e and position terms are
    // sums of the moments Σ x, Σ x mx, Σ x mx² of the radial and shift terms: accumulate
    // those, and combine them with the coefficients once per run.
    __m256d r0 = zero, r1 = zero, r2 = zero, s0 = zero, s1 = zero;
    int j = 0;
    for (; j + 4 <= frequencies.length; j += 4) {
      const __m256d mx = _mm256_add_pd(_mm256_set1_pd(run.mx0 + j), lane);
      const __m256d kappa =
          _mm256_sqrt_pd(_mm256_add_pd(_mm256_mul_pd(_mm256_add_pd(_mm256_mul_pd(qa, mx), qb), mx), qc));
      const __m256d h01 = complex_multiply(_mm256_loadu_pd(run.ex + 2 * j), ey);
      const __m256d h23 = complex_multiply(_mm256_loadu_pd(run.ex + 2 * j + 4), ey);
      const __m256d g01 = _mm256_loadu_pd(run.g + 2 * j), g23 = _mm256_loadu_pd(run.g + 2 * j + 4);
      const __m256d zd01 = complex_multiply(_mm256_loadu_pd(run.w_d + 2 * j), h01);
      const __m256d zd23 = complex_multiply(_mm256_loadu_pd(run.w_d + 2 * j + 4), h23);
      __m256d udr, udi, ubr, ubi;
      split(complex_multiply(g01, zd01), complex_multiply(g23, zd23), udr, udi);
      if (shared_psf) {
        ubr = udr;
        ubi = udi;
      } else {
        const __m256d zb01 = complex_multiply(_mm256_loadu_pd(run.w_b + 2 * j), h01);
        const __m256d zb23 = complex_multiply(_mm256_loadu_pd(run.w_b + 2 * j + 4), h23);
        split(complex_multiply(g01, zb01), complex_multiply(g23, zb23), ubr, ubi);
      }
      __m256d td, tb, dtd, dtb;
      interpolate4(in.table, kappa, inverse_step, top, td, tb, dtd, dtb);
      // With one PSF for both components u_b = u_d: combine the templates first.
      const __m256d radial =
          shared_psf ? _mm256_mul_pd(udr, _mm256_add_pd(_mm256_mul_pd(flux_d, dtd),
                                                        _mm256_mul_pd(flux_b, dtb)))
                     : _mm256_add_pd(_mm256_mul_pd(flux_d, _mm256_mul_pd(dtd, udr)),
                                     _mm256_mul_pd(flux_b, _mm256_mul_pd(dtb, ubr)));
      const __m256d shift =
          shared_psf ? _mm256_mul_pd(udi, _mm256_add_pd(_mm256_mul_pd(flux_d, td),
                                                        _mm256_mul_pd(flux_b, tb)))
                     : _mm256_add_pd(_mm256_mul_pd(flux_d, _mm256_mul_pd(td, udi)),
                                     _mm256_mul_pd(flux_b, _mm256_mul_pd(tb, ubi)));
      // κ = 0 only at m = 0, where ∂κ²/∂e vanishes too: mask the 0.5/0 lane to 0.
      const __m256d positive = _mm256_cmp_pd(kappa, zero, _CMP_GT_OQ);
      const __m256d scaled =
          _mm256_and_pd(positive, _mm256_mul_pd(radial, _mm256_div_pd(half, kappa)));
      const __m256d scaled_mx = _mm256_mul_pd(scaled, mx);
      r0 = _mm256_add_pd(r0, scaled);
      r1 = _mm256_add_pd(r1, scaled_mx);
      r2 = _mm256_add_pd(r2, _mm256_mul_pd(scaled_mx, mx));
      s0 = _mm256_add_pd(s0, shift);
      s1 = _mm256_add_pd(s1, _mm256_mul_pd(shift, mx));
      a_size = _mm256_add_pd(a_size, _mm256_mul_pd(radial, kappa));
      a_fd = _mm256_add_pd(a_fd, _mm256_mul_pd(td, udr));
      a_fb = _mm256_add_pd(a_fb, _mm256_mul_pd(tb, ubr));
    }
    auto combine = [&](const double* q) {
      return _mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(_mm256_set1_pd(q[0]), r2),
                                         _mm256_mul_pd(_mm256_set1_pd(q[1] * my), r1)),
                           _mm256_mul_pd(_mm256_set1_pd(q[2] * my * my), r0));
    };
    a_e1 = _mm256_add_pd(a_e1, combine(in.q_e1));
    a_e2 = _mm256_add_pd(a_e2, combine(in.q_e2));
    a_du = _mm256_add_pd(a_du, _mm256_add_pd(_mm256_mul_pd(_mm256_set1_pd(in.shift_u[0]), s1),
                                             _mm256_mul_pd(_mm256_set1_pd(in.shift_u[1] * my), s0)));
    a_dv = _mm256_add_pd(a_dv, _mm256_add_pd(_mm256_mul_pd(_mm256_set1_pd(in.shift_v[0]), s1),
                                             _mm256_mul_pd(_mm256_set1_pd(in.shift_v[1] * my), s0)));
    for (; j < frequencies.length; ++j) gradient_frequency(in, run, j, tail);
    p += static_cast<std::size_t>(frequencies.length);
  }
  GradientSums s;
  s.e1 = in.inverse_step * horizontal_sum(a_e1) + tail.e1;
  s.e2 = in.inverse_step * horizontal_sum(a_e2) + tail.e2;
  s.size = in.inverse_step * horizontal_sum(a_size) + tail.size;
  s.du = horizontal_sum(a_du) + tail.du;
  s.dv = horizontal_sum(a_dv) + tail.dv;
  s.flux_disc = horizontal_sum(a_fd) + tail.flux_disc;
  s.flux_bulge = horizontal_sum(a_fb) + tail.flux_bulge;
  return s;
}

}  // namespace lensmc::detail

#else

namespace lensmc::detail {
GradientSums gradient_avx2(const GradientInputs& in) { return gradient_scalar(in); }
}  // namespace lensmc::detail

#endif
