#pragma once
// darkhole: coronagraph dark-hole wavefront control (pair-wise probing + electric field conjugation).
// Umbrella header of the rooms that need only Eigen; include "darkhole/io/io.hpp" for files.
#include "darkhole/core/core.hpp"
#include "darkhole/dm/dm.hpp"
#include "darkhole/masks/masks.hpp"
#include "darkhole/optics/optics.hpp"
