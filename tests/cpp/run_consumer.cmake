# Install the built library into a scratch prefix, then configure, build and run a separate
# CMake project against that prefix only.
#
#   -DLENSMC_BUILD_DIR=...        the lensmc build tree to install
#   -DCONSUMER_SOURCE_DIR=...     the downstream project (uses find_package(lensmc))
#   -DWORK_DIR=...                scratch directory (prefix/ and build/ go here)
#   -DCONSUMER_EXECUTABLE=...     program to run from the build, default "consumer"
#   -DCONSUMER_ARGS="a;b"         its arguments (optional)
if(NOT DEFINED CONSUMER_EXECUTABLE)
  set(CONSUMER_EXECUTABLE consumer)
endif()
file(REMOVE_RECURSE ${WORK_DIR})
function(run)
  execute_process(COMMAND ${ARGN} RESULT_VARIABLE status)
  if(NOT status EQUAL 0)
    message(FATAL_ERROR "failed (${status}): ${ARGN}")
  endif()
endfunction()
run(${CMAKE_COMMAND} --install ${LENSMC_BUILD_DIR} --prefix ${WORK_DIR}/prefix)
run(${CMAKE_COMMAND} -S ${CONSUMER_SOURCE_DIR} -B ${WORK_DIR}/build
    -DCMAKE_PREFIX_PATH=${WORK_DIR}/prefix -DCMAKE_BUILD_TYPE=Release)
run(${CMAKE_COMMAND} --build ${WORK_DIR}/build)
run(${WORK_DIR}/build/${CONSUMER_EXECUTABLE} ${CONSUMER_ARGS})
