// C++ exceptions become one Python family: LensMCError, and InvalidArgumentError, which is
// also a ValueError so that callers can catch bad arguments the usual way.
#include <lensmc/errors.hpp>

#include "bindings.hpp"

namespace py = pybind11;

namespace lensmc::python {

void bind_errors(py::module_& m) {
  static py::handle base =
      PyErr_NewExceptionWithDoc("lensmc._core.LensMCError",
                                "Base class of the errors raised by lensmc.", PyExc_RuntimeError,
                                nullptr);
  py::tuple bases = py::make_tuple(base, py::handle(PyExc_ValueError));
  static py::handle invalid = PyErr_NewExceptionWithDoc(
      "lensmc._core.InvalidArgumentError",
      "An argument is invalid; the message names it. Also a ValueError.", bases.ptr(), nullptr);
  m.attr("LensMCError") = base;
  m.attr("InvalidArgumentError") = invalid;
  py::register_exception_translator([](std::exception_ptr p) {
    try {
      if (p) std::rethrow_exception(p);
    } catch (const lensmc::InvalidArgument& e) {
      PyErr_SetString(invalid.ptr(), e.what());
    } catch (const lensmc::Error& e) {
      PyErr_SetString(base.ptr(), e.what());
    }
  });
}

}  // namespace lensmc::python
