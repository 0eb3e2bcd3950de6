# One-call timing of the flux-marginalised bulge+disc likelihood, built against an
# *installed* lensmc (never part of the main build or ctest). measure_speed.py builds the
# library from the current sources, installs it into build/bench-measure/prefix and points
# CMAKE_PREFIX_PATH there.
cmake_minimum_required(VERSION 3.18)
project(lensmc_likelihood_timing LANGUAGES CXX)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()
find_package(lensmc REQUIRED)
add_executable(likelihood_timing likelihood_timing.cpp)
target_link_libraries(likelihood_timing PRIVATE lensmc::lensmc)
# Value against value + gradient of the likelihood, 64-128 px, 1 and 4 exposures, masked
# and not (self-contained: simulates its own stamps).
add_executable(gradient_timing gradient_timing.cpp)
target_link_libraries(gradient_timing PRIVATE lensmc::lensmc)
