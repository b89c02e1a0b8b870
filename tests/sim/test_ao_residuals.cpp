#include <doctest/doctest.h>

#include <cmath>

#include "darkhole/sim/ao_residuals.hpp"
#include "sphere_fixture.hpp"

using namespace darkhole;

namespace {

/// ∫₀^{π/4} cos(θ)^{5/3} dθ by Simpson's rule on 20 000 intervals: the angular factor of the Kolmogorov PSD's
/// integral outside a square.
double square_angular_factor() {
    const int n = 20000;
    const double h = 0.25 * pi / n;
    double sum = 0;
    for (int i = 0; i <= n; ++i) sum += (i == 0 || i == n ? 1 : (i % 2 ? 4 : 2)) * std::pow(std::cos(i * h), 5.0 / 3.0);
    return sum * h / 3;
}

/// ∫∫ of 0.0229·r0^(−5/3)·|f|^(−11/3) between the squares |f|∞ = inner and |f|∞ = outer: in polar coordinates
/// (3/5)·0.0229·r0^(−5/3)·(inner^(−5/3) − outer^(−5/3))·8·∫₀^{π/4} cos^{5/3}.
double kolmogorov_between_squares(double r0, double inner, double outer) {
    return 0.6 * 0.0229 * std::pow(r0, -5.0 / 3) * (std::pow(inner, -5.0 / 3) - std::pow(outer, -5.0 / 3)) * 8 * square_angular_factor();
}

}  // namespace

TEST_CASE("fitting-error variance equals the analytic integral of the von Kármán PSD beyond the cutoff") {
    // A disk-shaped control region keeps the outer scale in the closed form:
    // ∫_{|f|>fc} 0.0229·r0^(−5/3)·(f² + 1/L0²)^(−11/6)·2πf df = 0.0229·2π·(3/5)·r0^(−5/3)·(fc² + 1/L0²)^(−5/6).
    Atmosphere atmosphere{.seeing_arcsec = 0.85, .outer_scale_m = 25.0};
    AoSystem ao = sphere::saxo();
    ao.control_region = ControlRegion::disk;
    const AoResidualPsd psd(atmosphere, ao, 8.0, 1667e-9);
    const double fc = psd.control_frequency(), f0 = 1.0 / atmosphere.outer_scale_m;
    const double analytic = 0.0229 * 2 * pi * 0.6 * std::pow(psd.r0_m(), -5.0 / 3) * std::pow(fc * fc + f0 * f0, -5.0 / 6);
    const double f_max = 1000.0;  // the integral beyond f_max is (fc/f_max)^(5/3) ≈ 5e-5 of it
    const double numeric = psd_variance([&](double x, double y) { return psd.fitting(x, y); }, f_max, 8000);
    MESSAGE("fitting variance: numeric ", numeric, " rad², analytic ", analytic, " rad²");
    CHECK(numeric == doctest::Approx(analytic).epsilon(0.05).scale(0));

    // The square region of a Fried-geometry Shack–Hartmann, Kolmogorov limit (L0 → ∞).
    atmosphere.outer_scale_m = 1e9;
    const AoResidualPsd square(atmosphere, sphere::saxo(), 8.0, 1667e-9);
    const double numeric_square = psd_variance([&](double x, double y) { return square.fitting(x, y); }, f_max, 8000);
    const double analytic_square = kolmogorov_between_squares(square.r0_m(), fc, f_max);
    MESSAGE("square region: numeric ", numeric_square, " rad², analytic ", analytic_square, " rad²");
    CHECK(numeric_square == doctest::Approx(analytic_square).epsilon(0.05).scale(0));
}

TEST_CASE("phase screens have the variance and the PSD they are drawn from") {
    const PupilGrid grid(64, 8.0);
    Atmosphere atmosphere{.seeing_arcsec = 0.85, .outer_scale_m = 1e9};
    const AoResidualPsd psd(atmosphere, sphere::saxo(), 8.0, 1667e-9);

    // Fitting error only: the screens' pixel variance against the Kolmogorov integral between the control
    // square and the synthesis grid's Nyquist square (the screens hold no higher frequency).
    const PhaseScreens fitting(grid, [&](double x, double y) { return psd.fitting(x, y); }, 3);
    const double nyquist = 0.5 * grid.pixels_across() / grid.diameter_m();
    const double analytic = kolmogorov_between_squares(psd.r0_m(), psd.control_frequency(), nyquist);
    double measured = 0;
    const int screens = 400;
    for (int k = 0; k < screens; ++k) {
        const Image s = fitting.screen(static_cast<std::uint64_t>(k));
        measured += (s - s.mean()).square().mean();
    }
    measured /= screens;
    MESSAGE("fitting error of the screens: ", measured, " rad², analytic ", analytic, " rad²");
    CHECK(measured == doctest::Approx(analytic).epsilon(0.05).scale(0));

    // The whole residual: the periodogram of Hann-windowed screens, averaged over screens and over rings, against
    // the model PSD averaged over the same rings, across the controlled band.
    const PhaseScreens residual(grid, psd, 5);
    const FocalGrid spectrum_grid(1.0, grid.size());  // one cycle per D apart, ±size/2 cycles per D
    const Mft to_spectrum(grid, spectrum_grid);
    Image hann(grid.size(), grid.size());
    for (int r = 0; r < grid.size(); ++r)
        for (int c = 0; c < grid.size(); ++c)
            hann(r, c) = std::pow(std::sin(pi * (r + 0.5) / grid.size()), 2) * std::pow(std::sin(pi * (c + 0.5) / grid.size()), 2);
    const double dx = grid.pixel_size() * grid.diameter_m();
    Image periodogram = Image::Zero(spectrum_grid.rows(), spectrum_grid.cols());
    const int draws = 300;
    for (int k = 0; k < 2 * draws; ++k) {
        const Image s = residual.screen(static_cast<std::uint64_t>(k));
        periodogram += to_spectrum.forward((s * hann).cast<Complex>()).abs2();
    }
    // The MFT carries √(dx·du) per axis (units of D and λ/D); back to a PSD in rad²·m².
    const double du = spectrum_grid.pixel_size();
    const double to_psd = std::pow(dx * dx / (grid.pixel_size() * du), 2) / ((hann.square().sum()) * dx * dx) / (2 * draws);
    periodogram *= to_psd;
    const Image fx = spectrum_grid.x(), fy = spectrum_grid.y();  // cycles per D of the pupil
    const double fc = psd.control_frequency();
    int rings = 0;
    for (double f = 0.3; f < 0.9 * fc; f += 0.25) {
        double measured_sum = 0, model_sum = 0;
        int pixels = 0;
        for (Eigen::Index i = 0; i < fx.size(); ++i) {
            const double gx = fx(i) / grid.diameter_m(), gy = fy(i) / grid.diameter_m(), g = std::hypot(gx, gy);
            if (g < f || g >= f + 0.25) continue;
            measured_sum += periodogram(i);
            model_sum += psd(gx, gy);
            ++pixels;
        }
        REQUIRE(pixels > 0);
        MESSAGE("ring ", f, "–", f + 0.25, " cycles/m: measured / model PSD = ", measured_sum / model_sum);
        CHECK(measured_sum / model_sum == doctest::Approx(1.0).epsilon(0.10).scale(0));
        ++rings;
    }
    CHECK(rings >= 6);
}

TEST_CASE("the loop's rejection follows the integrator's analytic limits") {
    const AoResidualPsd psd(sphere::paper_atmosphere(), sphere::saxo(), 8.0, 1667e-9);
    const AoSystem& ao = psd.ao();
    // Far below the bandwidth |1/(1 + H)|² → (2πν/(g·F))²; far above, at ν = F/2 (z = −1), H = g·(−1)^(−d)/2.
    const double nu = 0.1;
    CHECK(psd.rejection(nu) == doctest::Approx(std::pow(2 * pi * nu / (ao.gain * ao.loop_frequency_hz), 2)).epsilon(1e-3).scale(0));
    const double h_nyquist = ao.gain * std::cos(pi * ao.delay_frames) / 2;  // real for an integer delay
    CHECK(psd.rejection(0.5 * ao.loop_frequency_hz) == doctest::Approx(1.0 / std::pow(1.0 + h_nyquist, 2)).epsilon(1e-9).scale(0));
    CHECK(psd.rejection(0.0) == 0.0);
}

TEST_CASE("AO residual terms: controlled band, aliasing only for a Shack–Hartmann, chromatic index of air") {
    const AoResidualPsd saxo(sphere::paper_atmosphere(), sphere::saxo(), 8.0, 1667e-9);
    const AoResidualPsd plus(sphere::paper_atmosphere(), sphere::saxo_plus(), 8.0, 1667e-9);
    const double fc = saxo.control_frequency();
    CHECK(fc == doctest::Approx(2.5).scale(0));  // 40 actuators over 8 m: 20 λ/D
    CHECK(saxo(1.5 * fc, 0.0) == saxo.turbulence(1.5 * fc, 0.0));  // outside: nothing corrected
    CHECK(saxo(0.5 * fc, 0.2) < 1e-2 * saxo.turbulence(0.5 * fc, 0.2));
    CHECK(plus.aliasing(0.5 * fc, 0.2) == 0.0);
    CHECK(saxo.aliasing(0.5 * fc, 0.2) > 0.0);
    AoSystem half = sphere::saxo();
    half.aliasing_factor = 0.05;
    const AoResidualPsd half_aliasing(sphere::paper_atmosphere(), half, 8.0, 1667e-9);
    CHECK(half_aliasing.aliasing(0.5 * fc, 0.2) == doctest::Approx(0.5 * saxo.aliasing(0.5 * fc, 0.2)).scale(0));
    // Standard air at 633 nm: n − 1 = 2.7653e-4 (Ciddor 1996, Table 1).
    CHECK(air_refractivity(633e-9) == doctest::Approx(2.7653e-4).epsilon(2e-4).scale(0));
    // r0 scales as λ^(6/5): 0.85" at 500 nm is 0.119 m, 0.504 m at 1667 nm.
    CHECK(saxo.r0_m() == doctest::Approx(0.98 * 500e-9 / (0.85 * pi / 648000) * std::pow(1667.0 / 500.0, 1.2)).scale(0));
}

TEST_CASE("the long-exposure halo behind a perfect coronagraph equals the AO residual PSD") {
    const PupilGrid grid(64, 8.0);
    const FocalGrid detector(2.0, 65);  // ±16 λ/D, a pixel on the axis
    const Image pupil = circular_aperture(grid);
    const DeformableMirror dm(grid, DmGeometry{.actuators_across = 8, .pitch = 1.0 / 7});
    const OpticalModel<PerfectCoronagraph> model(PerfectCoronagraph(grid, detector, pupil), pupil, dm, 1667e-9);
    // 0.5" seeing keeps the phase small (0.015 rad² at H): first order in the phase holds.
    const AoResidualPsd psd(Atmosphere{.seeing_arcsec = 0.5, .outer_scale_m = 25.0}, sphere::saxo(), 8.0, 1667e-9);
    const PhaseScreens screens(grid, psd, 7);
    set_threads(2);  // the suite runs one thread per test; the comparison below needs two
    const auto images = long_exposures(model, {model.flat_command()}, screens, 400);
    const Image halo = ao_halo(model, psd);
    // First order, computed apart: the screens hold phase power S(f) = Φ(f/D)·(du/D)² on a lattice of du = 1/2 cycle
    // per D out to ±32 (f = 0 left out); each frequency's field behind the perfect coronagraph is the pupil's
    // normalised amplitude PSF K shifted to f, minus its projection on the pupil, K(α − f) − K(−f)·K(α).
    const FocalGrid wide(2.0, 193);  // K at every α − f needed: ±48 λ/D
    const Field k = OpticalModel<NoCoronagraph>(NoCoronagraph(grid, wide), pupil, dm, 1667e-9).detector_field(Vector::Zero(dm.actuator_count()));
    const int c = 96, half = 32;
    Image lattice = Image::Zero(detector.rows(), detector.cols());
    for (int fc = -64; fc <= 64; ++fc)
        for (int fr = -64; fr <= 64; ++fr) {
            if (fc == 0 && fr == 0) continue;
            const double power = psd(0.5 * fc / 8.0, 0.5 * fr / 8.0) * std::pow(0.5 / 8.0, 2);
            const Complex projection = k(c - fr, c - fc);
            for (int col = 0; col < detector.cols(); ++col)
                for (int row = 0; row < detector.rows(); ++row)
                    lattice(row, col) += power * std::norm(k(c + row - half - fr, c + col - half - fc) - projection * k(c + row - half, c + col - half));
        }
    const Image r = detector.radius();
    for (double ring = 3; ring < 14; ring += 2) {
        const auto in_ring = (r >= ring && r < ring + 2).cast<double>();
        const double measured = (images[0] * in_ring).sum(), predicted = (lattice * in_ring).sum(), psd_only = (halo * in_ring).sum();
        MESSAGE(ring, "–", ring + 2, " λ/D: long exposure / first-order halo = ", measured / predicted, ", / ao_halo = ", measured / psd_only);
        // measured 0.981–1.009 (400 screens; e^(−σ²) = 0.985 is the next order)
        CHECK(measured / predicted == doctest::Approx(1.0).epsilon(0.03).scale(0));
        // ao_halo is Φ alone, without the PSF's wings that carry the bright inner residual outwards nor the
        // coronagraph's projection: it reads low here by a bias measured at 5–12 %
        CHECK(measured / psd_only > 1.0);
        CHECK(measured / psd_only < 1.15);
    }
    // the same screens on one thread give the same image, bit for bit
    set_threads(1);
    const auto serial = long_exposures(model, {model.flat_command()}, screens, 400);
    set_threads(2);
    CHECK((serial[0] == images[0]).all());
}

TEST_CASE("AO residual inputs out of range give darkhole::Error naming them") {
    const auto make = [](Atmosphere a, AoSystem o) { return AoResidualPsd(std::move(a), o, 8.0, 1667e-9); };
    CHECK_THROWS_WITH_AS(make({.seeing_arcsec = 0.0}, sphere::saxo()), doctest::Contains("seeing_arcsec"), Error);
    CHECK_THROWS_WITH_AS(make({.seeing_arcsec = NAN}, sphere::saxo()), doctest::Contains("seeing_arcsec"), Error);
    CHECK_THROWS_WITH_AS(make({.layers = {}}, sphere::saxo()), doctest::Contains("layers"), Error);
    CHECK_THROWS_WITH_AS(make({.layers = {{.weight = -1.0}}}, sphere::saxo()), doctest::Contains("weight"), Error);
    AoSystem bad = sphere::saxo();
    bad.gain = 2.5;
    CHECK_THROWS_WITH_AS(make({}, bad), doctest::Contains("gain"), Error);
    bad = sphere::saxo();
    bad.aliasing_factor = 1.5;
    CHECK_THROWS_WITH_AS(make({}, bad), doctest::Contains("aliasing_factor"), Error);
    bad = sphere::saxo();
    bad.loop_frequency_hz = 0;
    CHECK_THROWS_WITH_AS(make({}, bad), doctest::Contains("loop_frequency_hz"), Error);
    const PupilGrid grid(32, 8.0);
    CHECK_THROWS_WITH_AS(PhaseScreens(grid, [](double, double) { return -1.0; }), doctest::Contains("psd"), Error);
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model();
    const PhaseScreens screens(model.pupil_grid(), AoResidualPsd({}, sphere::saxo(), 8.0, 1667e-9));
    CHECK_THROWS_WITH_AS(long_exposures(model, {model.flat_command()}, screens, 0), doctest::Contains("screens"), Error);
    CHECK_THROWS_WITH_AS(long_exposures(model, {Vector::Zero(3)}, screens, 2), doctest::Contains("command"), Error);
    CHECK_THROWS_WITH_AS(long_exposures(model, {model.flat_command()}, PhaseScreens(grid, [](double, double) { return 1.0; }), 2),
                         doctest::Contains("residuals"), Error);
}
