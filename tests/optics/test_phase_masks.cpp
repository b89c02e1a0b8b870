#include <doctest/doctest.h>

#include <cmath>

#include "darkhole/control/jacobian.hpp"
#include "darkhole/masks/dark_hole.hpp"
#include "darkhole/optics/phase_mask_coronagraph.hpp"
#include "jacobian_check.hpp"
#include "test_support.hpp"

using namespace darkhole;

namespace {

/// The Lyot-plane field of a uniform disk of radius R through an ideal vortex of even charge l (Mawet et al. 2005),
/// from the Weber–Schafheitlin integral R·∫J₁(2πRρ)·J_l(2πrρ)dρ: zero inside the disk, outside
/// i^l·e^(ilθ)·(R/r)²·(l/2)·₂F₁(l/2 + 1, 1 − l/2; 2; (R/r)²), a finite polynomial for even l.
Complex vortex_lyot_field(int charge, double radius, double x, double y) {
    const double r = std::hypot(x, y);
    if (r < radius) return 0.0;
    const double q = (radius / r) * (radius / r), a = charge / 2.0 + 1, b = 1 - charge / 2.0;
    double term = 1, sum = 1;
    for (int k = 0; k < charge; ++k) {
        term *= (a + k) * (b + k) / ((2.0 + k) * (k + 1.0)) * q;
        sum += term;
    }
    return std::pow(Complex(0, 1), charge) * std::polar(1.0, charge * std::atan2(y, x)) * q * (charge / 2.0) * sum;
}

/// The Lyot-plane field of a uniform disk of radius R through a four-quadrant mask sign(u)·sign(v) at a point with
/// |x| > R and |y| > R: −H_y H_x of the disk, H the Hilbert transform (multiplier −i·sign). H_x of a chord of half
/// length a(t) is ln|(x + a)/(x − a)|/π, so the field is −∫ ln|(x + a(t))/(x − a(t))| / (π²·(y − t)) dt over the
/// disk's rows t = R·sin φ (midpoint rule in φ, which makes the chord's end smooth).
double four_quadrant_lyot_field(double radius, double x, double y) {
    const int steps = 20000;
    double sum = 0;
    for (int i = 0; i < steps; ++i) {
        const double phi = -pi / 2 + (i + 0.5) * pi / steps, t = radius * std::sin(phi), a = radius * std::cos(phi);
        sum += std::log(std::abs((x + a) / (x - a))) / (y - t) * radius * std::cos(phi) * (pi / steps);
    }
    return -sum / (pi * pi);
}

/// Clear circular pupil, 95 % Lyot stop, a detector to ±16 λ/D.
struct ClearBench {
    PupilGrid grid;
    FocalGrid detector{4.0, 128};
    Image pupil = circular_aperture(grid, 1.0);
    Image stop = circular_aperture(grid, 0.95);
    explicit ClearBench(int pixels, int size = 0) : grid(pixels, 1.0, size) {}
    [[nodiscard]] DeformableMirror dm() const { return {grid, DmGeometry{.actuators_across = 16, .pitch = 1.0 / 15}}; }
};

/// Mean normalised intensity of an unaberrated star from 3 to 15 λ/D, away from the axes by `axis_gap` λ/D.
template <class C>
double leak(const ClearBench& bench, const C& coronagraph, double axis_gap = 0) {
    const OpticalModel<C> model(coronagraph, bench.pupil, bench.dm(), 650e-9);
    const Field e = model.detector_field(model.flat_command());
    const Region ring = detail::region_where(bench.detector, "ring", [&](double x, double y) {
        const double r = std::hypot(x, y);
        return r >= 3 && r <= 15 && std::abs(x) >= axis_gap && std::abs(y) >= axis_gap;
    });
    double sum = 0;
    for (Eigen::Index p : ring.indices()) sum += std::norm(e(p));
    return sum / static_cast<double>(ring.count());
}

}  // namespace

TEST_CASE("vortex Lyot-plane fields of a uniform disk match the analytic ones for charges 2, 4 and 6") {
    const ClearBench bench(128, 256);
    const Image x = bench.grid.x(), y = bench.grid.y();
    for (int charge : {2, 4, 6}) {
        const VortexCoronagraph vortex(bench.grid, bench.detector, VortexMask(charge), bench.stop);
        const Field lyot = vortex.lyot_plane_field(bench.pupil.cast<Complex>());
        // a pixelated disk differs from a disk at its edge: compare 0.05 D or more from it (errors there measured
        // 0.002-0.004 rms, falling as the pixel size; the field itself is 1 at the edge outside)
        double error2 = 0, largest = 0;
        int count = 0;
        for (Eigen::Index i = 0; i < lyot.size(); ++i) {
            const double r = std::hypot(x(i), y(i));
            if (std::abs(r - 0.5) < 0.05 || r > 0.95) continue;
            const double d = std::abs(lyot(i) - vortex_lyot_field(charge, 0.5, x(i), y(i)));
            error2 += d * d, largest = std::max(largest, d), ++count;
        }
        MESSAGE("charge ", charge, ": rms error ", std::sqrt(error2 / count), ", largest ", largest);
        CHECK(std::sqrt(error2 / count) < 0.01);
        CHECK(largest < 0.03);
    }
}

TEST_CASE("four-quadrant Lyot-plane field of a uniform disk matches the double Hilbert transform") {
    const ClearBench bench(128, 256);
    const FourQuadrantCoronagraph fqpm(bench.grid, bench.detector, FourQuadrantMask{}, bench.stop);
    const Field lyot = fqpm.lyot_plane_field(bench.pupil.cast<Complex>());
    const Eigen::ArrayXd axis = bench.grid.axis().coordinates();
    int compared = 0;
    for (Eigen::Index c = 0; c < axis.size(); c += 9)
        for (Eigen::Index r = 0; r < axis.size(); r += 9) {
            const double xc = axis(c), yr = axis(r);
            if (std::abs(xc) < 0.56 || std::abs(yr) < 0.56 || std::abs(xc) > 0.95 || std::abs(yr) > 0.95) continue;
            const double expected = four_quadrant_lyot_field(0.5, xc, yr);
            CHECK(std::abs(lyot(r, c) - expected) < 0.01 * std::abs(expected) + 2e-3);
            ++compared;
        }
    CHECK(compared > 20);
    // the field is real (the mask is real and even) and its value at one point is not small
    CHECK(std::abs(four_quadrant_lyot_field(0.5, 0.6, 0.6)) > 0.05);
}

TEST_CASE("a vortex and a four-quadrant mask leave an unaberrated clear pupil dark from 3 to 15 λ/D") {
    const ClearBench bench(128);
    // analytic limit: zero inside the geometric pupil, so zero behind a stop within it; what is left comes from the
    // pixelated edge (measured 2.7e-10 for charge 2, 4.7e-10 for charge 4, 4.8e-10 for the quadrants off their
    // boundaries), against 2.8e-7 for the padded FFT alone
    for (int charge : {2, 4}) {
        const double left = leak(bench, VortexCoronagraph(bench.grid, bench.detector, VortexMask(charge), bench.stop));
        MESSAGE("charge ", charge, ": ", left);
        CHECK(left < 1e-9);
    }
    const FourQuadrantCoronagraph fqpm(bench.grid, bench.detector, FourQuadrantMask{}, bench.stop);
    CHECK(leak(bench, fqpm, 1.0) < 1e-8);
    const double padded_fft_alone =
        leak(bench, VortexCoronagraph(bench.grid, bench.detector, VortexMask(2), bench.stop, MultiScaleOptions{.levels = 0}));
    CHECK(padded_fft_alone > 1e-8);  // the finer levels are what resolves the singular centre

    // far from the axis the mask is locally a tilt: a source 10 λ/D off axis (on a pixel's centre) keeps its peak
    // within 2 % of the one without the mask, which is the normalisation's 1
    const VortexCoronagraph vortex(bench.grid, bench.detector, VortexMask(2), bench.stop);
    const OpticalModel<VortexCoronagraph> model(vortex, bench.pupil, bench.dm(), 650e-9);
    const Image tilt = 2 * pi * (10.125 * bench.grid.x() + 0.125 * bench.grid.y());
    const Field entrance = bench.pupil * (Complex(0, 1) * tilt.cast<Complex>()).exp();
    const Field image = vortex.detector_field(entrance) * model.field_scale();
    const Field reference = vortex.off_axis_field(entrance) * model.field_scale();
    CHECK(image.abs2().maxCoeff() == doctest::Approx(reference.abs2().maxCoeff()).epsilon(0.02).scale(0));
    CHECK(reference.abs2().maxCoeff() == doctest::Approx(1.0).epsilon(0.01).scale(0));
}

TEST_CASE("phase-mask propagation is linear and its adjoint is the adjoint") {
    const ClearBench bench(48, 56);
    const FocalGrid detector(3.0, 40);
    for (int charge : {2, 3}) {
        const VortexCoronagraph vortex(bench.grid, detector, VortexMask(charge), circular_aperture(bench.grid, 0.9));
        const Field e = test::random_field(56, 56, 4), f = test::random_field(56, 56, 5), d = test::random_field(40, 40, 6);
        const Complex a(0.3, -1.2);
        const Field combined = vortex.detector_field(e + a * f), separate = vortex.detector_field(e) + a * vortex.detector_field(f);
        CHECK(test::relative_max_difference(combined, separate) < 1e-12);
        const Complex left = (vortex.detector_field(e).conjugate() * d).sum(), right = (e.conjugate() * vortex.detector_field_adjoint(d)).sum();
        CHECK(std::abs(left - right) < 1e-12 * std::abs(left));
    }
    const FourQuadrantCoronagraph fqpm(bench.grid, detector, FourQuadrantMask{}, bench.stop);
    const Field e = test::random_field(56, 56, 7), d = test::random_field(40, 40, 8);
    const Complex left = (fqpm.detector_field(e).conjugate() * d).sum(), right = (e.conjugate() * fqpm.detector_field_adjoint(d)).sum();
    CHECK(std::abs(left - right) < 1e-12 * std::abs(left));
}

TEST_CASE("the general Jacobian path agrees with finite differences for a vortex and a four-quadrant mask") {
    const ClearBench bench(48);
    const FocalGrid detector(3.0, 48);
    const Region dh = half_dark_hole(detector, Side::right, 2.0, 7.0);
    Aberrations aberrations;
    aberrations.phase = 0.1 * (2 * pi * bench.grid.x()).sin() * bench.pupil;
    aberrations.log_amplitude = 0.05 * (2 * pi * 1.5 * bench.grid.y()).cos() * bench.pupil;
    const auto check = [&](const auto& coronagraph) {
        using C = std::decay_t<decltype(coronagraph)>;
        const OpticalModel<C> model(coronagraph, bench.pupil, bench.dm(), 650e-9, aberrations);
        Eigen::Index reported = 0;
        const Jacobian g = jacobian(model, dh, model.flat_command(), [&](Eigen::Index done, Eigen::Index) { reported = std::max(reported, done); });
        CHECK(reported == g.matrix.cols());
        const double worst = test::finite_difference_errors(model, g, 7).worst;
        MESSAGE("worst rms relative difference to finite differences: ", worst);
        CHECK(worst < 2e-6);  // measured 4.9e-7 and 4.5e-7 (round-off of the faint dark hole); a scale error of 1e-4 fails
    };
    check(VortexCoronagraph(bench.grid, detector, VortexMask(2), bench.stop));
    check(FourQuadrantCoronagraph(bench.grid, detector, FourQuadrantMask{}, bench.stop));
}

TEST_CASE("phase masks reject bad charges and samplings with clear errors") {
    CHECK_THROWS_WITH_AS(VortexMask(0), doctest::Contains("VortexMask charge"), Error);
    CHECK_THROWS_WITH_AS(VortexMask(65), doctest::Contains("VortexMask charge"), Error);
    const ClearBench bench(32);
    const auto make = [&](MultiScaleOptions o) { return VortexCoronagraph(bench.grid, bench.detector, VortexMask(2), bench.stop, o); };
    CHECK_THROWS_WITH_AS(make({.padding = 0.5}), doctest::Contains("MultiScaleOptions padding"), Error);
    CHECK_THROWS_WITH_AS(make({.levels = 9}), doctest::Contains("MultiScaleOptions levels"), Error);
    CHECK_THROWS_WITH_AS(make({.refinement = 1.5}), doctest::Contains("MultiScaleOptions refinement"), Error);
    CHECK_THROWS_WITH_AS(make({.taper_samples = 40}), doctest::Contains("nest"), Error);
    const VortexCoronagraph vortex = make({});
    CHECK_THROWS_WITH_AS((void)vortex.lyot_plane_field(Field::Zero(5, 5)), doctest::Contains("entrance"), Error);
    CHECK_THROWS_WITH_AS((void)VortexCoronagraph(bench.grid, bench.detector, VortexMask(2), Image::Ones(3, 3)),
                         doctest::Contains("lyot_stop"), Error);
}
