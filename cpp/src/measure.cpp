// measure_group: the stages of measure_stages.hpp in order, and MeasureConfig::validate.
#include "lensmc/measure.hpp"

#include <cmath>

#include "lensmc/errors.hpp"
#include "measure_stages.hpp"

namespace lensmc {

void MeasureConfig::validate() const {
  using detail::require;
  auto finite = [](double v) { return std::isfinite(v); };
  prior.validate();
  optimiser.validate();
  sampler.validate();
  require(finite(initial_re) && initial_re >= prior.re_min && initial_re <= prior.re_max,
          "initial_re", "must lie inside the prior's r_e bounds");
  require(finite(shape_noise) && shape_noise > 0, "shape_noise", "must be positive");
  require(finite(star_size_cut) && star_size_cut >= 0, "star_size_cut", "must be >= 0");
  require(finite(kids_e_max) && kids_e_max > 0 && kids_e_max < 1, "kids_e_max",
          "must be in (0, 1)");
  require(finite(ftest_alpha) && ftest_alpha > 0 && ftest_alpha < 1, "ftest_alpha",
          "must be in (0, 1)");
  require(finite(min_acceptance) && min_acceptance >= 0 && min_acceptance < 1, "min_acceptance",
          "must be in [0, 1)");
  require(finite(min_coverage) && min_coverage >= 0 && min_coverage <= 1, "min_coverage",
          "must be in [0, 1]");
  require(finite(max_flux_extrapolation) && max_flux_extrapolation >= 1,
          "max_flux_extrapolation", "must be >= 1");
  require(finite(max_noise_ratio) && max_noise_ratio > 1, "max_noise_ratio", "must be > 1");
  require(finite(min_snr) && min_snr >= 0, "min_snr", "must be >= 0");
}

std::vector<ObjectMeasurement> measure_group(const Likelihood& likelihood,
                                             const std::vector<std::uint64_t>& ids,
                                             const MeasureConfig& config) {
  config.validate();
  const int objects = likelihood.objects();
  detail::require(static_cast<int>(ids.size()) == objects, "ids",
                  "need one id per object of the likelihood");
  std::vector<ObjectMeasurement> results(objects);
  for (int k = 0; k < objects; ++k) results[k].id = ids[k];
  if (likelihood.unmasked_pixels() == 0) {
    for (auto& r : results) r.flags |= kFlagNoData;
    return results;
  }

  // The group's random stream: the optimiser's seed first, then the sampler's draws.
  Rng rng = Rng::for_object(config.seed, ids[0]);
  const unsigned long optimiser_seed = static_cast<unsigned long>(rng.next());
  LikelihoodWorkspace ws(likelihood);
  detail::FitLayout layout(likelihood, ws);

  const detail::StartPoint start = detail::start_point(layout, config);
  const detail::PreOptimum pre = detail::pre_optimise(layout, start, config, optimiser_seed);
  const long optimiser_calls = layout.calls();
  if (!pre.best.ok) {
    for (auto& r : results) {
      r.flags |= kFlagOptimiserFailed;
      if (pre.gradient_fallback) r.flags |= kFlagGradientFallback;
      r.likelihood_calls = r.optimiser_calls = optimiser_calls;
      r.gradient_calls = layout.gradient_calls();
    }
    return results;
  }
  detail::Sampling sampling = detail::sample(layout, pre.best, start.box, config, rng);
  const bool importance_fallback =
      (sampling.chain.flags & chain_flag::importance_fallback) != 0;
  detail::summarise(layout, std::move(sampling), pre, optimiser_calls, config, results);
  for (auto& r : results) {
    r.gradient_calls = layout.gradient_calls();  // optimiser and sampler, via the target
    if (pre.gradient_fallback) r.flags |= kFlagGradientFallback;
    if (importance_fallback) r.flags |= kFlagImportanceFallback;
  }
  return results;
}

}  // namespace lensmc
