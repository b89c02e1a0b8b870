#pragma once
// Room `loop`: the dark-hole loop.
#include "darkhole/loop/dark_hole_loop.hpp"
#include "darkhole/loop/maintenance.hpp"
