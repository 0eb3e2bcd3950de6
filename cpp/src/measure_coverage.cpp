// Part of the summary stage: how much of an object's fitted model, and of its shape
// information, falls on usable pixels (weight > 0).
#include <algorithm>
#include <cmath>

#include "measure_stages.hpp"

namespace lensmc::detail {

namespace {

/// Mean of the positive weights of an exposure: the weight a masked pixel would have had.
double mean_positive_weight(const ExposureStamp& x) {
  double sum = 0.0;
  long count = 0;
  for (double w : x.weight)
    if (w > 0) {
      sum += w;
      ++count;
    }
  return count > 0 ? sum / count : 0.0;
}

}  // namespace

Coverage coverage(const Likelihood& likelihood, const std::vector<ObjectFit>& fits, int k,
                  LikelihoodWorkspace& ws) {
  const int objects = static_cast<int>(fits.size());
  std::vector<GalaxyParams> params;
  for (const ObjectFit& f : fits) params.push_back(f.params);
  // Object k alone; only its bulge fraction matters, not its flux scale (ratios below).
  std::vector<double> fluxes(2 * objects, 0.0);
  const double total = fits[k].flux_disc + fits[k].flux_bulge;
  if (std::isfinite(total) && total > 0) {
    fluxes[2 * k] = std::max(0.0, fits[k].flux_disc) / total;
    fluxes[2 * k + 1] = std::max(0.0, fits[k].flux_bulge) / total;
  } else {
    fluxes[2 * k] = 1.0;
  }
  // Central differences in e1 and e2, kept inside |e| < 1 where the model is defined.
  const GalaxyParams centre = params[k];
  const double h = std::min(1e-3, 0.5 * (1.0 - std::hypot(centre.e1, centre.e2)));

  Coverage c;
  c.per_exposure = Eigen::VectorXd::Constant(likelihood.exposures(), NAN);
  double flux_all = 0, flux_usable = 0, info_all = 0, info_usable = 0;
  std::vector<double> model, plus, minus;
  for (int e = 0; e < likelihood.exposures(); ++e) {
    const ExposureStamp& x = likelihood.exposure(e);
    const std::size_t n = x.data.size();
    model.resize(n);
    plus.resize(n);
    minus.resize(n);
    params[k] = centre;
    likelihood.model(params.data(), fluxes.data(), e, ws, model.data());
    double all = 0, usable = 0;
    for (std::size_t i = 0; i < n; ++i) {
      all += model[i];
      if (x.weight[i] > 0) usable += model[i];
    }
    if (all > 0) c.per_exposure[e] = usable / all;
    flux_all += all;
    flux_usable += usable;
    if (!(h > 0)) continue;
    const double fill = mean_positive_weight(x);
    for (int component = 0; component < 2; ++component) {
      params[k] = centre;
      (component == 0 ? params[k].e1 : params[k].e2) += h;
      likelihood.model(params.data(), fluxes.data(), e, ws, plus.data());
      params[k] = centre;
      (component == 0 ? params[k].e1 : params[k].e2) -= h;
      likelihood.model(params.data(), fluxes.data(), e, ws, minus.data());
      for (std::size_t i = 0; i < n; ++i) {
        const double d = (plus[i] - minus[i]) / (2 * h);
        const double w = x.weight[i];
        info_all += (w > 0 ? w : fill) * d * d;
        if (w > 0) info_usable += w * d * d;
      }
    }
  }
  params[k] = centre;
  if (flux_all > 0) c.flux = std::clamp(flux_usable / flux_all, 0.0, 1.0);
  if (info_all > 0) c.shape = std::clamp(info_usable / info_all, 0.0, 1.0);
  return c;
}

}  // namespace lensmc::detail
