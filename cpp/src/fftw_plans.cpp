#include "fftw_plans.hpp"

#include <map>

#include "lensmc/errors.hpp"

namespace lensmc::detail {

std::mutex& fftw_planner_mutex() {
  static std::mutex mutex;
  return mutex;
}

namespace {

/// Plan (once per size and direction, under the planner mutex) a real 2-D transform.
fftw_plan cached_real_plan(int n, bool forward) {
  std::lock_guard<std::mutex> lock(fftw_planner_mutex());
  // The plans live as long as the process. The map is never destroyed (a function-local
  // static object would be, at exit, leaving its plans unreachable: a leak to LeakSanitizer,
  // and a dangling cache for any code that still renders during static destruction).
  static auto* const plans = new std::map<std::pair<int, bool>, fftw_plan>();
  const auto key = std::make_pair(n, forward);
  auto found = plans->find(key);
  if (found != plans->end()) return found->second;
  auto* spectrum = static_cast<fftw_complex*>(fftw_malloc(sizeof(fftw_complex) * n * (n / 2 + 1)));
  auto* image = static_cast<double*>(fftw_malloc(sizeof(double) * n * n));
  fftw_plan plan = nullptr;
  if (spectrum && image) {
    plan = forward ? fftw_plan_dft_r2c_2d(n, n, image, spectrum, FFTW_ESTIMATE)
                   : fftw_plan_dft_c2r_2d(n, n, spectrum, image, FFTW_ESTIMATE);
  }
  fftw_free(spectrum);
  fftw_free(image);
  if (!plan) throw Error("FFTW could not plan a transform of size " + std::to_string(n));
  plans->emplace(key, plan);
  return plan;
}

}  // namespace

fftw_plan inverse_real_plan(int n) { return cached_real_plan(n, false); }

fftw_plan forward_real_plan(int n) { return cached_real_plan(n, true); }

}  // namespace lensmc::detail
