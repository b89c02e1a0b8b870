#pragma once
// Room `dm`: deformable mirrors.
#include "darkhole/dm/deformable_mirror.hpp"
