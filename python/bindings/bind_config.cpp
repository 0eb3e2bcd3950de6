// The configuration structs (Prior, OptimiserConfig, SamplerConfig, MeasureConfig), bound
// field by field from their C++ schemas (for_each_field), so that every field is exposed, with
// its docstring, and none can be forgotten. Each class also carries its schema as FIELDS, a
// tuple of (name, kind, docstring), and pickles through it.
//
// Setting a field checks the value's type and range of representation and raises
// InvalidArgumentError naming the field ("seed = -1", "burn_in = 'x'"); the constraints
// between fields are left to validate(), as they cannot hold while fields are set one by one.
#include <lensmc/errors.hpp>
#include <lensmc/measure.hpp>
#include <lensmc/optimiser.hpp>
#include <lensmc/prior.hpp>
#include <lensmc/tempered_sampler.hpp>
#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include <string>
#include <type_traits>
#include <utility>

#include "bindings.hpp"

namespace py = pybind11;

namespace lensmc::python {

namespace {

/// A visitor that does nothing: used to detect the structs that have a schema.
struct IgnoreFields {
  template <class... A>
  void operator()(A&&...) const {}
};

template <class T, class = void>
struct has_schema : std::false_type {};
template <class T>
struct has_schema<T, std::void_t<decltype(T::for_each_field(IgnoreFields{}))>>
    : std::true_type {};

template <class F>
inline constexpr bool is_eigen = std::is_base_of_v<Eigen::EigenBase<F>, F>;

/// The Python class of a bound C++ type (an enum or a config).
template <class F>
py::object type_of() {
  return py::reinterpret_borrow<py::object>(py::type::handle_of(py::cast(F{})));
}

/// The kind of a field in FIELDS: a Python type name, "vector", "matrix", or the class name
/// of an enum or of a nested config.
template <class F>
std::string kind_of() {
  if constexpr (std::is_same_v<F, bool>) return "bool";
  else if constexpr (std::is_integral_v<F>) return "int";
  else if constexpr (std::is_floating_point_v<F>) return "float";
  else if constexpr (std::is_same_v<F, Eigen::VectorXd>) return "vector";
  else if constexpr (std::is_same_v<F, Eigen::MatrixXd>) return "matrix";
  else return py::str(type_of<F>().attr("__name__"));
}

[[noreturn]] void reject(const std::string& field, const std::string& what, py::handle value) {
  throw InvalidArgument(field + ": " + what + " (got " +
                        std::string(py::str(py::repr(value))) + ")");
}

bool is_bool(py::handle value) {
  return PyBool_Check(value.ptr()) ||
         py::isinstance(value, py::module_::import("numpy").attr("bool_"));
}

Eigen::MatrixXd load_array(py::handle value, const std::string& field, int ndim) {
  py::array_t<double, py::array::c_style | py::array::forcecast> a;
  try {
    a = py::module_::import("numpy").attr("asarray")(value, "float64");
  } catch (const py::error_already_set&) {
    reject(field, "must be an array of numbers", value);
  }
  if (a.size() == 0) return Eigen::MatrixXd();
  if (a.ndim() != ndim)
    reject(field, ndim == 1 ? "must be a 1-d array" : "must be a 2-d array", value);
  const Eigen::Index rows = a.shape(0), cols = ndim == 1 ? 1 : a.shape(1);
  Eigen::MatrixXd m(rows, cols);
  for (Eigen::Index i = 0; i < rows; ++i)
    for (Eigen::Index j = 0; j < cols; ++j) m(i, j) = a.data()[i * cols + j];
  return m;
}

/// The C++ value of `value` for a field of type F named `field`, or InvalidArgument.
template <class F>
F load(py::handle value, const std::string& field) {
  if constexpr (std::is_same_v<F, bool>) {
    if (!is_bool(value)) reject(field, "must be True or False", value);
    return value.cast<bool>();
  } else if constexpr (std::is_integral_v<F>) {
    if (is_bool(value) || !PyIndex_Check(value.ptr())) reject(field, "must be an integer", value);
    // PyIndex_Check is true of every numpy array, but only 0-d integer ones convert.
    PyObject* index = PyNumber_Index(value.ptr());
    if (index == nullptr) {
      PyErr_Clear();
      reject(field, "must be an integer", value);
    }
    py::int_ i = py::reinterpret_steal<py::int_>(index);
    try {
      return i.cast<F>();
    } catch (const py::cast_error&) {
      reject(field, std::is_unsigned_v<F> ? "must be a non-negative integer that fits in " +
                                                std::to_string(8 * sizeof(F)) + " bits"
                                          : "integer out of range",
             value);
    }
  } else if constexpr (std::is_floating_point_v<F>) {
    if (is_bool(value) || PyUnicode_Check(value.ptr()) ||
        !(PyFloat_Check(value.ptr()) || PyIndex_Check(value.ptr()) ||
          PyObject_HasAttrString(value.ptr(), "__float__")))
      reject(field, "must be a number", value);
    // __float__ exists on arrays of any size, but only converts those of one element.
    const double real = PyFloat_AsDouble(value.ptr());
    if (real == -1.0 && PyErr_Occurred()) {
      PyErr_Clear();
      reject(field, "must be a number", value);
    }
    return static_cast<F>(real);
  } else if constexpr (std::is_same_v<F, Eigen::VectorXd>) {
    const Eigen::MatrixXd column = load_array(value, field, 1);
    return Eigen::Map<const Eigen::VectorXd>(column.data(), column.size());
  } else if constexpr (std::is_same_v<F, Eigen::MatrixXd>) {
    return load_array(value, field, 2);
  } else if constexpr (std::is_enum_v<F>) {
    const py::object type = type_of<F>();
    if (PyUnicode_Check(value.ptr())) {
      const py::dict members = type.attr("__members__");
      if (!members.contains(value)) {
        std::string names;
        for (auto item : members)
          names += (names.empty() ? "" : ", ") + py::str(item.first).cast<std::string>();
        reject(field, "must be one of " + names, value);
      }
      return members[value].template cast<F>();
    }
    if (!py::isinstance(value, type)) reject(field, "must be a " + kind_of<F>(), value);
    return value.cast<F>();
  } else {
    if (!py::isinstance(value, type_of<F>())) reject(field, "must be a " + kind_of<F>(), value);
    return value.cast<F>();
  }
}

/// The getter of a field: nested configs by reference (so that config.sampler.burn_in = 5
/// changes config), arrays as read-only copies (an in-place edit would otherwise be lost
/// silently), everything else by value.
template <class T, class F>
py::cpp_function getter(F T::*member) {
  if constexpr (has_schema<F>::value) {
    return py::cpp_function([member](T& self) -> F& { return self.*member; },
                            py::return_value_policy::reference_internal);
  } else if constexpr (is_eigen<F>) {
    return py::cpp_function([member](const T& self) {
      py::array a = py::cast(F(self.*member));
      a.attr("setflags")(py::arg("write") = false);
      return a;
    });
  } else {
    return py::cpp_function([member](const T& self) { return self.*member; });
  }
}

/// Every field of T from its schema, FIELDS, validate() and pickling.
template <class T>
void bind_fields(py::class_<T>& cls) {
  py::list fields;
  T::for_each_field([&](const char* name, auto member, const char* doc) {
    using F = std::remove_reference_t<decltype(std::declval<T&>().*member)>;
    const std::string field = name;
    cls.def_property(
        name, getter<T, F>(member),
        [member, field](T& self, py::handle value) { self.*member = load<F>(value, field); },
        doc);
    fields.append(py::make_tuple(name, kind_of<F>(), doc));
  });
  cls.attr("FIELDS") = py::tuple(fields);
  cls.def(py::init<>());
  cls.def("validate", &T::validate,
          "Raise InvalidArgumentError naming the first field that is out of range.");
  cls.def(py::pickle(
      [](py::object self) {
        py::dict state;
        for (py::handle f : self.attr("FIELDS")) {
          const py::str name = f.cast<py::tuple>()[0];
          state[name] = self.attr(name);
        }
        return state;
      },
      [](const py::dict& state) {
        T value;
        py::object view = py::cast(&value, py::return_value_policy::reference);
        for (auto item : state) view.attr(item.first) = item.second;
        return value;
      }));
}

}  // namespace

void bind_config(py::module_& m) {
  py::enum_<SamplerKind>(m, "SamplerKind", "The MCMC algorithm of a SamplerConfig.")
      .value("tempered_metropolis", SamplerKind::tempered_metropolis)
      .value("affine_ensemble", SamplerKind::affine_ensemble)
      .value("parallel_tempering", SamplerKind::parallel_tempering)
      .value("laplace_importance", SamplerKind::laplace_importance);
  py::enum_<GradientAlgorithm>(m, "GradientAlgorithm",
                               "The gradient algorithm of an OptimiserConfig (none: "
                               "derivative-free).")
      .value("none", GradientAlgorithm::none)
      .value("lbfgs", GradientAlgorithm::lbfgs)
      .value("tnewton", GradientAlgorithm::tnewton)
      .value("slsqp", GradientAlgorithm::slsqp);

  // Nested configs first: MeasureConfig's getters return them.
  py::class_<Prior> prior(m, "Prior", "Bounds of the flat prior; the paper's defaults.");
  bind_fields(prior);
  py::class_<OptimiserConfig> optimiser(m, "OptimiserConfig",
                                        "Settings of the two-stage pre-optimisation.");
  bind_fields(optimiser);
  py::class_<SamplerConfig> sampler(m, "SamplerConfig",
                                    "Settings of the MCMC sampler; the paper's defaults.");
  bind_fields(sampler);
  py::class_<MeasureConfig> measure(
      m, "MeasureConfig", "Everything that controls a measurement; defaults from the paper.");
  bind_fields(measure);
}

}  // namespace lensmc::python
