#pragma once
// Analytic shapes with grey (anti-aliased) edges: transmission ramps linearly across one pixel of the edge.

#include <algorithm>
#include <cmath>

#include "darkhole/core/grid.hpp"

namespace darkhole {

namespace detail {

/// Transmission of a pixel whose centre lies `inside_distance` (in pixels) inside an edge; negative = outside.
inline double grey_edge(double inside_distance) { return std::clamp(0.5 + inside_distance, 0.0, 1.0); }

/// Distance from point p to the segment a–b.
inline double distance_to_segment(double px, double py, double ax, double ay, double bx, double by) {
    const double dx = bx - ax, dy = by - ay;
    const double length2 = dx * dx + dy * dy;
    double t = length2 > 0 ? ((px - ax) * dx + (py - ay) * dy) / length2 : 0.0;
    t = std::clamp(t, 0.0, 1.0);
    return std::hypot(px - (ax + t * dx), py - (ay + t * dy));
}

/// Samples `inside(x, y)`, a signed distance in the grid's units, into a grey-edged transmission map.
template <class SignedDistance>
Image sample_shape(const Axis& x_axis, const Axis& y_axis, SignedDistance inside) {
    Image map(y_axis.size, x_axis.size);
    const double pixel = x_axis.step;
    for (Eigen::Index c = 0; c < x_axis.size; ++c)
        for (Eigen::Index r = 0; r < y_axis.size; ++r)
            map(r, c) = grey_edge(inside(x_axis.coordinate(c), y_axis.coordinate(r)) / pixel);
    return map;
}

inline void require_fits_grid(const PupilGrid& grid, double diameter, std::string_view argument) {
    require(std::isfinite(diameter) && diameter > 0, argument, "a positive diameter in units of D", diameter);
    const double grid_extent = grid.size() * grid.pixel_size();
    require(diameter <= grid_extent * (1.0 + 1e-12), argument, "a diameter that fits in the pupil array", diameter,
            " (the array is ", grid_extent, " D wide)");
}

}  // namespace detail

/// Clear circular aperture of `diameter` (units of D) centred at (`center_x`, `center_y`).
inline Image circular_aperture(const PupilGrid& grid, double diameter = 1.0, double center_x = 0.0,
                               double center_y = 0.0) {
    detail::require_fits_grid(grid, diameter, "circular_aperture diameter");
    detail::require(std::isfinite(center_x) && std::isfinite(center_y), "circular_aperture center",
                    "finite coordinates");
    const double radius = 0.5 * diameter;
    return detail::sample_shape(grid.axis(), grid.axis(), [&](double x, double y) {
        return radius - std::hypot(x - center_x, y - center_y);
    });
}

/// Annular aperture: clear between `inner_diameter` and `outer_diameter` (units of D).
inline Image annular_aperture(const PupilGrid& grid, double outer_diameter, double inner_diameter) {
    detail::require_fits_grid(grid, outer_diameter, "annular_aperture outer_diameter");
    detail::require(std::isfinite(inner_diameter) && inner_diameter >= 0 && inner_diameter < outer_diameter,
                    "annular_aperture inner_diameter", "a diameter in [0, outer_diameter)", inner_diameter);
    const double r_out = 0.5 * outer_diameter, r_in = 0.5 * inner_diameter;
    return detail::sample_shape(grid.axis(), grid.axis(), [&](double x, double y) {
        const double r = std::hypot(x, y);
        return std::min(r_out - r, r - r_in);
    });
}

/// Transmission of an opaque straight spider of `width` from (ax, ay) to (bx, by), units of D.
inline Image spider(const PupilGrid& grid, double ax, double ay, double bx, double by, double width) {
    detail::require(std::isfinite(width) && width > 0, "spider width", "a positive width in units of D", width);
    const auto near = [](double v) { return std::abs(v) <= 1e3; };  // also rejects NaN
    detail::require(near(ax) && near(ay) && near(bx) && near(by), "spider end points", "coordinates within ±1000 D");
    return detail::sample_shape(grid.axis(), grid.axis(), [&](double x, double y) {
        return detail::distance_to_segment(x, y, ax, ay, bx, by) - 0.5 * width;
    });
}

/// Transmission of an opaque disk of `diameter` (units of D) centred at (cx, cy): 1 − circular aperture, but
/// allowed to extend beyond the array.
inline Image opaque_patch(const PupilGrid& grid, double diameter, double center_x, double center_y) {
    detail::require(std::isfinite(diameter) && diameter > 0, "opaque_patch diameter", "a positive diameter",
                    diameter);
    detail::require(std::isfinite(center_x) && std::isfinite(center_y), "opaque_patch center", "finite coordinates");
    return detail::sample_shape(grid.axis(), grid.axis(), [&](double x, double y) {
        return std::hypot(x - center_x, y - center_y) - 0.5 * diameter;
    });
}

/// Checks a user transmission map against a grid: right shape, finite, within [0, 1].
inline Image transmission_map(const Image& map, const PupilGrid& grid, std::string_view name = "transmission map") {
    detail::require_shape(map, grid.size(), grid.size(), name);
    detail::require_finite(map, name);
    detail::require(map.minCoeff() >= 0.0 && map.maxCoeff() <= 1.0, name, "transmissions within [0, 1]",
                    map.minCoeff(), " .. ", map.maxCoeff());
    return map;
}

}  // namespace darkhole
