#include "render_kernel.hpp"

namespace lensmc::detail {

namespace {

template <bool Disc, bool Bulge>
void run_loop(const KernelInputs& in) {
  std::size_t p = 0;
  for (std::size_t r = 0; r < in.run_count; ++r) {
    const FrequencyRun& run = in.runs[r];
    const RunContext context = run_context(in, run, p, Disc, Bulge);
    for (int j = 0; j < run.length; ++j) accumulate_frequency<Disc, Bulge>(in, context, j);
    p += static_cast<std::size_t>(run.length);
  }
}

}  // namespace

void accumulate_scalar(const KernelInputs& in) {
  if (in.out_disc && in.out_bulge) {
    run_loop<true, true>(in);
  } else if (in.out_disc) {
    run_loop<true, false>(in);
  } else if (in.out_bulge) {
    run_loop<false, true>(in);
  }
}

}  // namespace lensmc::detail
