#pragma once
// Room `estimation`: pair-wise and perfect focal-plane field estimators.
#include "darkhole/estimation/pairwise.hpp"
