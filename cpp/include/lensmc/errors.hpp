#pragma once
/// @file errors.hpp
/// The exception family thrown by the library.
///
/// Bad arguments to the API throw InvalidArgument (with a message naming the argument);
/// anything else that goes wrong inside the library throws Error. Per-object measurement
/// failures are never exceptions: they are bit flags in the result.

#include <stdexcept>
#include <string>

namespace lensmc {

/// Base class of every exception the library throws.
class Error : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

/// An argument to the API is invalid; the message names the argument and says why.
class InvalidArgument : public Error {
 public:
  using Error::Error;
};

namespace detail {
/// Throw InvalidArgument("<name>: <why>") unless `condition` holds.
inline void require(bool condition, const char* name, const std::string& why) {
  if (!condition) throw InvalidArgument(std::string(name) + ": " + why);
}
/// The same for a literal reason: builds no std::string unless it throws, so the checks in
/// the render and likelihood hot paths allocate nothing.
inline void require(bool condition, const char* name, const char* why) {
  if (!condition) throw InvalidArgument(std::string(name) + ": " + why);
}
}  // namespace detail

}  // namespace lensmc
