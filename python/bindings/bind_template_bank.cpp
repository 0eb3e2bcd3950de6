#include <lensmc/template_bank.hpp>
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include <string>

#include <lensmc/errors.hpp>

#include "bindings.hpp"

namespace py = pybind11;

namespace lensmc::python {

Component component_from_name(const std::string& name) {
  if (name == "disc") return Component::disc;
  if (name == "bulge") return Component::bulge;
  throw InvalidArgument("component: must be 'disc' or 'bulge', got '" + name + "'");
}

void bind_template_bank(py::module_& m) {
  py::class_<ProfileConfig>(m, "ProfileConfig")
      .def(py::init<>())
      .def_readwrite("disc_truncation", &ProfileConfig::disc_truncation)
      .def_readwrite("bulge_sersic_index", &ProfileConfig::bulge_sersic_index)
      .def_readwrite("bulge_size_ratio", &ProfileConfig::bulge_size_ratio)
      .def_readwrite("bulge_truncation", &ProfileConfig::bulge_truncation)
      .def_readwrite("kappa_max", &ProfileConfig::kappa_max)
      .def_readwrite("kappa_step", &ProfileConfig::kappa_step)
      .def_property_readonly("bulge_sersic_b", &ProfileConfig::bulge_sersic_b)
      .def_static("paper", &ProfileConfig::paper,
                  "The paper's model: disc cut at 4.5 r_e, n_b = 1 bulge with r_h = 0.15 r_e "
                  "cut at 4.5 r_h (the preset 'paper').")
      .def("validate", &ProfileConfig::validate);

  py::class_<TemplateBank, std::shared_ptr<TemplateBank>>(m, "TemplateBank")
      .def(py::init<const ProfileConfig&>(), py::arg("config"),
           py::call_guard<py::gil_scoped_release>())
      .def_property_readonly("config", &TemplateBank::config)
      .def(
          "value",
          [](const TemplateBank& bank, const std::string& name,
             py::array_t<double, py::array::c_style | py::array::forcecast> kappa) {
            const Component c = component_from_name(name);
            py::array_t<double> out(kappa.request().shape);
            const double* in = kappa.data();
            double* o = out.mutable_data();
            for (py::ssize_t i = 0; i < kappa.size(); ++i) o[i] = bank.value(c, in[i]);
            return out;
          },
          py::arg("component"), py::arg("kappa"))
      .def(
          "exact",
          [](const TemplateBank& bank, const std::string& name, double kappa) {
            return bank.exact(component_from_name(name), kappa);
          },
          py::arg("component"), py::arg("kappa"))
      .def(
          "truncated_flux_fraction",
          [](const TemplateBank& bank, const std::string& name) {
            return bank.truncated_flux_fraction(component_from_name(name));
          },
          py::arg("component"));
}

}  // namespace lensmc::python
