#include <lensmc/version.hpp>

#include "bindings.hpp"

PYBIND11_MODULE(_core, m) {
  m.doc() = "lensmc C++ core (private: use the lensmc package)";
  m.attr("__version__") = lensmc::version;
  lensmc::python::bind_errors(m);
  lensmc::python::bind_parameters(m);
  lensmc::python::bind_config(m);  // before bind_likelihood, whose arguments default to a Prior
  lensmc::python::bind_template_bank(m);
  lensmc::python::bind_psf_convolver(m);
  lensmc::python::bind_galaxy_renderer(m);
  lensmc::python::bind_likelihood(m);
  lensmc::python::bind_measure(m);
  lensmc::python::bind_record(m);
}
