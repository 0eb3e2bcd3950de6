#pragma once
// Internal: process-wide FFTW planning. FFTW's planner is not thread-safe, so every plan is
// made (and destroyed) under one mutex; executing a plan with the new-array interface is.

#include <fftw3.h>

#include <mutex>

namespace lensmc::detail {

/// The one mutex that guards every FFTW planner call in the library.
std::mutex& fftw_planner_mutex();

/// The cached inverse real 2-D transform of an N × N image (half-spectrum in, image out),
/// planned once per N with FFTW_ESTIMATE so the plan, and so the rounding, is the same in
/// every process (FFTW_MEASURE picks algorithms by timing, which breaks reproducibility).
fftw_plan inverse_real_plan(int n);

/// The cached forward real 2-D transform of an N × N image (image in, half-spectrum out),
/// planned as inverse_real_plan is.
fftw_plan forward_real_plan(int n);

}  // namespace lensmc::detail
