#pragma once
// Lyot stops: an undersized pupil with enlarged obstruction and spiders, and patches over dead actuators.

#include <vector>

#include "darkhole/masks/pupil.hpp"

namespace darkhole {

/// A round opaque patch of the Lyot stop (units of D), e.g. over the shadow of a dead actuator.
struct LyotPatch {
    /// x of the patch's centre, units of D.
    double center_x = 0.0;
    /// y of the patch's centre, units of D.
    double center_y = 0.0;
    /// Diameter, units of D.
    double diameter = 0.05;
};

/// Geometry of a binary Lyot stop, every length a fraction of the pupil diameter D. SPHERE's stop for
/// APO1-ALC2 undersizes the outer edge to 96 % and widens the obstruction and spiders to 20 % and 2.5 % of D
/// (Potier et al. 2020, Sect. 2.1); its six patches are ≈ 5 % of the pupil radius.
struct LyotStopGeometry {
    /// Outer edge, fraction of D.
    double outer_diameter = 0.96;
    /// Central obstruction, fraction of D.
    double obstruction_diameter = 0.20;
    /// Spider width; 0 for no spiders. The spiders follow the lines of `spider_layout`.
    double spider_width = 0.025;
    /// The lines the spiders follow (the VLT's).
    VltGeometry spider_layout = {};
    /// Opaque patches (over the shadows of dead actuators).
    std::vector<LyotPatch> patches = {};
};

/// The Lyot stop transmission on `grid` (1 clear, 0 opaque, grey edges).
inline Image lyot_stop(const PupilGrid& grid, const LyotStopGeometry& g) {
    detail::require(std::isfinite(g.outer_diameter) && g.outer_diameter > 0 && g.outer_diameter <= 1.5,
                    "LyotStopGeometry outer_diameter", "a fraction of D in (0, 1.5]", g.outer_diameter);
    detail::require(std::isfinite(g.obstruction_diameter) && g.obstruction_diameter >= 0 &&
                        g.obstruction_diameter < g.outer_diameter,
                    "LyotStopGeometry obstruction_diameter", "a fraction of D in [0, outer_diameter)",
                    g.obstruction_diameter);
    detail::require(std::isfinite(g.spider_width) && g.spider_width >= 0 && g.spider_width < g.outer_diameter,
                    "LyotStopGeometry spider_width", "a fraction of D in [0, outer_diameter)", g.spider_width);
    detail::require_vlt_geometry(g.spider_layout);
    Image stop = g.obstruction_diameter > 0 ? annular_aperture(grid, g.outer_diameter, g.obstruction_diameter)
                                            : circular_aperture(grid, g.outer_diameter);
    detail::apply_vlt_spiders(stop, grid, g.spider_layout, g.spider_width);
    for (std::size_t i = 0; i < g.patches.size(); ++i) {
        const auto& p = g.patches[i];
        detail::require(std::isfinite(p.center_x) && std::isfinite(p.center_y), "LyotStopGeometry patches",
                        "finite patch centres");
        stop *= opaque_patch(grid, p.diameter, p.center_x, p.center_y);
    }
    return stop;
}

}  // namespace darkhole
