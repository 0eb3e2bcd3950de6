#pragma once
// Declarations of the per-class binding functions called by module.cpp.

#include <lensmc/measurement_record.hpp>
#include <pybind11/pybind11.h>

namespace lensmc::python {

void bind_errors(pybind11::module_& m);
void bind_parameters(pybind11::module_& m);
void bind_config(pybind11::module_& m);
void bind_template_bank(pybind11::module_& m);
void bind_psf_convolver(pybind11::module_& m);
void bind_galaxy_renderer(pybind11::module_& m);
void bind_likelihood(pybind11::module_& m);
void bind_measure(pybind11::module_& m);
void bind_record(pybind11::module_& m);

/// The Python result dict of one measured object, built from kMeasurementRecord.
pybind11::dict measurement_to_dict(const ObjectMeasurement& measurement);

}  // namespace lensmc::python
