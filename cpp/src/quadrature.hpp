#pragma once
// Internal: Gauss–Legendre quadrature rules.

#include <vector>

namespace lensmc::detail {

/// Nodes and weights of the n-point Gauss–Legendre rule on [-1, 1].
struct GaussLegendre {
  std::vector<double> nodes;
  std::vector<double> weights;
};

/// The n-point rule, computed by Newton iteration on the Legendre recurrence (exact to
/// rounding for the n ≤ 64 used here).
GaussLegendre gauss_legendre(int n);

/// A composite rule on [a, b]: the nodes and weights of `rule` mapped onto each of the panels
/// delimited by `edges` (strictly increasing), appended to `x` and `w`.
void append_composite(const GaussLegendre& rule, const std::vector<double>& edges,
                      std::vector<double>& x, std::vector<double>& w);

}  // namespace lensmc::detail
