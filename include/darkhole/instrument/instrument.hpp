#pragma once
// Room `instrument`: what driving a real bench needs beside the loop: centring with satellite spots, calibration
// frames (background, flat, bad pixels, off-axis normalisation), command maps from heights to the hardware's
// own commands; an instrument given as functions (a binding's, a plug-in's).
#include "darkhole/instrument/calibration.hpp"
#include "darkhole/instrument/command_map.hpp"
#include "darkhole/instrument/function_instrument.hpp"
#include "darkhole/instrument/satellite_spots.hpp"
