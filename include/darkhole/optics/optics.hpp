#pragma once
// Room `optics`: coronagraph propagator policies, aberration screens and the optical model.
#include "darkhole/optics/aberrations.hpp"
#include "darkhole/optics/concepts.hpp"
#include "darkhole/optics/coronagraph.hpp"
#include "darkhole/optics/optical_model.hpp"
#include "darkhole/optics/sphere.hpp"
