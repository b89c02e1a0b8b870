#pragma once
// Room `sim`: simulated instruments and AO residuals.
#include "darkhole/sim/drift.hpp"
#include "darkhole/sim/simulated_instrument.hpp"
#include "darkhole/sim/broadband_instrument.hpp"
#include "darkhole/sim/ao_residuals.hpp"
