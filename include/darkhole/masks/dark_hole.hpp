#pragma once
// Dark-hole regions on a focal grid: squares, half dark holes, rectangles, annuli, and their combinations.

#include <string>
#include <vector>

#include "darkhole/core/grid.hpp"

namespace darkhole {

/// The side of the star a half dark hole lies on.
enum class Side { right, left, top, bottom };

/// A set of pixels of a focal grid (membership by pixel centre).
class Region {
public:
    /// The region `map` (true: in it) on `grid`; the map must have the grid's shape.
    Region(const FocalGrid& grid, BoolMap map) : grid_(grid), map_(std::move(map)) {
        detail::require_shape(map_, grid.rows(), grid.cols(), "Region map");
    }

    /// The focal grid the region is drawn on.
    [[nodiscard]] const FocalGrid& grid() const { return grid_; }
    /// The region's pixels (true: in it).
    [[nodiscard]] const BoolMap& map() const { return map_; }
    /// The number of pixels in it.
    [[nodiscard]] Eigen::Index count() const { return map_.count(); }
    /// Whether it has no pixel.
    [[nodiscard]] bool empty() const { return count() == 0; }
    /// Column-major linear indices of the member pixels, the order used for vectors over the region.
    [[nodiscard]] std::vector<Eigen::Index> indices() const {
        std::vector<Eigen::Index> out;
        out.reserve(static_cast<std::size_t>(count()));
        for (Eigen::Index i = 0; i < map_.size(); ++i)
            if (map_.data()[i]) out.push_back(i);
        return out;
    }

    /// The same pixels on `grid`, which must have this region's shape (e.g. the detector at another wavelength).
    [[nodiscard]] Region on(const FocalGrid& grid) const {
        detail::require(grid.rows() == grid_.rows() && grid.cols() == grid_.cols(), "Region::on grid",
                        "a grid of the region's shape, " + std::to_string(grid_.rows()) + " x " + std::to_string(grid_.cols()) + " pixels");
        return {grid, map_};
    }

    /// The pixels in either region (same grid).
    friend Region operator|(const Region& a, const Region& b) {
        require_same_grid(a, b);
        return {a.grid_, a.map_ || b.map_};
    }
    /// The pixels in both regions (same grid).
    friend Region operator&(const Region& a, const Region& b) {
        require_same_grid(a, b);
        return {a.grid_, a.map_ && b.map_};
    }
    /// The pixels of this region that are not in `other`.
    [[nodiscard]] Region minus(const Region& other) const {
        require_same_grid(*this, other);
        return {grid_, map_ && !other.map_};
    }

private:
    static void require_same_grid(const Region& a, const Region& b) {
        detail::require(a.grid_ == b.grid_, "Region operand", "two regions on the same focal grid");
    }
    FocalGrid grid_;
    BoolMap map_;
};

namespace detail {
template <class Inside>
Region region_where(const FocalGrid& grid, std::string_view name, Inside inside) {
    const Image x = grid.x(), y = grid.y();
    BoolMap map(grid.rows(), grid.cols());
    for (Eigen::Index c = 0; c < grid.cols(); ++c)
        for (Eigen::Index r = 0; r < grid.rows(); ++r) map(r, c) = inside(x(r, c), y(r, c));
    require(map.count() > 0, name, "a region that contains at least one pixel of the focal grid");
    return {grid, std::move(map)};
}
}  // namespace detail

/// Rectangle x ∈ [x_min, x_max], y ∈ [y_min, y_max] (λ/D).
inline Region rectangle(const FocalGrid& grid, double x_min, double x_max, double y_min, double y_max) {
    detail::require(x_min < x_max && y_min < y_max, "rectangle bounds", "x_min < x_max and y_min < y_max");
    return detail::region_where(grid, "rectangle", [&](double x, double y) {
        return x >= x_min && x <= x_max && y >= y_min && y <= y_max;
    });
}

/// Full dark hole: a square of `side` λ/D centred on the star (SPHERE: 31 λ/D).
inline Region full_dark_hole(const FocalGrid& grid, double side = 31.0) {
    detail::require(side > 0, "full_dark_hole side", "a positive side in λ/D", side);
    return rectangle(grid, -0.5 * side, 0.5 * side, -0.5 * side, 0.5 * side);
}

/// Half dark hole: `depth` × `width` λ/D whose near edge lies `inner_edge` λ/D from the star on `side`
/// (SPHERE: 13 × 31 λ/D at 2.85 λ/D, below the star as in Potier et al. 2020, where their two vertically neighbouring
/// probes leave no ill-conditioned pixels; on the left or right those probes leave a bar along the x axis).
inline Region half_dark_hole(const FocalGrid& grid, Side side = Side::bottom, double inner_edge = 2.85,
                             double depth = 13.0, double width = 31.0) {
    detail::require(inner_edge >= 0, "half_dark_hole inner_edge", "a non-negative distance", inner_edge);
    detail::require(depth > 0 && width > 0, "half_dark_hole depth/width", "positive sizes in λ/D");
    const double near = inner_edge, far = inner_edge + depth, half = 0.5 * width;
    switch (side) {
        case Side::right: return rectangle(grid, near, far, -half, half);
        case Side::left: return rectangle(grid, -far, -near, -half, half);
        case Side::top: return rectangle(grid, -half, half, near, far);
        case Side::bottom: return rectangle(grid, -half, half, -far, -near);
    }
    detail::fail("half_dark_hole side", "right, left, top or bottom");
}

/// Annulus between radii `inner` and `outer` λ/D.
inline Region annulus(const FocalGrid& grid, double inner, double outer) {
    detail::require(inner >= 0 && inner < outer, "annulus radii", "0 <= inner < outer", inner, ", ", outer);
    return detail::region_where(grid, "annulus", [&](double x, double y) {
        const double r = std::hypot(x, y);
        return r >= inner && r <= outer;
    });
}

/// Half of an annulus on `side` of the star.
inline Region half_annulus(const FocalGrid& grid, double inner, double outer, Side side = Side::right) {
    detail::require(inner >= 0 && inner < outer, "half_annulus radii", "0 <= inner < outer", inner, ", ", outer);
    return detail::region_where(grid, "half_annulus", [&](double x, double y) {
        const double r = std::hypot(x, y);
        const bool on_side = side == Side::right ? x > 0 : side == Side::left ? x < 0 : side == Side::top ? y > 0 : y < 0;
        return on_side && r >= inner && r <= outer;
    });
}

}  // namespace darkhole
