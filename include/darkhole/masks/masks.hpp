#pragma once
// Room `masks`: pupils, apodizers, focal-plane masks, Lyot stops and dark-hole regions.
#include "darkhole/masks/apodizer.hpp"
#include "darkhole/masks/dark_hole.hpp"
#include "darkhole/masks/fpm.hpp"
#include "darkhole/masks/lyot_stop.hpp"
#include "darkhole/masks/pupil.hpp"
#include "darkhole/masks/shapes.hpp"
