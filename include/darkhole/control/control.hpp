#pragma once
// Room `control`: Jacobians, regularisation policies and electric field conjugation.
#include "darkhole/control/efc.hpp"
#include "darkhole/control/jacobian.hpp"
