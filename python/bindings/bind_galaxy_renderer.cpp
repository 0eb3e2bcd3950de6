#include <lensmc/galaxy_renderer.hpp>
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include <mutex>

#include <lensmc/errors.hpp>

#include "bindings.hpp"

namespace py = pybind11;

namespace lensmc::python {

namespace {

/// A renderer plus one reusable workspace for calls from Python. Calls that find the
/// workspace busy (another Python thread, GIL released) use a temporary one.
struct PyRenderer {
  GalaxyRenderer renderer;
  RenderWorkspace workspace;
  std::mutex busy;
  PyRenderer(std::shared_ptr<const TemplateBank> bank,
             std::shared_ptr<const PSFConvolver> convolver, const Jacobian& jacobian,
             double offset_u, double offset_v)
      : renderer(std::move(bank), convolver, jacobian, offset_u, offset_v),
        workspace(*convolver) {}
};

Components components_from_name(const std::string& name) {
  if (name == "both") return Components::both;
  if (name == "disc") return Components::disc;
  if (name == "bulge") return Components::bulge;
  throw InvalidArgument("components: must be 'disc', 'bulge' or 'both', got '" + name + "'");
}

}  // namespace

void bind_galaxy_renderer(py::module_& m) {
  py::class_<GalaxyParams>(m, "GalaxyParams")
      .def(py::init<double, double, double, double, double>(), py::arg("e1") = 0.0,
           py::arg("e2") = 0.0, py::arg("re") = 0.3, py::arg("du") = 0.0, py::arg("dv") = 0.0)
      .def_readwrite("e1", &GalaxyParams::e1)
      .def_readwrite("e2", &GalaxyParams::e2)
      .def_readwrite("re", &GalaxyParams::re)
      .def_readwrite("du", &GalaxyParams::du)
      .def_readwrite("dv", &GalaxyParams::dv);

  py::class_<Jacobian>(m, "Jacobian")
      .def(py::init<double, double, double, double>(), py::arg("dudx"), py::arg("dudy"),
           py::arg("dvdx"), py::arg("dvdy"))
      .def_readonly("dudx", &Jacobian::dudx)
      .def_readonly("dudy", &Jacobian::dudy)
      .def_readonly("dvdx", &Jacobian::dvdx)
      .def_readonly("dvdy", &Jacobian::dvdy)
      .def("validate", &Jacobian::validate);

  py::class_<PyRenderer>(m, "GalaxyRenderer")
      .def(py::init<std::shared_ptr<const TemplateBank>, std::shared_ptr<const PSFConvolver>,
                    const Jacobian&, double, double>(),
           py::arg("bank"), py::arg("convolver"), py::arg("jacobian"), py::arg("offset_u") = 0.0,
           py::arg("offset_v") = 0.0)
      .def_property_readonly("stamp_size",
                             [](const PyRenderer& r) { return r.renderer.stamp_size(); })
      .def(
          "render",
          [](PyRenderer& self, const GalaxyParams& params, const std::string& which) {
            const Components c = components_from_name(which);
            const py::ssize_t n = self.renderer.stamp_size();
            py::array_t<double> disc({n, n}), bulge({n, n});
            double* d = (static_cast<int>(c) & 1) ? disc.mutable_data() : nullptr;
            double* b = (static_cast<int>(c) & 2) ? bulge.mutable_data() : nullptr;
            {
              py::gil_scoped_release release;
              std::unique_lock<std::mutex> lock(self.busy, std::try_to_lock);
              if (lock.owns_lock()) {
                self.renderer.render(params, self.workspace, d, b);
              } else {
                RenderWorkspace temporary(self.renderer.convolver());
                self.renderer.render(params, temporary, d, b);
              }
            }
            py::object none = py::none();
            return py::make_tuple(d ? py::object(disc) : none, b ? py::object(bulge) : none);
          },
          py::arg("params"), py::arg("components") = "both");
}

}  // namespace lensmc::python
