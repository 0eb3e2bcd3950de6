# Speed benchmarks, built against an *installed* lensmc (never part of the main build or
# ctest): render_speed.py installs the library into build/bench-prefix and points
# CMAKE_PREFIX_PATH there.
cmake_minimum_required(VERSION 3.18)
project(lensmc_benchmarks LANGUAGES CXX)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()
find_package(lensmc REQUIRED)
add_executable(render_benchmark render_benchmark.cpp)
target_link_libraries(render_benchmark PRIVATE lensmc::lensmc)
