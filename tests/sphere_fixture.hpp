#pragma once
// A reduced SPHERE bench for tests: the paper's optics at a coarser pupil sampling and a smaller detector.

#include "darkhole/darkhole.hpp"

namespace darkhole::test {

inline sphere::Bench small_sphere(sphere::Source source = sphere::Source::internal, int pupil_pixels = 96,
                                  int detector_pixels = 64) {
    return sphere::bench({.source = source, .pupil_pixels = pupil_pixels, .detector_pixels = detector_pixels});
}

/// A half dark hole that fits the small detector: 2.85 to 8.85 λ/D, ±6 λ/D.
inline Region small_half_dark_hole(const FocalGrid& grid) { return half_dark_hole(grid, Side::right, 2.85, 6.0, 12.0); }

}  // namespace darkhole::test
