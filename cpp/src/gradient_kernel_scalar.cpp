#include "gradient_kernel.hpp"

namespace lensmc::detail {

GradientSums gradient_scalar(const GradientInputs& in) {
  GradientSums s;
  std::size_t p = 0;
  for (std::size_t r = 0; r < in.run_count; ++r) {
    const GradientRun run = gradient_run(in, in.runs[r], p);
    for (int j = 0; j < in.runs[r].length; ++j) gradient_frequency(in, run, j, s);
    p += static_cast<std::size_t>(in.runs[r].length);
  }
  return s;
}

}  // namespace lensmc::detail
