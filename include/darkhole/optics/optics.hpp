#pragma once
// Room `optics`: coronagraph propagator policies (Lyot/APLC, vortex, four-quadrant), Fresnel propagation between planes, aberration screens, the optical model at one wavelength and over a
// band, detectors placed against it, and the registration of its focal grid on a detector.
#include "darkhole/optics/aberrations.hpp"
#include "darkhole/optics/band.hpp"
#include "darkhole/optics/concepts.hpp"
#include "darkhole/optics/coronagraph.hpp"
#include "darkhole/optics/fresnel.hpp"
#include "darkhole/optics/optical_model.hpp"
#include "darkhole/optics/phase_mask_coronagraph.hpp"
#include "darkhole/optics/polychromatic_model.hpp"
#include "darkhole/optics/placed_detector.hpp"
#include "darkhole/optics/registration.hpp"
#include "darkhole/optics/sphere.hpp"
