// The parameter layout of lensmc/parameters.hpp: names in layout order and the strides of
// the flux-marginalised and joint fits (the columns of MAP records and chains).
#include <lensmc/parameters.hpp>

#include "bindings.hpp"

namespace py = pybind11;

namespace lensmc::python {

void bind_parameters(py::module_& m) {
  py::tuple names(param::names.size());
  for (std::size_t i = 0; i < param::names.size(); ++i) names[i] = py::str(param::names[i]);
  m.attr("PARAMETER_NAMES") = names;
  m.attr("MARGINAL_STRIDE") = param::marginal_stride;
  m.attr("JOINT_STRIDE") = param::joint_stride;
}

}  // namespace lensmc::python
