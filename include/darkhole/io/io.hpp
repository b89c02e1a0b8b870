#pragma once
// Room `io` (optional; needs cfitsio and libpng, target darkhole::io): FITS and PNG files.
#include "darkhole/io/fits.hpp"
#include "darkhole/io/png.hpp"
