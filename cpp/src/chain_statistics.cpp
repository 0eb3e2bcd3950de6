#include "lensmc/chain_statistics.hpp"

#include <algorithm>
#include <cmath>
#include <string>

#include "lensmc/errors.hpp"

namespace lensmc {

namespace {

void check_chain(Eigen::Index rows) {
  detail::require(rows >= 2, "chain",
                  "needs at least 2 samples (rows), got " + std::to_string(rows));
}

void check_stride(int stride) {
  detail::require(stride >= 1, "stride", "must be >= 1, got " + std::to_string(stride));
}

/// A series minus its mean, and its (1/N) variance: what every lag product needs.
struct CentredSeries {
  Eigen::VectorXd d;
  double variance;
  explicit CentredSeries(const Eigen::Ref<const Eigen::VectorXd>& x)
      : d(x.array() - x.mean()), variance(d.squaredNorm() / static_cast<double>(x.size())) {}

  /// R at a lag of `rows` rows; 0 < rows < N and variance > 0.
  double correlation(Eigen::Index rows) const {
    const Eigen::Index pairs = d.size() - rows;
    return d.head(pairs).dot(d.tail(pairs)) / (static_cast<double>(pairs) * variance);
  }
};

}  // namespace

Eigen::VectorXd chain_mean(const Eigen::Ref<const Eigen::MatrixXd>& chain) {
  check_chain(chain.rows());
  return chain.colwise().mean().transpose();
}

Eigen::MatrixXd chain_covariance(const Eigen::Ref<const Eigen::MatrixXd>& chain) {
  check_chain(chain.rows());
  const Eigen::MatrixXd centred = chain.rowwise() - chain.colwise().mean();
  return (centred.transpose() * centred) / static_cast<double>(chain.rows() - 1);
}

Eigen::VectorXd autocorrelation_function(const Eigen::Ref<const Eigen::VectorXd>& series,
                                         int max_lag, int stride) {
  check_chain(series.size());
  check_stride(stride);
  const Eigen::Index n = series.size();
  detail::require(max_lag >= 0 && static_cast<Eigen::Index>(max_lag) * stride <= n - 1,
                  "max_lag", "must be in [0, (N - 1) / stride] = [0, " +
                                 std::to_string((n - 1) / stride) + "]");
  const CentredSeries centred(series);
  Eigen::VectorXd r(max_lag + 1);
  r[0] = 1.0;
  for (int k = 1; k <= max_lag; ++k)
    r[k] = centred.variance > 0.0 ? centred.correlation(static_cast<Eigen::Index>(k) * stride)
                                  : 1.0;
  return r;
}

double autocorrelation_time(const Eigen::Ref<const Eigen::VectorXd>& series, int stride) {
  check_chain(series.size());
  check_stride(stride);
  const Eigen::Index n = series.size();
  // A chain that never moved is one sample; test equality, not the variance, which rounding
  // leaves at ~1e-33 for a constant series.
  if (series.maxCoeff() == series.minCoeff()) return static_cast<double>(n);
  const CentredSeries centred(series);
  if (!(centred.variance > 0.0)) return static_cast<double>(n);

  // Geyer's initial positive sequence: τ = -R_0 + 2 Σ_m Γ_m over the leading run of
  // positive pair sums Γ_m = R_{2m} + R_{2m+1}, which is 1 + 2 Σ_{k=1}^{M} R_k.
  const Eigen::Index max_lag = (n - 1) / stride;
  double pair_sum_total = 0.0;
  bool any_pair = false;
  for (Eigen::Index m = 0; 2 * m + 1 <= max_lag; ++m) {
    const double r_even = m == 0 ? 1.0 : centred.correlation(2 * m * stride);
    const double r_odd = centred.correlation((2 * m + 1) * stride);
    const double pair = r_even + r_odd;
    if (pair < 0.0) break;
    pair_sum_total += pair;
    any_pair = true;
  }
  // No complete pair (fewer than two steps per chain): no information beyond R_0.
  const double tau = any_pair ? 2.0 * pair_sum_total - 1.0 : 1.0;
  const double floor = 1.0 / std::max(1.0, std::log10(static_cast<double>(n)));
  return std::max(tau, floor);
}

Eigen::VectorXd autocorrelation_times(const Eigen::Ref<const Eigen::MatrixXd>& chain, int stride) {
  check_chain(chain.rows());
  check_stride(stride);
  Eigen::VectorXd tau(chain.cols());
  for (Eigen::Index j = 0; j < chain.cols(); ++j)
    tau[j] = autocorrelation_time(chain.col(j), stride);
  return tau;
}

Eigen::VectorXd effective_sample_sizes(const Eigen::Ref<const Eigen::MatrixXd>& chain, int stride) {
  const Eigen::VectorXd tau = autocorrelation_times(chain, stride);
  return static_cast<double>(chain.rows()) * tau.cwiseInverse();
}

}  // namespace lensmc
