#pragma once
// Room `instrument`: what driving a real bench needs beside the loop: centring with satellite spots, command
// maps from heights to the hardware's own commands.
#include "darkhole/instrument/command_map.hpp"
#include "darkhole/instrument/satellite_spots.hpp"
