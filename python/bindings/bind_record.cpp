// The measurement record and the flags, exported from their tables (measurement_record.hpp,
// flags.hpp): the result dict of one object, the field table, the flag table and versions.
#include <lensmc/flags.hpp>
#include <lensmc/measurement_record.hpp>
#include <pybind11/eigen.h>
#include <pybind11/stl.h>

#include <vector>

#include "bindings.hpp"

namespace py = pybind11;

namespace lensmc::python {

namespace {

const char* owner_name(FieldOwner owner) {
  return owner == FieldOwner::engine ? "engine" : "pipeline";
}

const char* owner_name(FlagOwner owner) {
  return owner == FlagOwner::engine ? "engine" : "pipeline";
}

const char* kind_name(FieldKind kind) {
  switch (kind) {
    case FieldKind::real:
      return "real";
    case FieldKind::integer:
      return "integer";
    case FieldKind::structured:
      break;
  }
  return "structured";
}

py::tuple record_table() {
  py::list fields;
  for (const RecordField& f : kMeasurementRecord) {
    py::dict entry;
    entry["key"] = f.key;
    entry["column"] = f.column;
    entry["dtype"] = f.dtype;
    entry["unit"] = f.unit;
    entry["description"] = f.description;
    entry["owner"] = owner_name(f.owner);
    entry["kind"] = kind_name(f.kind);
    fields.append(entry);
  }
  return py::tuple(fields);
}

py::tuple flag_table() {
  py::list flags;
  for (const FlagSpec& f : kFlagTable) {
    py::dict entry;
    entry["name"] = f.name;
    entry["bit"] = f.bit;
    entry["owner"] = owner_name(f.owner);
    entry["description"] = f.description;
    flags.append(entry);
  }
  return py::tuple(flags);
}

}  // namespace

// Every engine field of the record under its key: the scalars through the table's
// accessors, the structured ones (the unsigned id and the arrays) converted here by name.
// A test checks that the dict's keys are exactly the table's engine keys.
py::dict measurement_to_dict(const ObjectMeasurement& r) {
  py::dict d;
  for (const RecordField& field : kMeasurementRecord) {
    if (field.owner != FieldOwner::engine) continue;
    if (field.kind == FieldKind::real)
      d[field.key] = field.real(r);
    else if (field.kind == FieldKind::integer)
      d[field.key] = field.integer(r);
  }
  d["id"] = r.id;
  d["e_covariance"] = Eigen::Matrix2d(r.e_covariance);
  d["autocorrelation_time"] = Eigen::VectorXd(r.autocorrelation_time);
  d["effective_samples"] = Eigen::VectorXd(r.effective_samples);
  d["coverage_exposures"] = Eigen::VectorXd(r.coverage_exposures);
  // In ObjectMeasurement::MapEntry order: e1, e2, re, du, dv, flux_disc, flux_bulge.
  d["map"] = std::vector<double>(r.map, r.map + ObjectMeasurement::kMapSize);
  d["chain"] = Eigen::MatrixXd(r.chain);
  return d;
}

void bind_record(py::module_& m) {
  m.attr("MEASUREMENT_RECORD") = record_table();
  m.attr("FLAG_TABLE") = flag_table();
  m.attr("FLAGS_VERSION") = kFlagsVersion;
  m.attr("PIPELINE_FLAGS_VERSION") = kPipelineFlagsVersion;
  // A default-constructed result: what a field holds when nothing was measured.
  m.attr("EMPTY_MEASUREMENT") = measurement_to_dict(ObjectMeasurement{});
}

}  // namespace lensmc::python
