#pragma once
// Room `control`: Jacobians (one wavelength, or stacked over a band), regularisation policies and electric field
// conjugation.
#include "darkhole/control/band_jacobian.hpp"
#include "darkhole/control/efc.hpp"
#include "darkhole/control/jacobian.hpp"
