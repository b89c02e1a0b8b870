#pragma once
// Room `metrics`: normalised intensity and contrast curves.
#include "darkhole/metrics/contrast.hpp"
