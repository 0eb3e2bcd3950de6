cmake_minimum_required(VERSION 3.18)

# The version is defined once, in pyproject.toml; CMake reads it from there so that the
# C++ package, the Python wheel and the exported CMake config always agree.
file(READ "${CMAKE_CURRENT_SOURCE_DIR}/pyproject.toml" _lensmc_pyproject)
string(REGEX MATCH "\nversion = \"([0-9]+\\.[0-9]+\\.[0-9]+)\"" _ "${_lensmc_pyproject}")
set(LENSMC_VERSION "${CMAKE_MATCH_1}")
if(NOT LENSMC_VERSION)
  message(FATAL_ERROR "could not read the version from pyproject.toml")
endif()

project(lensmc VERSION ${LENSMC_VERSION} LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

option(LENSMC_BUILD_TESTS "Build the C++ tests (GoogleTest) and register them with ctest" OFF)
option(LENSMC_BUILD_PYTHON "Build the pybind11 extension module (set by scikit-build-core)" OFF)
option(LENSMC_SHARED "Build lensmc as a shared library" ON)
if(SKBUILD)
  set(LENSMC_BUILD_PYTHON ON)
  # The wheel carries one self-contained extension; the shared library is for C++ users.
  set(LENSMC_SHARED OFF)
endif()

# Sanitizer builds (`make sanitize`): every target, library and tests, compiled and linked
# with these -fsanitize= values, e.g. "address,undefined" or "thread". UBSan findings abort
# (-fno-sanitize-recover) so that ctest sees them as failures. Use a separate build tree.
set(LENSMC_SANITIZE "" CACHE STRING
    "Comma-separated -fsanitize= list for every target (empty: none)")
if(LENSMC_SANITIZE)
  if(NOT CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
    message(FATAL_ERROR "LENSMC_SANITIZE needs GCC or Clang")
  endif()
  add_compile_options(-fsanitize=${LENSMC_SANITIZE} -fno-sanitize-recover=all
                      -fno-omit-frame-pointer -g)
  add_link_options(-fsanitize=${LENSMC_SANITIZE})
endif()

include(GNUInstallDirs)
include(CMakePackageConfigHelpers)

find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(NLopt REQUIRED)
# Debian ships two NLopt configs (C and C++ builds) under the same package name; either
# provides the C API the library uses.
if(TARGET NLopt::nlopt)
  set(LENSMC_NLOPT_TARGET NLopt::nlopt)
elseif(TARGET NLopt::nlopt_cxx)
  set(LENSMC_NLOPT_TARGET NLopt::nlopt_cxx)
else()
  message(FATAL_ERROR "NLopt was found but defines neither NLopt::nlopt nor NLopt::nlopt_cxx")
endif()
find_package(PkgConfig REQUIRED)
pkg_check_modules(FFTW3 REQUIRED IMPORTED_TARGET fftw3)
find_package(Threads REQUIRED)

add_subdirectory(cpp)

if(LENSMC_BUILD_PYTHON)
  add_subdirectory(python/bindings)
endif()

if(LENSMC_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests/cpp)
endif()
