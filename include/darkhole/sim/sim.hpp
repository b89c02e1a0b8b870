#pragma once
// Room `sim`: simulated instruments.
#include "darkhole/sim/simulated_instrument.hpp"
