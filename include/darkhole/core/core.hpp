#pragma once
// Room `core`: array aliases, errors, grids, the matrix Fourier transform and the FFT.
#include "darkhole/core/concepts.hpp"
#include "darkhole/core/digest.hpp"
#include "darkhole/core/error.hpp"
#include "darkhole/core/fft.hpp"
#include "darkhole/core/grid.hpp"
#include "darkhole/core/mft.hpp"
#include "darkhole/core/parallel.hpp"
#include "darkhole/core/random.hpp"
#include "darkhole/core/types.hpp"
