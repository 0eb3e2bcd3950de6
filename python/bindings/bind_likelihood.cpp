#include <lensmc/errors.hpp>
#include <lensmc/likelihood.hpp>
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include <string>

#include "bindings.hpp"

namespace py = pybind11;

namespace lensmc::python {

namespace {

using Image = py::array_t<double, py::array::c_style | py::array::forcecast>;

std::vector<double> copy_stamp(const Image& image, int n, const char* name) {
  if (image.ndim() != 2 || image.shape(0) != n || image.shape(1) != n)
    throw InvalidArgument(std::string(name) + ": must be a " + std::to_string(n) + "x" +
                          std::to_string(n) + " array (the convolver's stamp size)");
  return std::vector<double>(image.data(), image.data() + image.size());
}

/// The per-object arguments of the group methods: one GalaxyParams and two fluxes each.
void require_group_arguments(const Likelihood& l, const std::vector<GalaxyParams>& params,
                             const std::vector<double>& fluxes) {
  if (static_cast<int>(params.size()) != l.objects())
    throw InvalidArgument("params: need one entry per object");
  if (static_cast<int>(fluxes.size()) != 2 * l.objects())
    throw InvalidArgument("fluxes: need (disc, bulge) per object");
}

}  // namespace

void bind_likelihood(py::module_& m) {
  py::class_<ExposureStamp>(m, "ExposureStamp")
      .def(py::init([](const Image& data, const Image& weight,
                       std::shared_ptr<const PSFConvolver> convolver, const Jacobian& jacobian,
                       const std::vector<std::array<double, 2>>& positions, double du, double dv) {
             if (!convolver) throw InvalidArgument("convolver: must not be None");
             const int n = convolver->stamp_size();
             ExposureStamp x;
             x.data = copy_stamp(data, n, "data");
             x.weight = copy_stamp(weight, n, "weight");
             x.convolver = std::move(convolver);
             x.jacobian = jacobian;
             x.positions = positions;
             x.astrometric_du = du;
             x.astrometric_dv = dv;
             return x;
           }),
           py::arg("data"), py::arg("weight"), py::arg("convolver"), py::arg("jacobian"),
           py::arg("positions"), py::arg("astrometric_du") = 0.0,
           py::arg("astrometric_dv") = 0.0);

  py::class_<FluxSolution>(m, "FluxSolution")
      .def_property_readonly("flux", [](const FluxSolution& s) {
        return std::array<double, 2>{s.flux[0], s.flux[1]};
      })
      .def_readonly("gain", &FluxSolution::gain)
      .def_readonly("active", &FluxSolution::active);

  py::class_<Likelihood, std::shared_ptr<Likelihood>>(m, "Likelihood")
      .def(py::init([](std::shared_ptr<const TemplateBank> bank,
                       std::vector<ExposureStamp> exposures, const Prior& prior) {
             return std::make_shared<Likelihood>(std::move(bank), std::move(exposures), prior);
           }),
           py::arg("bank"), py::arg("exposures"), py::arg("prior") = Prior{})
      .def_property_readonly("objects", &Likelihood::objects)
      .def_property_readonly("exposures", &Likelihood::exposures)
      .def_property_readonly("unmasked_pixels", &Likelihood::unmasked_pixels)
      .def_property_readonly("data_chi2", &Likelihood::data_chi2)
      .def(
          "marginal",
          [](const Likelihood& l, const GalaxyParams& p) {
            LikelihoodWorkspace ws(l);
            FluxSolution s;
            const double value = l.marginal(p, ws, &s);
            return py::make_tuple(value, s);
          },
          py::arg("params"), "Flux-marginalised ln L of a single object and its flux solution.")
      .def(
          "joint",
          [](const Likelihood& l, const std::vector<GalaxyParams>& params,
             const std::vector<double>& fluxes) {
            require_group_arguments(l, params, fluxes);
            LikelihoodWorkspace ws(l);
            return l.joint(params.data(), fluxes.data(), ws);
          },
          py::arg("params"), py::arg("fluxes"))
      .def(
          "model",
          [](const Likelihood& l, const std::vector<GalaxyParams>& params,
             const std::vector<double>& fluxes, int exposure) {
            require_group_arguments(l, params, fluxes);
            if (exposure < 0 || exposure >= l.exposures())
              throw InvalidArgument("exposure: must be in [0, " +
                                    std::to_string(l.exposures()) + ")");
            const py::ssize_t n = l.exposure(exposure).convolver->stamp_size();
            py::array_t<double> image({n, n});
            LikelihoodWorkspace ws(l);
            l.model(params.data(), fluxes.data(), exposure, ws, image.mutable_data());
            return image;
          },
          py::arg("params"), py::arg("fluxes"), py::arg("exposure"),
          "The model of all objects in one exposure's stamp (N x N), as the fit sees it.")
      .def(
          "marginal_gradient",
          [](const Likelihood& l, const GalaxyParams& p) {
            LikelihoodWorkspace ws(l);
            FluxSolution s;
            py::array_t<double> gradient(Likelihood::kMarginalParameters);
            const double value = l.marginal_gradient(p, ws, gradient.mutable_data(), &s);
            return py::make_tuple(value, gradient, s);
          },
          py::arg("params"),
          "Flux-marginalised ln L, its gradient in (e1, e2, re, du, dv) (all NaN where not "
          "finite) and the flux solution.")
      .def(
          "joint_gradient",
          [](const Likelihood& l, const std::vector<GalaxyParams>& params,
             const std::vector<double>& fluxes) {
            require_group_arguments(l, params, fluxes);
            LikelihoodWorkspace ws(l);
            py::array_t<double> gradient({l.objects(), Likelihood::kJointParameters});
            const double value =
                l.joint_gradient(params.data(), fluxes.data(), ws, gradient.mutable_data());
            return py::make_tuple(value, gradient);
          },
          py::arg("params"), py::arg("fluxes"),
          "Joint ln L and its gradient, one row (e1, e2, re, du, dv, flux_disc, flux_bulge) "
          "per object (all NaN where not finite).");
}

}  // namespace lensmc::python
