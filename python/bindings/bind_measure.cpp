#include <lensmc/errors.hpp>
#include <lensmc/measure.hpp>
#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include "bindings.hpp"

namespace py = pybind11;

namespace lensmc::python {

void bind_measure(py::module_& m) {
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
        for (const auto& r : results) out.append(measurement_to_dict(r));
        return out;
      },
      py::arg("likelihood"), py::arg("ids"), py::arg("config"),
      "Measure one object group; returns one dict per object.");
}

}  // namespace lensmc::python
