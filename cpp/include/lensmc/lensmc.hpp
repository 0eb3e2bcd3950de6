#pragma once
/// @file lensmc.hpp
/// Umbrella header: include this to use the whole library.

#include "lensmc/chain_statistics.hpp"
#include "lensmc/errors.hpp"
#include "lensmc/flags.hpp"
#include "lensmc/flux_fit.hpp"
#include "lensmc/galaxy_renderer.hpp"
#include "lensmc/likelihood.hpp"
#include "lensmc/measure.hpp"
#include "lensmc/measurement_record.hpp"
#include "lensmc/optimiser.hpp"
#include "lensmc/parameters.hpp"
#include "lensmc/prior.hpp"
#include "lensmc/psf_convolver.hpp"
#include "lensmc/rng.hpp"
#include "lensmc/special_functions.hpp"
#include "lensmc/tempered_sampler.hpp"
#include "lensmc/template_bank.hpp"
#include "lensmc/version.hpp"
