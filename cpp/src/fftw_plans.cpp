#include "fftw_plans.hpp"

#include <map>

#include "lensmc/errors.hpp"

namespace lensmc::detail {

std::mutex& fftw_planner_mutex() {
  static std::mutex mutex;
  return mutex;
}

fftw_plan inverse_real_plan(int n) {
  std::lock_guard<std::mutex> lock(fftw_planner_mutex());
  static std::map<int, fftw_plan> plans;  // never freed: plans live as long as the process
  auto found = plans.find(n);
  if (found != plans.end()) return found->second;
  auto* in = static_cast<fftw_complex*>(fftw_malloc(sizeof(fftw_complex) * n * (n / 2 + 1)));
  auto* out = static_cast<double*>(fftw_malloc(sizeof(double) * n * n));
  fftw_plan plan = (in && out) ? fftw_plan_dft_c2r_2d(n, n, in, out, FFTW_ESTIMATE) : nullptr;
  fftw_free(in);
  fftw_free(out);
  if (!plan) throw Error("FFTW could not plan an inverse transform of size " + std::to_string(n));
  plans.emplace(n, plan);
  return plan;
}

}  // namespace lensmc::detail
