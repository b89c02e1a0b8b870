#pragma once
// darkhole: coronagraph dark-hole wavefront control (pair-wise probing + electric field conjugation).
// Umbrella header of the rooms that need only Eigen (and the header-only LBFGS++); include "darkhole/io/io.hpp" for files.
#include "darkhole/control/control.hpp"
#include "darkhole/core/core.hpp"
#include "darkhole/dm/dm.hpp"
#include "darkhole/estimation/estimation.hpp"
#include "darkhole/instrument/instrument.hpp"
#include "darkhole/loop/loop.hpp"
#include "darkhole/masks/masks.hpp"
#include "darkhole/metrics/metrics.hpp"
#include "darkhole/optics/optics.hpp"
#include "darkhole/sim/sim.hpp"
