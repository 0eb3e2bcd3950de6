#include "render_kernel.hpp"

namespace lensmc::detail {

namespace {

template <bool Disc, bool Bulge, int Count>
struct ScalarLoop {
  static void run(const KernelInputs& in);
};

template <bool Disc, bool Bulge, int Count>
void ScalarLoop<Disc, Bulge, Count>::run(const KernelInputs& in) {
  std::size_t p = 0;
  for (std::size_t r = 0; r < in.run_count; ++r) {
    const FrequencyRun& run = in.runs[r];
    const RunContext context = run_context<Count>(in, run, p, Disc, Bulge);
    for (int j = 0; j < run.length; ++j) accumulate_frequency<Disc, Bulge, Count>(in, context, j);
    p += static_cast<std::size_t>(run.length);
  }
}

}  // namespace

void accumulate_scalar(const KernelInputs& in) {
  dispatch<ScalarLoop>(in);
}

}  // namespace lensmc::detail
