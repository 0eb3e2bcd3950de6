#pragma once
/// @file chain_statistics.hpp
/// Summary statistics and convergence diagnostics of Markov chains (paper, App. C).
///
/// A chain is a matrix with one row per sample and one column per parameter. All values must
/// be finite. Every function throws InvalidArgument("chain: ...") for a chain with fewer than
/// two samples and InvalidArgument("stride: ...") for a stride < 1.
///
/// `stride` supports several equally long-running chains flattened into one: with stride W,
/// row t belongs to chain t mod W at step t / W (the order an ensemble sampler produces
/// samples in, sweep by sweep), and lag k means k steps of each chain, i.e. k W rows. The
/// mean and variance are those of all rows together. stride = 1 is a single chain.

#include <Eigen/Core>

namespace lensmc {

/// Column means, (1/N) Σ_t x_t.
Eigen::VectorXd chain_mean(const Eigen::Ref<const Eigen::MatrixXd>& chain);

/// Unbiased sample covariance, (1/(N-1)) Σ_t (x_t - x̄)(x_t - x̄)ᵀ (the paper's C_ij).
Eigen::MatrixXd chain_covariance(const Eigen::Ref<const Eigen::MatrixXd>& chain);

/// Sample autocorrelation function of one series, R_k for k = 0 … max_lag:
/// R_k = Σ_{t=0}^{N-kW-1} (x_{t+kW} - x̄)(x_t - x̄) / ((N - kW) σ̂²), σ̂² = (1/N) Σ (x_t - x̄)²,
/// so R_0 = 1. max_lag must be in [0, (N-1)/W]. A series with zero variance has R_k = 1 for
/// every k (it is perfectly correlated with itself: it never moved).
Eigen::VectorXd autocorrelation_function(const Eigen::Ref<const Eigen::VectorXd>& series,
                                         int max_lag, int stride = 1);

/// Integrated autocorrelation time τ = 1 + 2 Σ_{k=1}^{M} R_k with Geyer's (1992) initial
/// positive sequence truncation, in steps of one chain.
///
/// The lags are taken in pairs Γ_m = R_{2m} + R_{2m+1}, and the sum stops before the first
/// pair with Γ_m < 0, so M = 2m - 1 where m is that pair: this is the paper's cut-off
/// "R_{k-1} + R_k < 0" read at odd k. (Testing the condition at every k instead, with
/// overlapping pairs, would stop after R_1 for an anticorrelated chain and give τ ≤ 0
/// where the true value is positive; for positively correlated chains the two agree to
/// noise.) If no pair turns negative, all available lags are used. The result is floored at
/// 1 / max(1, log10 N) (the cap ESS ≤ N log10 N used by Stan) so that noise in a strongly
/// anticorrelated chain cannot give τ ≤ 0. A zero-variance series (all N values equal: the
/// chain never moved) has τ = N, i.e. one effective sample.
double autocorrelation_time(const Eigen::Ref<const Eigen::VectorXd>& series, int stride = 1);

/// autocorrelation_time() of every column.
Eigen::VectorXd autocorrelation_times(const Eigen::Ref<const Eigen::MatrixXd>& chain,
                                      int stride = 1);

/// Effective sample size N_eff = N / τ (the paper's App. C), for N samples in total.
inline double effective_sample_size(double samples, double autocorrelation_time) {
  return samples / autocorrelation_time;
}

/// N / τ for every column of the chain (N = number of rows).
Eigen::VectorXd effective_sample_sizes(const Eigen::Ref<const Eigen::MatrixXd>& chain,
                                       int stride = 1);

}  // namespace lensmc
