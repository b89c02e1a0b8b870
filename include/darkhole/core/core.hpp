#pragma once
// Room `core`: array aliases, errors, grids and the matrix Fourier transform.
#include "darkhole/core/concepts.hpp"
#include "darkhole/core/error.hpp"
#include "darkhole/core/grid.hpp"
#include "darkhole/core/mft.hpp"
#include "darkhole/core/parallel.hpp"
#include "darkhole/core/types.hpp"
