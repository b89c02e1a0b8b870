#pragma once
// Room `estimation`: pair-wise (one wavelength, or per sub-band) and perfect focal-plane field estimators, the
// extended Kalman filter that maintains a dark hole (one wavelength, or a filter per sub-band), and the model
// calibration that fits the aberrations the controller's model lacks.
#include "darkhole/estimation/band_ekf.hpp"
#include "darkhole/estimation/band_pairwise.hpp"
#include "darkhole/estimation/ekf.hpp"
#include "darkhole/estimation/model_calibration.hpp"
#include "darkhole/estimation/pairwise.hpp"
