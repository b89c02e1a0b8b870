#pragma once
// Room `metrics`: normalised intensity, contrast curves, and pupil maps compared in a band of frequencies.
#include "darkhole/metrics/contrast.hpp"
#include "darkhole/metrics/maps.hpp"
