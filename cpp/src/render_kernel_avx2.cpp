// The AVX2 render loop. CMake compiles this file with -mavx2 on x86-64; elsewhere it only
// reports that the kernel is unavailable.
#include "render_kernel.hpp"

#if defined(__AVX2__)

#include <immintrin.h>

#include <cmath>

#include "lensmc/template_bank.hpp"

namespace lensmc::detail {

namespace {

/// Template values of both components at four κ: the same operations as
/// interpolate_render_table, lane by lane. Each lane's interval is one 64-byte row of the
/// table (disc cubic, bulge cubic), loaded whole and transposed into coefficient vectors:
/// far fewer loads than gathering coefficient by coefficient.
inline void interpolate4(const double* table, __m256d kappa, __m256d inverse_step, __m256d top,
                         __m256d& disc, __m256d& bulge) {
  const __m256d t = _mm256_min_pd(_mm256_mul_pd(kappa, inverse_step), top);
  const __m128i i = _mm256_cvttpd_epi32(t);
  const __m256d f = _mm256_sub_pd(t, _mm256_cvtepi32_pd(i));
  alignas(16) int index[4];
  _mm_store_si128(reinterpret_cast<__m128i*>(index), i);
  const double* row[4];
  for (int l = 0; l < 4; ++l) row[l] = table + 8 * static_cast<std::size_t>(index[l]);
  auto horner = [&](int offset) {
    const __m256d r0 = _mm256_loadu_pd(row[0] + offset), r1 = _mm256_loadu_pd(row[1] + offset);
    const __m256d r2 = _mm256_loadu_pd(row[2] + offset), r3 = _mm256_loadu_pd(row[3] + offset);
    const __m256d t0 = _mm256_unpacklo_pd(r0, r1), t1 = _mm256_unpackhi_pd(r0, r1);
    const __m256d t2 = _mm256_unpacklo_pd(r2, r3), t3 = _mm256_unpackhi_pd(r2, r3);
    const __m256d c0 = _mm256_permute2f128_pd(t0, t2, 0x20);
    const __m256d c1 = _mm256_permute2f128_pd(t1, t3, 0x20);
    const __m256d c2 = _mm256_permute2f128_pd(t0, t2, 0x31);
    const __m256d c3 = _mm256_permute2f128_pd(t1, t3, 0x31);
    return _mm256_add_pd(
        c0, _mm256_mul_pd(f, _mm256_add_pd(c1, _mm256_mul_pd(f, _mm256_add_pd(c2, _mm256_mul_pd(f, c3))))));
  };
  disc = horner(0);
  bulge = horner(4);
}

/// (a × b) for two interleaved complex pairs, as the scalar code: (ar br - ai bi, ar bi + ai br).
inline __m256d complex_multiply(__m256d a, __m256d b) {
  const __m256d b_re = _mm256_movedup_pd(b);            // br br
  const __m256d b_im = _mm256_permute_pd(b, 0b1111);    // bi bi
  const __m256d a_swapped = _mm256_permute_pd(a, 0b0101);  // ai ar
  return _mm256_addsub_pd(_mm256_mul_pd(a, b_re), _mm256_mul_pd(a_swapped, b_im));
}

/// out += v × z for two complex values, v = (v0, v1) duplicated onto (re, im).
inline void accumulate_pair(double* out, __m256d v, __m256d z) {
  _mm256_storeu_pd(out, _mm256_add_pd(_mm256_loadu_pd(out), _mm256_mul_pd(v, z)));
}

template <bool Disc, bool Bulge, int Count>
struct Avx2Loop {
  static void run(const KernelInputs& in);
};

template <bool Disc, bool Bulge, int Count>
void Avx2Loop<Disc, Bulge, Count>::run(const KernelInputs& in) {
  const __m256d inverse_step = _mm256_set1_pd(in.inverse_step);
  const __m256d top = _mm256_set1_pd(static_cast<double>(in.intervals));
  const __m256d lane = _mm256_set_pd(3.0, 2.0, 1.0, 0.0);
  const bool shared_psf = in.weights_bulge == in.weights_disc;
  std::size_t p = 0;
  for (std::size_t r = 0; r < in.run_count; ++r) {
    const FrequencyRun& run = in.runs[r];
    const RunContext context = run_context<Count>(in, run, p, Disc, Bulge);
    const __m256d va = _mm256_set1_pd(context.a), vb = _mm256_set1_pd(context.b);
    const __m256d vc = _mm256_set1_pd(context.c);
    __m256d ey[Count];
    for (int e = 0; e < Count; ++e)
      ey[e] = _mm256_set_pd(context.eyi[e], context.eyr[e], context.eyi[e], context.eyr[e]);
    const double* w_d = context.w_d;
    const double* w_b = context.w_b;
    const double mx0 = context.mx0;
    int j = 0;
    for (; j + 4 <= run.length; j += 4) {
      const __m256d mx = _mm256_add_pd(_mm256_set1_pd(mx0), _mm256_add_pd(_mm256_set1_pd(j), lane));
      const __m256d kappa =
          _mm256_sqrt_pd(_mm256_add_pd(_mm256_mul_pd(_mm256_add_pd(_mm256_mul_pd(va, mx), vb), mx), vc));
      __m256d vd, vbulge;
      interpolate4(in.table, kappa, inverse_step, top, vd, vbulge);
      // The template values of frequencies j..j+3, duplicated onto (re, im) of each pair.
      const __m256d vd01 = _mm256_permute4x64_pd(vd, 0b01010000);
      const __m256d vd23 = _mm256_permute4x64_pd(vd, 0b11111010);
      const __m256d vb01 = _mm256_permute4x64_pd(vbulge, 0b01010000);
      const __m256d vb23 = _mm256_permute4x64_pd(vbulge, 0b11111010);
      for (int e = 0; e < Count; ++e) {
        const double* ex = context.ex[e];
        // Phases of frequencies j, j+1 (h01) and j+2, j+3 (h23): ex × ey.
        const __m256d h01 = complex_multiply(_mm256_loadu_pd(ex + 2 * j), ey[e]);
        const __m256d h23 = complex_multiply(_mm256_loadu_pd(ex + 2 * j + 4), ey[e]);
        __m256d zd01 = _mm256_setzero_pd(), zd23 = _mm256_setzero_pd();
        if constexpr (Disc) {
          double* od = context.od[e];
          zd01 = complex_multiply(_mm256_loadu_pd(w_d + 2 * j), h01);
          zd23 = complex_multiply(_mm256_loadu_pd(w_d + 2 * j + 4), h23);
          accumulate_pair(od + 2 * j, vd01, zd01);
          accumulate_pair(od + 2 * j + 4, vd23, zd23);
        }
        if constexpr (Bulge) {
          double* ob = context.ob[e];
          __m256d zb01, zb23;
          if (Disc && shared_psf) {
            zb01 = zd01;
            zb23 = zd23;
          } else {
            zb01 = complex_multiply(_mm256_loadu_pd(w_b + 2 * j), h01);
            zb23 = complex_multiply(_mm256_loadu_pd(w_b + 2 * j + 4), h23);
          }
          accumulate_pair(ob + 2 * j, vb01, zb01);
          accumulate_pair(ob + 2 * j + 4, vb23, zb23);
        }
      }
    }
    // The remaining frequencies of the run, exactly as the scalar loop does them.
    for (; j < run.length; ++j) accumulate_frequency<Disc, Bulge, Count>(in, context, j);
    p += static_cast<std::size_t>(run.length);
  }
}

}  // namespace

void accumulate_avx2(const KernelInputs& in) { dispatch<Avx2Loop>(in); }

bool avx2_available() { return __builtin_cpu_supports("avx2"); }

}  // namespace lensmc::detail

#else

namespace lensmc::detail {
void accumulate_avx2(const KernelInputs& in) { accumulate_scalar(in); }
bool avx2_available() { return false; }
}  // namespace lensmc::detail

#endif
