#pragma once
/// @file lensmc.hpp
/// Umbrella header: include this to use the whole library.

#include "lensmc/errors.hpp"
#include "lensmc/galaxy_renderer.hpp"
#include "lensmc/psf_convolver.hpp"
#include "lensmc/template_bank.hpp"
#include "lensmc/version.hpp"
