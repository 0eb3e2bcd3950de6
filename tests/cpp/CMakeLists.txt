# C++ tests: one GoogleTest executable per test_*.cpp, plus the downstream-consumer check.
find_package(GTest REQUIRED)
include(GoogleTest)

file(GLOB LENSMC_TEST_SOURCES CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/test_*.cpp")
foreach(source ${LENSMC_TEST_SOURCES})
  get_filename_component(name ${source} NAME_WE)
  add_executable(${name} ${source})
  target_link_libraries(${name} PRIVATE lensmc::lensmc GTest::gtest GTest::gtest_main)
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60)
endforeach()

# A separate CMake project that finds the *installed* package with find_package(lensmc),
# links lensmc::lensmc and renders a galaxy: proves the exported config works.
add_test(NAME find_package_consumer
  COMMAND ${CMAKE_COMMAND}
    -DLENSMC_BUILD_DIR=${PROJECT_BINARY_DIR}
    -DCONSUMER_SOURCE_DIR=${CMAKE_CURRENT_SOURCE_DIR}/consumer
    -DWORK_DIR=${CMAKE_CURRENT_BINARY_DIR}/consumer_check
    -P ${CMAKE_CURRENT_SOURCE_DIR}/run_consumer.cmake)

# The embedding example (examples/, a standalone project) built against the installed
# package and run: measures one simulated galaxy through the public C++ API only.
add_test(NAME example_measure_one_galaxy
  COMMAND ${CMAKE_COMMAND}
    -DLENSMC_BUILD_DIR=${PROJECT_BINARY_DIR}
    -DCONSUMER_SOURCE_DIR=${PROJECT_SOURCE_DIR}/examples
    -DWORK_DIR=${CMAKE_CURRENT_BINARY_DIR}/example_check
    -DCONSUMER_EXECUTABLE=measure_one_galaxy
    -P ${CMAKE_CURRENT_SOURCE_DIR}/run_consumer.cmake)
