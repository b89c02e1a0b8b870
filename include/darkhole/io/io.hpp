#pragma once
// Room `io` (optional; needs cfitsio and libpng, target darkhole::io): FITS files, PNG quick looks, and gnuplot figures.
#include "darkhole/io/fits.hpp"
#include "darkhole/io/plot.hpp"
#include "darkhole/io/png.hpp"
