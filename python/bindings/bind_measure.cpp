#include <lensmc/errors.hpp>
#include <lensmc/measure.hpp>
#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include "bindings.hpp"

namespace py = pybind11;

namespace lensmc::python {

namespace {

py::dict to_dict(const ObjectMeasurement& r) {
  py::dict d;
  d["id"] = r.id;
  d["e1"] = r.e1;
  d["e2"] = r.e2;
  d["re"] = r.re;
  d["du"] = r.du;
  d["dv"] = r.dv;
  d["flux_disc"] = r.flux_disc;
  d["flux_bulge"] = r.flux_bulge;
  d["flux"] = r.flux;
  d["bulge_fraction"] = r.bulge_fraction;
  d["e_covariance"] = Eigen::Matrix2d(r.e_covariance);
  d["e_var"] = r.e_var;
  d["weight"] = r.weight;
  d["weight_kids"] = r.weight_kids;
  d["snr"] = r.snr;
  d["chi2"] = r.chi2;
  d["dof"] = r.dof;
  d["chi2_background"] = r.chi2_background;
  d["dof_background"] = r.dof_background;
  d["ftest_pvalue"] = r.ftest_pvalue;
  d["acceptance"] = r.acceptance;
  d["autocorrelation_time"] = Eigen::VectorXd(r.autocorrelation_time);
  d["effective_samples"] = Eigen::VectorXd(r.effective_samples);
  d["map"] = std::vector<double>(r.map, r.map + 7);
  d["likelihood_calls"] = r.likelihood_calls;
  d["optimiser_calls"] = r.optimiser_calls;
  d["flags"] = r.flags;
  d["chain"] = Eigen::MatrixXd(r.chain);
  return d;
}

}  // namespace

void bind_measure(py::module_& m) {
  py::dict flags;
  flags["NO_DATA"] = static_cast<std::uint32_t>(kFlagNoData);
  flags["OPTIMISER_FAILED"] = static_cast<std::uint32_t>(kFlagOptimiserFailed);
  flags["SAMPLER_FAILED"] = static_cast<std::uint32_t>(kFlagSamplerFailed);
  flags["LOW_ACCEPTANCE"] = static_cast<std::uint32_t>(kFlagLowAcceptance);
  flags["BAD_FIT"] = static_cast<std::uint32_t>(kFlagBadFit);
  flags["NO_BACKGROUND"] = static_cast<std::uint32_t>(kFlagNoBackground);
  flags["AT_PRIOR_BOUND"] = static_cast<std::uint32_t>(kFlagAtPriorBound);
  flags["BULGE_MODE_SWAPPED"] = static_cast<std::uint32_t>(kFlagBulgeModeSwapped);
  flags["NON_FINITE"] = static_cast<std::uint32_t>(kFlagNonFinite);
  flags["NO_COVARIANCE"] = static_cast<std::uint32_t>(kFlagNoCovariance);
  m.attr("MEASUREMENT_FLAGS") = flags;
  m.attr("FLAGS_VERSION") = kFlagsVersion;

  m.def(
      "measure_group",
      [](const Likelihood& likelihood, const std::vector<std::uint64_t>& ids,
         const MeasureConfig& config) {
        std::vector<ObjectMeasurement> results;
        {
          py::gil_scoped_release release;
          results = measure_group(likelihood, ids, config);
        }
        py::list out;
        for (const auto& r : results) out.append(to_dict(r));
        return out;
      },
      py::arg("likelihood"), py::arg("ids"), py::arg("config"),
      "Measure one object group; returns one dict per object.");
}

}  // namespace lensmc::python
