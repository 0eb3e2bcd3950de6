# Standalone example project: builds against an *installed* lensmc.
#
#   cmake -S examples -B build-examples -DCMAKE_PREFIX_PATH=/path/to/lensmc/prefix
#   cmake --build build-examples
#   ./build-examples/measure_one_galaxy
cmake_minimum_required(VERSION 3.18)
project(lensmc_examples LANGUAGES CXX)

if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

# Brings in lensmc::lensmc with its include directories, C++17 requirement and dependencies.
find_package(lensmc 0.1 REQUIRED)

add_executable(measure_one_galaxy measure_one_galaxy.cpp)
target_link_libraries(measure_one_galaxy PRIVATE lensmc::lensmc)
