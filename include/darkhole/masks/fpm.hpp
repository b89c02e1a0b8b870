#pragma once
// Focal-plane masks: the opaque disk of a Lyot coronagraph (SPHERE ALC2: 185 mas diameter).

#include <cmath>

#include "darkhole/masks/shapes.hpp"

namespace darkhole {

/// Opaque focal-plane disk of `radius_lambda_d`. The Babinet form of the Lyot coronagraph needs only the
/// disk's area, sampled at `pixels_per_lambda_d` on a small grid that just covers it.
class OpaqueDisk {
public:
    static constexpr double default_pixels_per_lambda_d = 16.0;

    explicit OpaqueDisk(double radius_lambda_d, double pixels_per_lambda_d = default_pixels_per_lambda_d)
        : radius_lambda_d_(radius_lambda_d), pixels_per_lambda_d_(pixels_per_lambda_d) {
        detail::require(std::isfinite(radius_lambda_d) && radius_lambda_d > 0, "OpaqueDisk radius_lambda_d",
                        "a positive radius in λ/D", radius_lambda_d);
        detail::require(std::isfinite(pixels_per_lambda_d) && pixels_per_lambda_d >= 1,
                        "OpaqueDisk pixels_per_lambda_d", "a sampling of at least 1 pixel per λ/D",
                        pixels_per_lambda_d);
        // the mask's area grid is (2·radius·sampling + 1)² pixels: keep it an array one can allocate
        detail::require(radius_lambda_d * pixels_per_lambda_d <= 8192, "OpaqueDisk radius_lambda_d",
                        "a radius of at most 8192 mask pixels (radius × pixels_per_lambda_d)", radius_lambda_d, " x ",
                        pixels_per_lambda_d);
    }

    [[nodiscard]] double radius_lambda_d() const { return radius_lambda_d_; }
    [[nodiscard]] double pixels_per_lambda_d() const { return pixels_per_lambda_d_; }
    /// The same physical disk at `ratio` times the wavelength: its radius in λ/D shrinks by `ratio`; the mask plane
    /// keeps its sampling in λ/D.
    [[nodiscard]] OpaqueDisk at_wavelength_ratio(double ratio) const {
        detail::require(std::isfinite(ratio) && ratio >= 0.1 && ratio <= 10, "OpaqueDisk::at_wavelength_ratio ratio",
                        "a wavelength ratio in [0.1, 10]", ratio);
        return OpaqueDisk(radius_lambda_d_ / ratio, pixels_per_lambda_d_);
    }

    /// Odd square grid centred on the axis (a pixel on the axis) that covers the disk and its grey edge.
    [[nodiscard]] FocalGrid area_grid() const {
        int half = static_cast<int>(std::ceil(radius_lambda_d_ * pixels_per_lambda_d_ + 0.5));
        return FocalGrid(pixels_per_lambda_d_, 2 * half + 1);
    }
    /// The blocked area on `grid`: 1 inside the disk, 0 outside, grey at the edge.
    [[nodiscard]] Image area(const FocalGrid& grid) const {
        return detail::sample_shape(grid.x_axis(), grid.y_axis(), [&](double x, double y) {
            return radius_lambda_d_ - std::hypot(x, y);
        });
    }
    /// The disk's area on its own `area_grid()`.
    [[nodiscard]] Image area() const { return area(area_grid()); }

private:
    double radius_lambda_d_;
    double pixels_per_lambda_d_;
};

}  // namespace darkhole
