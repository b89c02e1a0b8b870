#include "darkhole/darkhole.hpp"
#include "test_support.hpp"
#include "sphere_fixture.hpp"

using namespace darkhole;

namespace {
DeformableMirror small_dm(const PupilGrid& g) { return DeformableMirror(g, {.actuators_across = 9, .pitch = 1.0 / 8}); }

/// Mean normalised intensity between 3 and 15 λ/D for an unaberrated amplitude.
template <class C>
double mean_3_15(const OpticalModel<C>& model) {
    const Region ring = annulus(model.focal_grid(), 3.0, 15.0);
    const Image image = model.normalized_intensity(model.flat_command());
    return ring.map().select(image, 0.0).sum() / static_cast<double>(ring.count());
}
}  // namespace

TEST_CASE("perfect coronagraph leaves nothing of an unaberrated star") {
    const PupilGrid grid(128, 8.0);
    const Image pupil = vlt_pupil(grid);
    const FocalGrid detector(3.5, 128);
    const OpticalModel<PerfectCoronagraph> model(PerfectCoronagraph(grid, detector, pupil), pupil, small_dm(grid), 1.6e-6);
    CHECK(model.normalized_intensity(model.flat_command()).maxCoeff() < 1e-20);
    // an off-axis source (a tilt) is not removed
    const Image tilt = grid.x() * (2 * pi * 5.0);
    const auto aberrated = model.with_aberrations({.log_amplitude = {}, .phase = tilt});
    CHECK(aberrated.normalized_intensity(model.flat_command()).maxCoeff() > 0.5);
}

TEST_CASE("Lyot coronagraph in Babinet form equals a brute-force full-FFT propagation") {
    const int n = 64, k = 256;  // FFT field of 256 px at k/n = 4 px per λ/D
    const double ppl = static_cast<double>(k) / n;
    const PupilGrid grid(n, 8.0);
    const Image pupil = circular_aperture(grid);
    const Image stop = circular_aperture(grid, 0.9);
    const double radius = 2.15;
    const FocalGrid detector(ppl, k - 1);  // odd: its pixels sit on the FFT frequencies
    const OpaqueDisk fpm(radius, ppl);
    const OpticalModel<LyotCoronagraph> model(LyotCoronagraph(grid, detector, fpm, stop), pupil, small_dm(grid), 1.6e-6);
    const Image babinet = model.normalized_intensity(model.flat_command());

    // Brute force: FFT to the focal plane, multiply by the mask's transmission at the FFT frequencies,
    // FFT back, apply the Lyot stop, FFT to the detector.
    Field spectrum = test::fft2(pupil.cast<Complex>(), k);
    for (int r = 0; r < k; ++r)
        for (int c = 0; c < k; ++c) {
            const double u = ((c + k / 2) % k - k / 2) / ppl, v = ((r + k / 2) % k - k / 2) / ppl;
            const double blocked = std::clamp(0.5 + (radius - std::hypot(u, v)) * ppl, 0.0, 1.0);
            spectrum(r, c) *= 1 - blocked;
        }
    const Field lyot_plane = test::fft2(spectrum, k, true).topLeftCorner(n, n) * stop;
    const Field image_field = test::fft2(lyot_plane, k);
    const double peak = std::pow((pupil * stop).sum(), 2);
    double worst = 0;
    for (int r = 0; r < k - 1; ++r)
        for (int c = 0; c < k - 1; ++c) {
            const int fr = (r - (k / 2 - 1) + k) % k, fc = (c - (k / 2 - 1) + k) % k;
            worst = std::max(worst, std::abs(std::norm(image_field(fr, fc)) / peak - babinet(r, c)));
        }
    MESSAGE("largest difference ", worst, " of the PSF peak");
    CHECK(worst < 1e-6);
    CHECK(babinet.maxCoeff() > 1e-4);  // the comparison is not between two empty images
}

TEST_CASE("APLC apodizer digs 3–15 λ/D 1e8× below the same Lyot coronagraph without it") {
    const PupilGrid grid(192, 8.0);
    const Image pupil = circular_aperture(grid);
    const FocalGrid detector(3.5, 112);
    const OpaqueDisk fpm(2.15);
    const Image stop = circular_aperture(grid, 0.96);
    const AplcApodizer apodizer = aplc_apodizer(pupil, grid, fpm);
    const LyotCoronagraph lyot(grid, detector, fpm, stop);
    const OpticalModel<LyotCoronagraph> classical(lyot, pupil, small_dm(grid), 1.667e-6);
    const OpticalModel<LyotCoronagraph> aplc(lyot, pupil * apodizer.transmission, small_dm(grid), 1.667e-6);
    const double without = mean_3_15(classical), with = mean_3_15(aplc);
    MESSAGE("mean normalised intensity 3-15 λ/D: Lyot ", without, ", APLC ", with, " (ratio ", without / with,
            "); APLC off-axis throughput ", aplc.off_axis_throughput(pupil), ", eigenvalue ", apodizer.eigenvalue);
    CHECK(without / with >= 1e8);  // measured 7.8e8
}

TEST_CASE("optical model rejects inputs that do not fit") {
    const PupilGrid grid(32, 8.0), other(40, 8.0);
    const FocalGrid detector(3.0, 32);
    const Image pupil = circular_aperture(grid);
    const NoCoronagraph psf(grid, detector);
    CHECK_THROWS_WITH_AS(OpticalModel<NoCoronagraph>(psf, pupil, small_dm(grid), -1.0), doctest::Contains("wavelength_m"), Error);
    CHECK_THROWS_WITH_AS(OpticalModel<NoCoronagraph>(psf, circular_aperture(other), small_dm(grid), 1e-6),
                         doctest::Contains("entrance_amplitude"), Error);
    CHECK_THROWS_WITH_AS(OpticalModel<NoCoronagraph>(psf, pupil, small_dm(other), 1e-6), doctest::Contains("dm"), Error);
    CHECK_THROWS_WITH_AS(OpticalModel<NoCoronagraph>(psf, Image::Zero(32, 32), small_dm(grid), 1e-6),
                         doctest::Contains("entrance_amplitude"), Error);
    Image nan_phase = Image::Zero(32, 32);
    nan_phase(1, 1) = std::nan("");
    CHECK_THROWS_WITH_AS(OpticalModel<NoCoronagraph>(psf, pupil, small_dm(grid), 1e-6, {.log_amplitude = {}, .phase = nan_phase}),
                         doctest::Contains("Aberrations"), Error);
    CHECK_THROWS_WITH_AS(OpticalModel<NoCoronagraph>(psf, pupil, small_dm(grid), 1e-6, {.log_amplitude = Image::Zero(3, 3), .phase = {}}),
                         doctest::Contains("Aberrations"), Error);
    CHECK_THROWS_WITH_AS(LyotCoronagraph(grid, detector, OpaqueDisk(2.0), Image::Ones(31, 32)), doctest::Contains("lyot_stop"), Error);
    CHECK_THROWS_WITH_AS(PerfectCoronagraph(grid, detector, Image::Zero(32, 32)), doctest::Contains("reference_amplitude"), Error);
    CHECK_THROWS_WITH_AS(psf.detector_field(Field::Zero(8, 8)), doctest::Contains("entrance field"), Error);
}

TEST_CASE("SPHERE preset: the numbers the paper derives from its optics") {
    // from the paper's own figures, not through the preset's AngularScale: λ/D = 1667 nm / 8 m in mas
    const double lambda_d_mas = 1667e-9 / 8.0 * (180.0 / pi) * 3600e3;  // 42.98 mas
    CHECK(sphere::fpm_radius_lambda_d() == doctest::Approx(92.5 / lambda_d_mas).epsilon(1e-12).scale(0));
    CHECK(sphere::fpm_radius_lambda_d() == doctest::Approx(2.15).epsilon(0.005).scale(0));  // ALC2, "≈ 2.15 λ/D"
    CHECK(sphere::detector_pixels_per_lambda_d() == doctest::Approx(lambda_d_mas / 12.25).epsilon(1e-12).scale(0));
    CHECK(sphere::detector_pixels_per_lambda_d() == doctest::Approx(3.5).epsilon(0.01).scale(0));  // IRDIS at H3, "≈ 3.5"
    const auto bench = test::small_sphere();
    const DeformableMirror hodm(bench.pupil_grid, bench.dm);
    CHECK(hodm.actuators_across() == 41);
    CHECK(hodm.actuators_in_pupil().size() == 1377);
    CHECK(bench.dm.dead.size() >= 6);  // "at least 6 dead", each covered by a Lyot-stop patch
    CHECK(hodm.active_actuators().size() == 1377 - bench.dm.dead.size());
    CHECK(bench.fpm.radius_lambda_d() == doctest::Approx(sphere::fpm_radius_lambda_d()).scale(0));
    CHECK(bench.detector.pixels_per_lambda_d() == doctest::Approx(sphere::detector_pixels_per_lambda_d()).scale(0));
}
