#include <lensmc/psf_convolver.hpp>
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include <optional>

#include <lensmc/errors.hpp>

#include "bindings.hpp"

namespace py = pybind11;

namespace lensmc::python {

using Image = py::array_t<double, py::array::c_style | py::array::forcecast>;

namespace {
PSFImage view(const Image& image, const char* name, std::optional<std::pair<double, double>> centre) {
  if (image.ndim() != 2) throw InvalidArgument(std::string(name) + ": must be a 2-D array");
  PSFImage v;
  v.data = image.data();
  v.ny = static_cast<int>(image.shape(0));
  v.nx = static_cast<int>(image.shape(1));
  if (centre) {
    v.centre_x = centre->first;
    v.centre_y = centre->second;
    if (!(v.centre_x >= 0 && v.centre_y >= 0))
      throw InvalidArgument(std::string(name) + ": centre must be non-negative (x, y) pixels");
  }
  return v;
}
}  // namespace

void bind_psf_convolver(py::module_& m) {
  py::class_<ConvolverConfig>(m, "ConvolverConfig")
      .def(py::init<>())
      .def_readwrite("stamp_size", &ConvolverConfig::stamp_size)
      .def_readwrite("oversampling", &ConvolverConfig::oversampling)
      .def_readwrite("pixel_response", &ConvolverConfig::pixel_response)
      .def_readwrite("support_threshold", &ConvolverConfig::support_threshold)
      .def_readwrite("max_centroid_offset", &ConvolverConfig::max_centroid_offset)
      .def("validate", &ConvolverConfig::validate);

  py::class_<PSFConvolver, std::shared_ptr<PSFConvolver>>(m, "PSFConvolver")
      .def(py::init([](const Image& psf, const ConvolverConfig& config,
                       std::optional<std::pair<double, double>> centre,
                       std::optional<Image> bulge_psf,
                       std::optional<std::pair<double, double>> bulge_centre) {
             const PSFImage disc = view(psf, "psf", centre);
             std::optional<PSFImage> bulge;
             if (bulge_psf) bulge = view(*bulge_psf, "bulge_psf", bulge_centre);
             py::gil_scoped_release release;
             return std::make_shared<PSFConvolver>(disc, config, bulge ? &*bulge : nullptr);
           }),
           py::arg("psf"), py::arg("config"), py::arg("centre") = py::none(),
           py::arg("bulge_psf") = py::none(), py::arg("bulge_centre") = py::none())
      .def_property_readonly("config", &PSFConvolver::config)
      .def_property_readonly("stamp_size", &PSFConvolver::stamp_size)
      .def_property_readonly("oversampling", &PSFConvolver::oversampling)
      .def_property_readonly("support_fraction", &PSFConvolver::support_fraction)
      .def_property_readonly("separate_bulge_psf", &PSFConvolver::separate_bulge_psf)
      .def("input_sum", &PSFConvolver::input_sum, py::arg("component"));
}

}  // namespace lensmc::python
