# The lensmc C++ library. Every .cpp under src/ belongs to it.
file(GLOB LENSMC_SOURCES CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp")

if(LENSMC_SHARED)
  add_library(lensmc SHARED ${LENSMC_SOURCES})
else()
  add_library(lensmc STATIC ${LENSMC_SOURCES})
  set_target_properties(lensmc PROPERTIES POSITION_INDEPENDENT_CODE ON)
endif()
add_library(lensmc::lensmc ALIAS lensmc)

target_include_directories(lensmc PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
  $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
target_compile_features(lensmc PUBLIC cxx_std_17)
# Eigen is used in the public headers (small fixed-size matrices); FFTW and NLopt stay private.
target_link_libraries(lensmc
  PUBLIC Eigen3::Eigen Threads::Threads
  PRIVATE PkgConfig::FFTW3 ${LENSMC_NLOPT_TARGET})
target_compile_options(lensmc PRIVATE
  $<$<CXX_COMPILER_ID:GNU,Clang>:-Wall -Wextra -Wpedantic -ffp-contract=off -fno-math-errno>)
# -ffp-contract=off: no silent fused multiply-adds, so results do not depend on how the
# compiler happened to contract expressions (part of the bit-reproducibility contract).
# -fno-math-errno: sqrt and friends need not set errno, which lets loops vectorise.
if(CMAKE_SYSTEM_PROCESSOR MATCHES "^(x86_64|AMD64|amd64)$")
  # The AVX2 render and gradient loops; chosen at run time only on CPUs that have AVX2.
  set_source_files_properties(${CMAKE_CURRENT_SOURCE_DIR}/src/render_kernel_avx2.cpp
                              ${CMAKE_CURRENT_SOURCE_DIR}/src/gradient_kernel_avx2.cpp
                              PROPERTIES COMPILE_OPTIONS "-mavx2")
endif()
set_target_properties(lensmc PROPERTIES
  VERSION ${PROJECT_VERSION}
  SOVERSION ${PROJECT_VERSION_MAJOR}
  EXPORT_NAME lensmc)

# Version header generated from the single source of truth.
configure_file(${CMAKE_CURRENT_SOURCE_DIR}/version.hpp.in
               ${CMAKE_CURRENT_BINARY_DIR}/include/lensmc/version.hpp @ONLY)
target_include_directories(lensmc PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_BINARY_DIR}/include>)

if(NOT SKBUILD)
  install(TARGETS lensmc EXPORT lensmcTargets
    LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR}
    ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR}
    RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR}
    INCLUDES DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
  install(DIRECTORY include/lensmc DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
  install(FILES ${CMAKE_CURRENT_BINARY_DIR}/include/lensmc/version.hpp
          DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}/lensmc)
  install(EXPORT lensmcTargets NAMESPACE lensmc::
          DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/lensmc)
  configure_package_config_file(${CMAKE_CURRENT_SOURCE_DIR}/lensmcConfig.cmake.in
    ${CMAKE_CURRENT_BINARY_DIR}/lensmcConfig.cmake
    INSTALL_DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/lensmc)
  write_basic_package_version_file(${CMAKE_CURRENT_BINARY_DIR}/lensmcConfigVersion.cmake
    VERSION ${PROJECT_VERSION} COMPATIBILITY SameMajorVersion)
  install(FILES ${CMAKE_CURRENT_BINARY_DIR}/lensmcConfig.cmake
                ${CMAKE_CURRENT_BINARY_DIR}/lensmcConfigVersion.cmake
          DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/lensmc)
endif()
