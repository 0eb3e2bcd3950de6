#include "fit_numerics.hpp"

#include <Eigen/Cholesky>

#include <algorithm>
#include <cmath>
#include <vector>

#include "lensmc/parameters.hpp"

namespace lensmc::detail {

using Vector = Eigen::VectorXd;

double penalised(LogTarget& target, const double* x, int size, int stride, double e_max,
                 Vector& scratch) {
  scratch = Eigen::Map<const Vector>(x, size);
  const double limit = e_max * (1.0 - 1e-9);
  double excess = 0.0;
  for (int k = 0; k + stride <= size; k += stride) {
    const double e = std::hypot(scratch[k + param::e1], scratch[k + param::e2]);
    if (e >= limit) {
      excess += e - limit;
      scratch[k + param::e1] *= limit / e * (1.0 - 1e-9);
      scratch[k + param::e2] *= limit / e * (1.0 - 1e-9);
    }
  }
  if (!target.in_support(scratch.data())) return -INFINITY;
  const double value = target.log_likelihood(scratch.data());
  return excess > 0.0 ? value - (std::abs(value) + 1.0) * 100.0 * excess : value;
}

double penalised_gradient(LogTarget& target, const double* x, int size, int stride,
                          double e_max, Vector& scratch, double* gradient) {
  scratch = Eigen::Map<const Vector>(x, size);
  const double limit = e_max * (1.0 - 1e-9);
  double excess = 0.0;
  // Per object: the unprojected |e| (0 when inside the disc) and the projected |p|.
  std::vector<double> norm, projected;
  norm.assign(size / stride + 1, 0.0);
  projected.assign(size / stride + 1, 0.0);
  for (int k = 0; k + stride <= size; k += stride) {
    const double e = std::hypot(scratch[k + param::e1], scratch[k + param::e2]);
    if (e >= limit) {
      excess += e - limit;
      const double c = limit * (1.0 - 1e-9);
      scratch[k + param::e1] *= c / e;
      scratch[k + param::e2] *= c / e;
      norm[k / stride] = e;
      projected[k / stride] = c;
    }
  }
  if (!target.in_support(scratch.data())) {
    for (int i = 0; i < size; ++i) gradient[i] = NAN;
    return -INFINITY;
  }
  const double value = target.log_likelihood_gradient(scratch.data(), gradient);
  if (!std::isfinite(value) || !std::isfinite(gradient[0])) {
    for (int i = 0; i < size; ++i) gradient[i] = NAN;
    return value;
  }
  if (excess == 0.0) return value;
  const double factor = 100.0;
  const double sign = value >= 0 ? 1.0 : -1.0;
  const double outer = 1.0 - factor * sign * excess;  // ∂F/∂V
  for (int i = 0; i < size; ++i) gradient[i] *= outer;
  for (int k = 0; k + stride <= size; k += stride) {
    const double e = norm[k / stride];
    if (e == 0.0) continue;
    const double c = projected[k / stride];
    const double e1 = x[k + param::e1], e2 = x[k + param::e2];
    const double g1 = gradient[k + param::e1], g2 = gradient[k + param::e2];
    // Jacobian of the projection p = c e/|e| (symmetric), applied to (g1, g2).
    const double e3 = e * e * e;
    const double j11 = c * (1.0 / e - e1 * e1 / e3), j22 = c * (1.0 / e - e2 * e2 / e3);
    const double j12 = -c * e1 * e2 / e3;
    const double pen = (std::abs(value) + 1.0) * factor;
    gradient[k + param::e1] = j11 * g1 + j12 * g2 - pen * e1 / e;
    gradient[k + param::e2] = j12 * g1 + j22 * g2 - pen * e2 / e;
  }
  return value - (std::abs(value) + 1.0) * factor * excess;
}

OptimiserResult optimise(LogTarget& target, const Vector& x, const std::vector<bool>& free,
                         const ParameterBox& box, int stride, double e_max,
                         const OptimiserConfig& config, unsigned long seed) {
  const Vector& lower = box.lower;
  const Vector& upper = box.upper;
  const Vector& step = box.step;
  std::vector<int> index;
  for (int i = 0; i < x.size(); ++i)
    if (free[i]) index.push_back(i);
  const int m = static_cast<int>(index.size());
  const Vector& scale = box.scale.size() == x.size() ? box.scale : box.step;
  Vector start(m), lo(m), hi(m), st(m), sc(m);
  for (int j = 0; j < m; ++j) {
    start[j] = std::clamp(x[index[j]], lower[index[j]], upper[index[j]]);
    lo[j] = lower[index[j]];
    hi[j] = upper[index[j]];
    st[j] = step[index[j]];
    sc[j] = scale[index[j]];
  }
  Vector full = x, scratch;
  auto objective = [&](const double* y) {
    for (int j = 0; j < m; ++j) full[index[j]] = y[j];
    return penalised(target, full.data(), static_cast<int>(full.size()), stride, e_max, scratch);
  };
  GradientObjective value_and_gradient;
  Vector full_gradient(x.size());
  if (config.gradient_algorithm != GradientAlgorithm::none && target.has_gradient()) {
    value_and_gradient = [&](const double* y, double* g) {
      for (int j = 0; j < m; ++j) full[index[j]] = y[j];
      const double v = penalised_gradient(target, full.data(), static_cast<int>(full.size()),
                                          stride, e_max, scratch, full_gradient.data());
      for (int j = 0; j < m; ++j) g[j] = full_gradient[index[j]];
      return v;
    };
  }
  OptimiserResult sub =
      maximise(objective, value_and_gradient, start, lo, hi, st, sc, config, seed);
  OptimiserResult result = sub;
  result.x = x;
  for (int j = 0; j < m; ++j) result.x[index[j]] = sub.x[j];
  return result;
}

Eigen::MatrixXd laplace_covariance(LogTarget& target, const Vector& x, const Vector& step) {
  const int n = static_cast<int>(x.size());
  Vector h = step;
  Vector y = x;
  auto value = [&](int i, double si, int j, double sj) {
    y = x;
    y[i] += si;
    y[j] += sj;
    return target.in_support(y.data()) ? target.log_likelihood(y.data()) : -INFINITY;
  };
  for (int i = 0; i < n; ++i) {
    for (int tries = 0; tries < 20; ++tries) {
      y = x;
      y[i] += h[i];
      const bool up = target.in_support(y.data());
      y[i] = x[i] - h[i];
      if (up && target.in_support(y.data())) break;
      h[i] *= 0.5;
    }
  }
  const double centre = target.log_likelihood(x.data());
  Eigen::MatrixXd hessian(n, n);
  for (int i = 0; i < n; ++i) {
    hessian(i, i) = (value(i, h[i], i, 0) - 2.0 * centre + value(i, -h[i], i, 0)) / (h[i] * h[i]);
    for (int j = 0; j < i; ++j) {
      hessian(i, j) = hessian(j, i) =
          (value(i, h[i], j, h[j]) - value(i, h[i], j, -h[j]) - value(i, -h[i], j, h[j]) +
           value(i, -h[i], j, -h[j])) / (4.0 * h[i] * h[j]);
    }
  }
  if (!hessian.allFinite()) return {};
  Eigen::LLT<Eigen::MatrixXd> llt(-hessian);
  if (llt.info() != Eigen::Success) return {};
  return llt.solve(Eigen::MatrixXd::Identity(n, n));
}

Vector curvature_scales(LogTarget& target, const Vector& x, double centre, const Vector& step,
                        double fallback, const Vector& cap) {
  Vector scales(x.size()), y = x;
  for (Eigen::Index i = 0; i < x.size(); ++i) {
    double h = step[i], curvature = NAN;
    for (int tries = 0; tries < 20 && !std::isfinite(curvature); ++tries, h *= 0.5) {
      y = x;
      y[i] = x[i] + h;
      if (!target.in_support(y.data())) continue;
      const double up = target.log_likelihood(y.data());
      y[i] = x[i] - h;
      if (!target.in_support(y.data())) continue;
      const double down = target.log_likelihood(y.data());
      curvature = (up - 2.0 * centre + down) / (h * h);
    }
    scales[i] = std::isfinite(curvature) && curvature < 0
                    ? std::min(1.0 / std::sqrt(-curvature), cap[i])
                    : fallback;
  }
  return scales;
}

}  // namespace lensmc::detail
