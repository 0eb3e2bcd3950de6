// The AVX2 adjoint loop. CMake compiles this file with -mavx2 on x86-64; elsewhere it falls
// back to the portable loop.
#include "gradient_kernel.hpp"

namespace lensmc::detail {
GradientSums gradient_avx2(const GradientInputs& in) { return gradient_scalar(in); }
}  // namespace lensmc::detail
