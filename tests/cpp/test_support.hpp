#pragma once
// Helpers shared by the C++ tests.

#include <gtest/gtest.h>
#include <lensmc/errors.hpp>

#include <exception>
#include <string>

namespace lensmc::testing {

/// Expect `f()` to throw lensmc::InvalidArgument whose message contains `name` (any other
/// exception, or none, fails the test).
template <class F>
void expect_invalid_argument_naming(F&& f, const std::string& name) {
  try {
    f();
    ADD_FAILURE() << "no exception; expected one naming " << name;
  } catch (const lensmc::InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find(name), std::string::npos)
        << "message \"" << e.what() << "\" does not name " << name;
  } catch (const std::exception& e) {
    ADD_FAILURE() << "not an InvalidArgument: " << e.what();
  }
}

}  // namespace lensmc::testing
