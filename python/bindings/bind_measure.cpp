#include <lensmc/errors.hpp>
#include <lensmc/measure.hpp>
#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include "bindings.hpp"

namespace py = pybind11;

namespace lensmc::python {

void bind_measure(py::module_& m) {
  py::enum_<SamplerKind>(m, "SamplerKind")
      .value("tempered_metropolis", SamplerKind::tempered_metropolis)
      .value("affine_ensemble", SamplerKind::affine_ensemble)
      .value("parallel_tempering", SamplerKind::parallel_tempering);

  py::class_<SamplerConfig>(m, "SamplerConfig")
      .def(py::init<>())
      .def_readwrite("kind", &SamplerConfig::kind)
      .def_readwrite("burn_in", &SamplerConfig::burn_in)
      .def_readwrite("samples", &SamplerConfig::samples)
      .def_readwrite("heat", &SamplerConfig::heat)
      .def_readwrite("cool_steps", &SamplerConfig::cool_steps)
      .def_readwrite("restart_after_cooling", &SamplerConfig::restart_after_cooling)
      .def_readwrite("adapt_every", &SamplerConfig::adapt_every)
      .def_readwrite("initial_scale", &SamplerConfig::initial_scale)
      .def_readwrite("proposal_scale", &SamplerConfig::proposal_scale)
      .def_readwrite("ensemble_walkers", &SamplerConfig::ensemble_walkers)
      .def_readwrite("ensemble_stretch", &SamplerConfig::ensemble_stretch)
      .def_readwrite("pt_temperatures", &SamplerConfig::pt_temperatures)
      .def_readwrite("pt_ladder_ratio", &SamplerConfig::pt_ladder_ratio)
      .def_readwrite("pt_swap_interval", &SamplerConfig::pt_swap_interval)
      .def("validate", &SamplerConfig::validate);

  py::class_<OptimiserConfig>(m, "OptimiserConfig")
      .def(py::init<>())
      .def_readwrite("powell_evaluations", &OptimiserConfig::powell_evaluations)
      .def_readwrite("simplex_evaluations", &OptimiserConfig::simplex_evaluations)
      .def_readwrite("tolerance", &OptimiserConfig::tolerance)
      .def_readwrite("simplex_restarts", &OptimiserConfig::simplex_restarts)
      .def("validate", &OptimiserConfig::validate);

  py::class_<MeasureConfig>(m, "MeasureConfig")
      .def(py::init<>())
      .def_readwrite("prior", &MeasureConfig::prior)
      .def_readwrite("optimiser", &MeasureConfig::optimiser)
      .def_readwrite("sampler", &MeasureConfig::sampler)
      .def_readwrite("map_only", &MeasureConfig::map_only)
      .def_readwrite("initial_re", &MeasureConfig::initial_re)
      .def_readwrite("shape_noise", &MeasureConfig::shape_noise)
      .def_readwrite("star_size_cut", &MeasureConfig::star_size_cut)
      .def_readwrite("kids_e_max", &MeasureConfig::kids_e_max)
      .def_readwrite("ftest_alpha", &MeasureConfig::ftest_alpha)
      .def_readwrite("min_acceptance", &MeasureConfig::min_acceptance)
      .def_readwrite("min_coverage", &MeasureConfig::min_coverage)
      .def_readwrite("max_flux_extrapolation", &MeasureConfig::max_flux_extrapolation)
      .def_readwrite("max_noise_ratio", &MeasureConfig::max_noise_ratio)
      .def_readwrite("min_snr", &MeasureConfig::min_snr)
      .def_readwrite("resolve_bulge_mode", &MeasureConfig::resolve_bulge_mode)
      .def_readwrite("keep_chain", &MeasureConfig::keep_chain)
      .def_readwrite("seed", &MeasureConfig::seed)
      .def("validate", &MeasureConfig::validate);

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
