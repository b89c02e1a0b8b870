#pragma once
// Telescope pupils: the VLT Unit Telescope with its central obstruction and four offset spiders.

#include <array>
#include <cmath>

#include "darkhole/masks/shapes.hpp"

namespace darkhole {

/// VLT UT pupil geometry in metres (ESO VLT-SPE-AES-11310-0006, as used for SPHERE).
struct VltGeometry {
    /// Primary mirror diameter, m.
    double diameter_m = 8.0;
    /// Central obstruction's diameter, m.
    double obstruction_diameter_m = 1.116;
    /// Spider width, m.
    double spider_width_m = 0.040;
    /// Distance of each spider's line from the pupil centre.
    double spider_offset_m = 0.4045;
    /// Radius of the spiders' outer ends.
    double spider_outer_radius_m = 4.2197;
    /// Angle between the two spiders of a pair (attached at the same point of the obstruction).
    double angle_between_spiders_deg = 101.0;
};

namespace detail {

/// End points, in units of D, of the four VLT spiders for a geometry; width scaled by D too.
struct SpiderSegment {
    double ax, ay, bx, by;
};
inline std::array<SpiderSegment, 4> vlt_spiders(const VltGeometry& g) {
    const double d = g.diameter_m;
    // Each pair leaves one point on the diagonal; the inner radius puts both lines at spider_offset from the
    // centre while they open by angle_between_spiders.
    const double half_opening = 0.5 * (g.angle_between_spiders_deg - 90.0) * pi / 180.0;
    const double inner = g.spider_offset_m / std::cos(pi / 4 - half_opening) / d;
    const double outer = g.spider_outer_radius_m / d;
    const double s = inner * std::sqrt(0.5);
    return {{{-s, -s, -outer, 0.0}, {-s, -s, 0.0, -outer}, {s, s, outer, 0.0}, {s, s, 0.0, outer}}};
}

inline void require_vlt_geometry(const VltGeometry& g) {
    require(std::isfinite(g.diameter_m) && g.diameter_m > 0, "VltGeometry diameter_m", "a positive diameter",
            g.diameter_m);
    require(g.obstruction_diameter_m >= 0 && g.obstruction_diameter_m < g.diameter_m,
            "VltGeometry obstruction_diameter_m", "a diameter in [0, diameter_m)", g.obstruction_diameter_m);
    require(g.spider_width_m >= 0 && g.spider_width_m < g.diameter_m, "VltGeometry spider_width_m",
            "a width in [0, diameter_m)", g.spider_width_m);
    require(g.spider_offset_m >= 0 && g.spider_offset_m < 0.5 * g.diameter_m, "VltGeometry spider_offset_m",
            "an offset in [0, diameter_m / 2)", g.spider_offset_m);
    require(g.angle_between_spiders_deg > 0 && g.angle_between_spiders_deg < 180,
            "VltGeometry angle_between_spiders_deg", "an angle in (0, 180) degrees", g.angle_between_spiders_deg);
}

/// Multiplies `map` by the transmission of the four VLT spiders of `width` (units of D).
inline void apply_vlt_spiders(Image& map, const PupilGrid& grid, const VltGeometry& g, double width) {
    if (width <= 0) return;
    for (const auto& s : vlt_spiders(g)) map *= spider(grid, s.ax, s.ay, s.bx, s.by, width);
}

}  // namespace detail

/// The VLT pupil on `grid` (the grid's diameter is the VLT's D): obstructed disk with four offset spiders.
inline Image vlt_pupil(const PupilGrid& grid, const VltGeometry& geometry = {}) {
    detail::require_vlt_geometry(geometry);
    const double d = geometry.diameter_m;
    Image pupil = geometry.obstruction_diameter_m > 0
                      ? annular_aperture(grid, 1.0, geometry.obstruction_diameter_m / d)
                      : circular_aperture(grid, 1.0);
    detail::apply_vlt_spiders(pupil, grid, geometry, geometry.spider_width_m / d);
    return pupil;
}

}  // namespace darkhole
