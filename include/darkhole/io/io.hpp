#pragma once
// Room `io` (optional; needs cfitsio and libpng, target darkhole::io): FITS files, loop checkpoints, command maps
// and the file-exchange instrument, PNG quick looks, and gnuplot figures.
#include "darkhole/io/checkpoint.hpp"
#include "darkhole/io/command_map_file.hpp"
#include "darkhole/io/file_exchange.hpp"
#include "darkhole/io/fits.hpp"
#include "darkhole/io/plot.hpp"
#include "darkhole/io/png.hpp"
