#pragma once
// Focal-plane masks: the opaque disk of a Lyot coronagraph (SPHERE ALC2: 185 mas diameter), and the phase masks
// of the vortex and four-quadrant coronagraphs.

#include <cmath>
#include <complex>
#include <concepts>
#include <cstdlib>
#include <string>
#include <variant>

#include "darkhole/masks/shapes.hpp"

namespace darkhole {

/// Opaque focal-plane disk of `radius_lambda_d`. The Babinet form of the Lyot coronagraph needs only the
/// disk's area, sampled at `pixels_per_lambda_d` on a small grid that just covers it.
class OpaqueDisk {
public:
    /// The mask plane's default sampling, pixels per λ/D.
    static constexpr double default_pixels_per_lambda_d = 16.0;

    /// A disk of `radius_lambda_d`, its area sampled at `pixels_per_lambda_d` (both positive).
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

    /// The disk's radius, λ/D.
    [[nodiscard]] double radius_lambda_d() const { return radius_lambda_d_; }
    /// The mask plane's sampling, pixels per λ/D.
    [[nodiscard]] double pixels_per_lambda_d() const { return pixels_per_lambda_d_; }
    /// The same physical disk at `ratio` times the wavelength: its radius in λ/D shrinks by `ratio`; the mask plane
    /// keeps its sampling in λ/D.
    [[nodiscard]] OpaqueDisk at_wavelength_ratio(double ratio) const {
        detail::require_wavelength_ratio(ratio, "OpaqueDisk::at_wavelength_ratio ratio");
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

/// A focal-plane mask that changes only the phase, defined at every point of the plane (units of λ/D).
///
/// Valid expressions, for `const M m`, a position (`u`, `v`) in λ/D and a wavelength ratio `r`:
/// - `m.transmission(u, v)`: the complex transmission there (modulus 1);
/// - `m.angular_order()`: how many times the phase winds or jumps around the axis (the vortex's |charge|, 2 for
///   four quadrants), which sets how finely the sampling near the axis must follow it;
/// - `m.at_wavelength_ratio(r)`: the mask seen at r times the wavelength.
template <class M>
concept FocalPlanePhaseMask = requires(const M& m, double u, double v, double r) {
    { m.transmission(u, v) } -> std::convertible_to<Complex>;
    { m.angular_order() } -> std::convertible_to<int>;
    { m.at_wavelength_ratio(r) } -> std::convertible_to<M>;
};

/// Vortex phase mask of topological `charge` l: transmission exp(i·l·θ), θ the position angle from +x towards +y.
/// An even charge removes all the light of a uniform circular pupil from inside its image in the Lyot plane
/// (Mawet et al. 2005). Ideal and achromatic: the same charge at every wavelength.
class VortexMask {
public:
    /// The largest |charge| accepted: beyond it the mask's phase cannot be followed on any sensible grid.
    static constexpr int max_charge = 64;

    /// A vortex of topological `charge` (non-zero, |charge| ≤ 64).
    explicit VortexMask(int charge) : charge_(charge) {
        detail::require(charge != 0 && std::abs(charge) <= max_charge, "VortexMask charge",
                        "a non-zero topological charge within ±" + std::to_string(max_charge), charge);
    }
    /// The topological charge.
    [[nodiscard]] int charge() const { return charge_; }
    /// |charge|: how fast the phase winds (the multi-scale sampling follows it).
    [[nodiscard]] int angular_order() const { return std::abs(charge_); }
    /// exp(i·charge·θ) at focal-plane position (`u`, `v`), λ/D.
    [[nodiscard]] Complex transmission(double u, double v) const {
        return std::polar(1.0, static_cast<double>(charge_) * std::atan2(v, u));
    }
    /// The same mask: an ideal vortex has the same charge at every wavelength.
    [[nodiscard]] VortexMask at_wavelength_ratio(double ratio) const {
        detail::require_wavelength_ratio(ratio, "VortexMask::at_wavelength_ratio ratio");
        return *this;
    }

private:
    int charge_;
};

/// Four-quadrant phase mask (Rouan et al. 2000): a phase of π in the quadrants where x·y < 0, 0 in the others.
/// Ideal and achromatic: the π step at every wavelength.
class FourQuadrantMask {
public:
    /// How fast the phase changes around the axis (for the multi-scale sampling).
    [[nodiscard]] static int angular_order() { return 2; }
    /// −1 in the quadrants where u·v < 0, +1 elsewhere.
    [[nodiscard]] static Complex transmission(double u, double v) { return u * v < 0 ? Complex(-1.0) : Complex(1.0); }
    /// The same mask: the ideal π step at every wavelength.
    [[nodiscard]] FourQuadrantMask at_wavelength_ratio(double ratio) const {
        detail::require_wavelength_ratio(ratio, "FourQuadrantMask::at_wavelength_ratio ratio");
        return *this;
    }
};

/// Either of the library's phase masks, chosen at run time (from a configuration file, say): one coronagraph type,
/// so a program instantiates its templates once for both.
class AnyPhaseMask {
public:
    /// A vortex.
    AnyPhaseMask(VortexMask vortex) : mask_(vortex) {}  // NOLINT: implicit, as a variant's alternatives are
    /// A four-quadrant mask.
    AnyPhaseMask(FourQuadrantMask quadrants) : mask_(quadrants) {}  // NOLINT

    /// The vortex, if it is one.
    [[nodiscard]] const VortexMask* vortex() const { return std::get_if<VortexMask>(&mask_); }
    /// The mask's transmission at (`u`, `v`), λ/D.
    [[nodiscard]] Complex transmission(double u, double v) const {
        return std::visit([&](const auto& m) { return m.transmission(u, v); }, mask_);
    }
    /// The mask's angular order.
    [[nodiscard]] int angular_order() const {
        return std::visit([](const auto& m) { return m.angular_order(); }, mask_);
    }
    /// The mask seen at `ratio` times the wavelength (both ideal masks are achromatic: the same mask).
    [[nodiscard]] AnyPhaseMask at_wavelength_ratio(double ratio) const {
        return std::visit([&](const auto& m) { return AnyPhaseMask(m.at_wavelength_ratio(ratio)); }, mask_);
    }

private:
    std::variant<VortexMask, FourQuadrantMask> mask_;
};

static_assert(FocalPlanePhaseMask<VortexMask>);
static_assert(FocalPlanePhaseMask<FourQuadrantMask>);
static_assert(FocalPlanePhaseMask<AnyPhaseMask>);

}  // namespace darkhole
