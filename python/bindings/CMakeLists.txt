# The private extension module lensmc._core: pybind11 glue only, one bind_X per class.
find_package(Python 3.9 REQUIRED COMPONENTS Interpreter Development.Module)
find_package(pybind11 CONFIG REQUIRED)

pybind11_add_module(_core MODULE
  module.cpp
  bind_errors.cpp
  bind_parameters.cpp
  bind_config.cpp
  bind_template_bank.cpp
  bind_psf_convolver.cpp
  bind_galaxy_renderer.cpp
  bind_likelihood.cpp
  bind_measure.cpp
  bind_record.cpp)
target_link_libraries(_core PRIVATE lensmc::lensmc)
install(TARGETS _core LIBRARY DESTINATION lensmc)
