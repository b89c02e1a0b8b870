#pragma once
// Room `control`: Jacobians (one wavelength, or stacked over a band), regularisation policies, electric field
// conjugation, and EFC from the model's adjoint without a stored Jacobian.
#include "darkhole/control/adjoint_efc.hpp"
#include "darkhole/control/band_jacobian.hpp"
#include "darkhole/control/efc.hpp"
#include "darkhole/control/jacobian.hpp"
