#include <doctest/doctest.h>

#include <cmath>

#include "darkhole/darkhole.hpp"

using namespace darkhole;

namespace {
// Airy pattern [2 J1(πr) / (πr)]², r in λ/D, from the standard library's Bessel function.
double airy(double r) {
    const double v = pi * r;
    return v == 0 ? 1.0 : std::pow(2 * std::cyl_bessel_j(1.0, v) / v, 2);
}
// Golden-section search for the extremum of f on [a, b].
template <class F>
double extremum(F f, double a, double b, bool maximum) {
    const double g = 0.5 * (std::sqrt(5.0) - 1);
    for (int i = 0; i < 100; ++i) {
        const double c = b - g * (b - a), d = a + g * (b - a);
        const bool left = maximum ? f(c) > f(d) : f(c) < f(d);
        (left ? b : a) = left ? d : c;
    }
    return 0.5 * (a + b);
}
}  // namespace

TEST_CASE("circular-pupil PSF: Airy dark ring, bright ring and encircled energy") {
    const PupilGrid grid(512, 8.0);
    const Image pupil = circular_aperture(grid);
    const DeformableMirror dm(grid, {.actuators_across = 3, .pitch = 0.5});
    // Radial cuts along +x at 4000 samples per λ/D around each ring, evaluated by the model itself.
    const auto cut_around = [&](double centre) {
        const FocalGrid cut(4000.0, 1, 1000, centre, 0.0);
        const OpticalModel<NoCoronagraph> model(NoCoronagraph(grid, cut), pupil, dm, 1.6e-6);
        const Image profile = model.normalized_intensity(model.flat_command());
        const Eigen::ArrayXd r = cut.x_axis().coordinates();
        return [profile, r, step = cut.pixel_size()](double at) {  // linear interpolation of the cut
            const double s = (at - r(0)) / step;
            const auto i = std::clamp<Eigen::Index>(static_cast<Eigen::Index>(s), 0, r.size() - 2);
            const double t = s - static_cast<double>(i);
            return (1 - t) * profile(0, i) + t * profile(0, i + 1);
        };
    };
    const auto near_dark = cut_around(1.22), near_bright = cut_around(1.635);
    const double dark = extremum(near_dark, 1.12, 1.32, false);
    const double bright = extremum(near_bright, 1.54, 1.73, true);
    const double dark_expected = extremum(airy, 1.1, 1.35, false);
    const double bright_expected = extremum(airy, 1.45, 1.85, true);
    MESSAGE("dark ring at ", dark, " λ/D, bright ring ", near_bright(bright), " at ", bright, " λ/D");
    CHECK(dark_expected == doctest::Approx(1.2197).epsilon(1e-4).scale(0));
    CHECK(std::abs(dark / dark_expected - 1) < 1e-3);
    CHECK(std::abs(bright / bright_expected - 1) < 1e-3);
    CHECK(std::abs(near_bright(bright) / airy(bright_expected) - 1) < 1e-3);
    CHECK(airy(bright_expected) == doctest::Approx(0.0175).epsilon(2e-3).scale(0));

    // Encircled energy inside the first dark ring: 1 − J0²(x) − J1²(x) at x = π·1.2197 ≈ 0.838.
    const double x0 = pi * dark_expected;
    const double ee_expected = 1 - std::pow(std::cyl_bessel_j(0.0, x0), 2) - std::pow(std::cyl_bessel_j(1.0, x0), 2);
    const FocalGrid core(8.0, 32);
    const Field focal = Mft(grid, core).forward(pupil.cast<Complex>());
    const double inside = (core.radius() <= dark_expected).select(focal.abs2(), 0.0).sum();
    // The aperture's energy is its area (Σ A, not Σ A²): a grey edge pixel stands for a partly covered pixel,
    // whose light beyond the sampled band the discrete field cannot hold.
    const double ee = inside / pupil.sum();
    MESSAGE("encircled energy ", ee, " (expected ", ee_expected, ")");
    CHECK(ee_expected == doctest::Approx(0.838).epsilon(1e-3).scale(0));
    CHECK(std::abs(ee / ee_expected - 1) < 1e-3);
}

TEST_CASE("off-axis PSF is normalised to 1 on the optical axis") {
    const PupilGrid grid(64, 8.0);
    const Image pupil = circular_aperture(grid);
    const DeformableMirror dm(grid, {.actuators_across = 9, .pitch = 1.0 / 8});
    const FocalGrid odd(4.0, 33);  // a pixel on the axis
    const OpticalModel<NoCoronagraph> model(NoCoronagraph(grid, odd), pupil, dm, 1.6e-6);
    const Image psf = model.off_axis_psf();
    CHECK(psf(16, 16) == doctest::Approx(1.0).epsilon(1e-12).scale(0));
    CHECK(psf.maxCoeff() == doctest::Approx(1.0).epsilon(1e-12).scale(0));
}

TEST_CASE("a sinusoidal DM surface of height h makes two satellite spots of (2πh/λ)² each at every wavelength: the phase is 4π/λ·surface") {
    // Reflection doubles the surface: phase amplitude φ₀ = 4πh/λ, and exp(iφ₀cos 2πkx) ≈ 1 + i(φ₀/2)(e^{2πikx} +
    // e^{−2πikx}) puts (φ₀/2)² = (2πh/λ)² of the peak at ±k λ/D. h is measured on the DM's own surface (the
    // actuators' sinusoid filtered by the influence functions), not taken from the command. The same surface seen
    // through `at_wavelength` at 0.75, 1.25 and 1.5 λ₀ must give (2πh/λ)² at each λ, not at λ₀: a phase that kept
    // λ₀ would be off by (λ/λ₀)², 0.56 to 2.25.
    const PupilGrid grid(128, 8.0);
    const Image pupil = circular_aperture(grid);
    const DeformableMirror dm(grid, DmGeometry{});
    const FocalGrid detector(4.0, 129);  // a pixel on the axis (64, 64); k λ₀/D lands on pixel 64 ± 4k
    const double wavelength = sphere::wavelength_m;
    const OpticalModel<NoCoronagraph> model(NoCoronagraph(grid, detector), pupil, dm, wavelength);
    const int k = 4;
    Vector command = model.flat_command();
    for (int a = 0; a < dm.actuator_count(); ++a) command(a) = 2e-9 * std::cos(2 * pi * k * dm.actuator_x(a));
    // the surface's cosine amplitude over the pupil, by least squares (cos and sin together)
    const Image surface = dm.surface(command), x = grid.x();
    const Image c = (2 * pi * k * x).cos(), s = (2 * pi * k * x).sin();
    Eigen::Matrix2d normal;
    normal << (c * c * pupil).sum(), (c * s * pupil).sum(), (c * s * pupil).sum(), (s * s * pupil).sum();
    const Eigen::Vector2d fit = normal.ldlt().solve(Eigen::Vector2d((surface * c * pupil).sum(), (surface * s * pupil).sum()));
    const double h = std::hypot(fit(0), fit(1));
    REQUIRE(h > 0.5e-9);  // the influence functions pass most of a 4-cycle sinusoid
    for (const double ratio : {1.0, 0.75, 1.25, 1.5}) {
        const OpticalModel<NoCoronagraph> seen = ratio == 1.0 ? model : model.at_wavelength(ratio * wavelength);
        const double expected = std::pow(2 * pi * h / (ratio * wavelength), 2);
        // the detector's pixels stay: k λ/D at ratio·λ₀ is 4·ratio·k pixels out
        const int offset = static_cast<int>(std::lround(4 * ratio * k));
        REQUIRE(std::abs(4 * ratio * k - offset) < 1e-12);
        REQUIRE(std::abs(std::norm(seen.detector_field(seen.flat_command())(64, 64)) - 1.0) < 1e-12);  // the peak, this λ's own
        // the spots' field is the change the command makes (the flat PSF's own wings left out)
        const Field change = seen.detector_field(command) - seen.detector_field(seen.flat_command());
        for (const int column : {64 - offset, 64 + offset}) {
            const double spot = std::norm(change(64, column));
            MESSAGE("λ/λ₀ = ", ratio, ", spot at column ", column, ": ", spot, " of the peak, (2πh/λ)² = ", expected, " (h = ", h * 1e9, " nm)");
            CHECK(std::abs(spot / expected - 1.0) < 0.03);  // measured 0.982 at each λ (the influence-filtered edge of the sinusoid)
        }
    }
}
