#pragma once
// Room `estimation`: pair-wise and perfect focal-plane field estimators, and the model calibration that fits the
// aberrations the controller's model lacks.
#include "darkhole/estimation/model_calibration.hpp"
#include "darkhole/estimation/pairwise.hpp"
