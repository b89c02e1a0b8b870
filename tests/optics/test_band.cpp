#include <doctest/doctest.h>

#include <cmath>

#include "darkhole/darkhole.hpp"
#include "sphere_fixture.hpp"

using namespace darkhole;

namespace band_test {
// [2 J1(πr) / (πr)]², r in λ/D.
double airy_intensity(double r) {
    const double v = pi * r;
    return v == 0 ? 1.0 : std::pow(2 * std::cyl_bessel_j(1.0, v) / v, 2);
}
// |a / b − 1| (doctest's Approx adds 1 to its scale, which makes it absolute for the small numbers here).
double off(double a, double b) { return std::abs(a / b - 1); }
}  // namespace band_test

TEST_CASE("a band: sub-bands split its width, samples sit at the slices' middles, weights sum to one") {
    const Band band = Band::uniform(1.6e-6, 0.2, 2, 3);
    REQUIRE(band.sub_bands().size() == 2);
    REQUIRE(band.sample_count() == 6);
    // [1.44, 1.76] µm: sub-bands [1.44, 1.60] and [1.60, 1.76], slices of 0.16/3 µm
    CHECK(band_test::off(band.sub_bands()[0].center_m, 1.52e-6) < 1e-12);
    CHECK(band_test::off(band.sub_bands()[1].center_m, 1.68e-6) < 1e-12);
    CHECK(band_test::off(band.sub_bands()[0].samples[0].wavelength_m, 1.44e-6 + 0.16e-6 / 6) < 1e-12);
    CHECK(band_test::off(band.sub_bands()[1].samples[2].wavelength_m, 1.76e-6 - 0.16e-6 / 6) < 1e-12);
    double total = 0;
    for (const SubBand& sub : band.sub_bands())
        for (const SpectralSample& s : sub.samples) {
            CHECK(band_test::off(s.weight, 1.0 / 6) < 1e-12);
            total += s.weight;
        }
    CHECK(band_test::off(total, 1.0) < 1e-15);
    CHECK(band_test::off(band.mean_wavelength_m(), 1.6e-6) < 1e-14);

    // a spectrum rising as λ: weights in proportion to the samples' wavelengths
    const Band red = Band::uniform(1.6e-6, 0.2, 1, 4, [](double wavelength) { return wavelength; });
    const auto& s = red.sub_bands()[0].samples;
    CHECK(band_test::off(s[3].weight / s[0].weight, s[3].wavelength_m / s[0].wavelength_m) < 1e-12);
    CHECK(red.mean_wavelength_m() > 1.6e-6);

    const Band mono = Band::monochromatic(1.667e-6);
    CHECK(mono.sample_count() == 1);
    CHECK(mono.sub_bands()[0].samples[0].weight == 1.0);
    CHECK(mono.sub_bands()[0].center_m == 1.667e-6);
}

TEST_CASE("a band sampled at N wavelengths over S sub-bands: the midpoint rule over the band, each wavelength in its sub-band") {
    const double c = sphere::wavelength_m;
    const Band band = Band::with_wavelengths(c, 0.1, 3, 7);
    const double low = c * 0.95, width = c * 0.1;
    REQUIRE(band.sub_bands().size() == 3);
    CHECK(band.sample_count() == 7);
    std::vector<std::size_t> counts;
    int k = 0;
    for (std::size_t b = 0; b < 3; ++b) {
        const SubBand& sub = band.sub_bands()[b];
        counts.push_back(sub.samples.size());
        // modelled at its light's mean wavelength: slices 0-1, 2-4 and 5-6 of seven, flat spectrum
        const double mean_slice[] = {0.5, 3.0, 5.5};
        CHECK(sub.center_m == doctest::Approx(low + (mean_slice[b] + 0.5) * width / 7).epsilon(1e-14).scale(0));
        for (const SpectralSample& s : sub.samples) {
            CHECK(s.wavelength_m == doctest::Approx(low + (k + 0.5) * width / 7).epsilon(1e-14).scale(0));
            CHECK(s.weight == doctest::Approx(1.0 / 7).epsilon(1e-14).scale(0));
            // inside its sub-band
            CHECK(s.wavelength_m > low + b * width / 3);
            CHECK(s.wavelength_m < low + (b + 1) * width / 3);
            ++k;
        }
    }
    CHECK(counts == std::vector<std::size_t>{2, 3, 2});
    CHECK(band.sub_bands()[1].weight() == doctest::Approx(3.0 / 7).epsilon(1e-14).scale(0));
    // N a multiple of S: the same wavelengths as S sub-bands of N/S each
    const Band even = Band::with_wavelengths(c, 0.2, 2, 6), uniform = Band::uniform(c, 0.2, 2, 3);
    for (std::size_t b = 0; b < 2; ++b)
        for (std::size_t s = 0; s < 3; ++s)
            CHECK(std::abs(even.sub_bands()[b].samples[s].wavelength_m / uniform.sub_bands()[b].samples[s].wavelength_m - 1) < 1e-14);
    // and, its samples even about each middle, the same wavelengths modelled
    for (std::size_t b = 0; b < 2; ++b) CHECK(std::abs(even.sub_bands()[b].center_m / uniform.sub_bands()[b].center_m - 1) < 1e-14);
    // one wavelength over no width: monochromatic light
    CHECK(Band::with_wavelengths(c, 0.0, 1, 1).sub_bands().front().samples.front().wavelength_m == c);
    CHECK_THROWS_WITH_AS(Band::with_wavelengths(c, 0.1, 3, 2), doctest::Contains("Band wavelengths"), Error);
    CHECK_THROWS_WITH_AS(Band::with_wavelengths(c, 0.1, 0, 2), doctest::Contains("Band sub_bands"), Error);
}

TEST_CASE("at another wavelength the pixels stay on the sky: the off-axis PSF is the Airy pattern of that wavelength") {
    const PupilGrid grid(256, 8.0);
    const DeformableMirror dm(grid, {.actuators_across = 3, .pitch = 0.5});
    const FocalGrid detector(4.0, 41);  // 4 pixels per λ/D at 1.6 µm
    const OpticalModel<NoCoronagraph> reference(NoCoronagraph(grid, detector), circular_aperture(grid), dm, 1.6e-6);
    for (const double ratio : {0.8, 1.25}) {
        const OpticalModel<NoCoronagraph> model = reference.at_wavelength(1.6e-6 * ratio);
        CHECK(band_test::off(model.wavelength_m(), 1.6e-6 * ratio) < 1e-12);
        CHECK(band_test::off(model.focal_grid().pixels_per_lambda_d(), 4.0 * ratio) < 1e-12);
        const Image psf = model.off_axis_psf();
        const Image r_pixels = detector.radius() * detector.pixels_per_lambda_d();  // separation in pixels
        double worst = 0;
        for (Eigen::Index i = 0; i < psf.size(); ++i)
            worst = std::max(worst, std::abs(psf(i) - band_test::airy_intensity(r_pixels(i) / (4.0 * ratio))));
        MESSAGE("λ/λ0 = ", ratio, ": largest difference from the Airy pattern ", worst);
        CHECK(band_test::off(psf(20, 20), 1.0) < 1e-12);  // each wavelength normalised by its own peak
        CHECK(worst < 1e-4);
    }
}

TEST_CASE("at another wavelength an optical path's phase scales as 1/λ: a ripple's speckles follow J1(2πp/λ)²") {
    // A phase ripple 2π·p/λ0·cos(2π·8·x) adds first-order speckles at ±8 λ/D of field J1(2π·p/λ) (the peak's is 1):
    // the difference from the unaberrated field, at the speckle's pixel.
    const PupilGrid grid(256, 8.0);
    const DeformableMirror dm(grid, {.actuators_across = 3, .pitch = 0.5});
    const double lambda0 = 1.6e-6, path = 60e-9;
    const FocalGrid detector(4.0, 97);
    const Image ripple = (2 * pi * path / lambda0) * (2 * pi * 8.0 * grid.x()).cos();
    const OpticalModel<NoCoronagraph> clear(NoCoronagraph(grid, detector), circular_aperture(grid), dm, lambda0);
    const auto rippled = clear.with_aberrations({.log_amplitude = {}, .phase = ripple});
    const auto speckle = [&](double ratio, Eigen::Index row, Eigen::Index col) {
        const auto a = rippled.at_wavelength(lambda0 * ratio), b = clear.at_wavelength(lambda0 * ratio);
        return std::norm(a.detector_field(a.flat_command())(row, col) - b.detector_field(b.flat_command())(row, col));
    };
    // at 1.25 λ0, 8 λ/D is 40 pixels from the axis (5 pixels per λ/D); at λ0, 32 pixels
    const double at_longer = std::pow(std::cyl_bessel_j(1.0, 2 * pi * path / (1.25 * lambda0)), 2);
    const double at_reference = std::pow(std::cyl_bessel_j(1.0, 2 * pi * path / lambda0), 2);
    MESSAGE("speckles ", speckle(1.25, 48, 88), " (J1² = ", at_longer, ") at 1.25 λ0, ", speckle(1.0, 48, 80), " (", at_reference, ") at λ0");
    CHECK(band_test::off(speckle(1.25, 48, 88), at_longer) < 0.02);
    CHECK(band_test::off(speckle(1.25, 48, 8), at_longer) < 0.02);
    CHECK(band_test::off(speckle(1.0, 48, 80), at_reference) < 0.02);
}

TEST_CASE("at another wavelength the Lyot coronagraph's mask covers fewer λ/D: the same bench built by hand") {
    const auto bench = test::small_sphere();
    const auto reference = bench.aplc_model().with_aberrations(sphere::paper_aberrations(bench));
    const double ratio = 1.1, wavelength = sphere::wavelength_m * ratio;
    const auto model = reference.at_wavelength(wavelength);
    CHECK(band_test::off(model.coronagraph().fpm().radius_lambda_d(), bench.fpm.radius_lambda_d() / ratio) < 1e-12);
    CHECK(model.coronagraph().fpm().pixels_per_lambda_d() == bench.fpm.pixels_per_lambda_d());
    // built from the physics directly: detector sampled 1.1× finer in λ/D, mask 1.1× smaller, phase 1.1× smaller
    const OpticalModel<LyotCoronagraph> by_hand = test::aplc_model_by_hand(bench, wavelength, reference.aberrations());
    Vector command = reference.flat_command();
    command(700) = 50e-9;
    const Field a = model.detector_field(command), b = by_hand.detector_field(command);
    CHECK((a - b).matrix().norm() <= 1e-12 * b.matrix().norm());
    // the same wavelength gives the same model, to the last bit
    CHECK((reference.at_wavelength(sphere::wavelength_m).detector_field(command) == reference.detector_field(command)).all());
}

TEST_CASE("a polychromatic model: one wavelength is the monochromatic model; a band is the spectrum-weighted sum") {
    const auto bench = test::small_sphere();
    const auto reference = bench.aplc_model().with_aberrations(sphere::paper_aberrations(bench));
    Vector command = reference.flat_command();
    command(650) = 30e-9;

    const PolychromaticModel<LyotCoronagraph> mono(reference, Band::monochromatic(sphere::wavelength_m));
    CHECK((mono.normalized_intensity(command) == reference.normalized_intensity(command)).all());
    CHECK((mono.sub_band_model(0).detector_field(command) == reference.detector_field(command)).all());

    const Band band = Band::uniform(sphere::wavelength_m, 0.1, 3, 2, [](double wavelength) { return 1 / wavelength; });
    const PolychromaticModel<LyotCoronagraph> poly(reference, band);
    Image expected = Image::Zero(bench.detector.rows(), bench.detector.cols());
    for (const SubBand& sub : band.sub_bands())
        for (const SpectralSample& s : sub.samples) expected += s.weight * reference.at_wavelength(s.wavelength_m).normalized_intensity(command);
    const Image broadband = poly.normalized_intensity(command);
    CHECK((broadband - expected).abs().maxCoeff() <= 1e-14 * expected.maxCoeff());
    // the sub-band images weighted by their light give the broadband image
    Image from_sub_bands = Image::Zero(broadband.rows(), broadband.cols());
    const std::vector<Image> per_sub_band = poly.sub_band_intensities(command);
    for (std::size_t b = 0; b < per_sub_band.size(); ++b) from_sub_bands += band.sub_bands()[b].weight() * per_sub_band[b];
    CHECK((from_sub_bands - broadband).abs().maxCoeff() <= 1e-14 * broadband.maxCoeff());
    // each sub-band's controller model sits at its centre
    CHECK(band_test::off(poly.sub_band_model(1).wavelength_m(), sphere::wavelength_m) < 1e-12);
    CHECK(band_test::off(poly.sub_band_model(2).focal_grid().pixels_per_lambda_d(),
                         bench.detector.pixels_per_lambda_d() * band.sub_bands()[2].center_m / sphere::wavelength_m) < 1e-12);
    // new aberrations reach every wavelength
    const auto flat = poly.with_aberrations({});
    CHECK(flat.sample_models(2)[1].aberrations().phase.abs().maxCoeff() == 0.0);
}

TEST_CASE("over a 20 % band the sampled sums converge to the band's integral, computed independently by Simpson's rule") {
    const auto bench = test::small_sphere();
    const auto reference = bench.aplc_model().with_aberrations(sphere::paper_aberrations(bench));
    const Region dark_hole = test::small_half_dark_hole(bench.detector);
    const Vector flat = reference.flat_command();
    const auto mean_with = [&](int samples) {
        const PolychromaticModel<LyotCoronagraph> poly(reference, Band::uniform(sphere::wavelength_m, 0.2, 1, samples));
        return mean_normalized_intensity(poly.normalized_intensity(flat), dark_hole);
    };
    // composite Simpson over [0.9, 1.1]·λ0, 48 intervals, from monochromatic models: the flat spectrum's mean
    const int intervals = 48;
    double simpson = 0;
    for (int i = 0; i <= intervals; ++i) {
        const double wavelength = sphere::wavelength_m * (0.9 + 0.2 * i / intervals);
        const double weight = (i == 0 || i == intervals) ? 1.0 : (i % 2 == 1 ? 4.0 : 2.0);
        simpson += weight * mean_normalized_intensity(reference.at_wavelength(wavelength).normalized_intensity(flat), dark_hole);
    }
    simpson /= 3.0 * intervals;
    const double e3 = band_test::off(mean_with(3), simpson), e24 = band_test::off(mean_with(24), simpson);
    const double mono = band_test::off(mean_normalized_intensity(reference.normalized_intensity(flat), dark_hole), simpson);
    MESSAGE("dark-hole mean against the band's integral: 3 wavelengths ", e3, ", 24 wavelengths ", e24, ", monochromatic ", mono);
    CHECK(e24 < 1e-4);
    CHECK(e24 < e3);
    CHECK(e3 < 0.05);   // three wavelengths already hold the mean of this band within 5 %
    CHECK(mono > e3);   // and the band is not its centre wavelength
}

TEST_CASE("a broadband instrument: one camera or one per sub-band, the noise drawn once per camera image") {
    const auto bench = test::small_sphere();
    const auto reference = bench.aplc_model().with_aberrations(sphere::paper_aberrations(bench));
    const Band band = Band::uniform(sphere::wavelength_m, 0.1, 2, 2, [](double wavelength) { return wavelength * wavelength; });
    const PolychromaticModel<LyotCoronagraph> truth(reference, band);
    const Vector command = reference.flat_command();

    BroadbandInstrument<LyotCoronagraph> broadband(truth, BandCamera::broadband);
    BroadbandInstrument<LyotCoronagraph> per_sub_band(truth, BandCamera::per_sub_band);
    static_assert(Instrument<BroadbandInstrument<LyotCoronagraph>>);
    CHECK((broadband.image(command) == truth.normalized_intensity(command)).all());
    const std::vector<Image> channels = per_sub_band.images(command);
    REQUIRE(channels.size() == 2);
    CHECK((channels[1] == truth.sub_band_intensity(command, 1)).all());
    const Image summed = per_sub_band.image(command);
    CHECK((summed - truth.normalized_intensity(command)).abs().maxCoeff() <= 1e-14 * summed.maxCoeff());
    CHECK(per_sub_band.images_taken() == 2);

    // Photon noise: each camera counts its own share of the band's photons, so Σ (I − Ī)² / (Ī / photons_b) over
    // the pixels is their number, within a few of its square root (χ² per pixel is 1 for a Poisson count).
    const NoiseOptions noise{.peak_photons_per_second = 1e6, .exposure_s = 1.0, .seed = 5};
    BroadbandInstrument<LyotCoronagraph> noisy(truth, BandCamera::per_sub_band, noise);
    const std::vector<Image> noisy_channels = noisy.images(command);
    for (std::size_t b = 0; b < 2; ++b) {
        const double photons = noise.peak_photons_per_second * noise.exposure_s * band.sub_bands()[b].weight();
        const Image mean = truth.sub_band_intensity(command, b);
        // pixels of at least 10 expected photons: there χ² per pixel has a variance near 2
        const BoolMap counted = mean * photons >= 10.0;
        const double chi2 = counted.select((noisy_channels[b] - mean).square() / (mean / photons), 0.0).sum();
        const double n = static_cast<double>(counted.count());
        MESSAGE("sub-band ", b, ": χ² per pixel ", chi2 / n, " for ", photons, " photons in its peak");
        CHECK(std::abs(chi2 - n) < 5 * std::sqrt(2 * n));
    }
    CHECK(((noisy_channels[0] - truth.sub_band_intensity(command, 0)).abs() > 0).any());
    // a resumed instrument draws what an uninterrupted one draws
    BroadbandInstrument<LyotCoronagraph> resumed(truth, BandCamera::per_sub_band, noise);
    const Image second = noisy.image(command);
    resumed.resume_after(1);
    CHECK((resumed.image(command) == second).all());
}

TEST_CASE("bands and polychromatic models refuse bad input with a message naming the argument") {
    CHECK_THROWS_WITH_AS(Band::uniform(-1.6e-6, 0.1), doctest::Contains("Band center_m"), Error);
    CHECK_THROWS_WITH_AS(Band::uniform(1.6e-6, -0.1), doctest::Contains("Band fractional_width"), Error);
    CHECK_THROWS_WITH_AS(Band::uniform(1.6e-6, 0.1, 0), doctest::Contains("Band sub_bands"), Error);
    CHECK_THROWS_WITH_AS(Band::uniform(1.6e-6, 0.1, 1, 0), doctest::Contains("Band samples_per_sub_band"), Error);
    CHECK_THROWS_WITH_AS(Band::uniform(1.6e-6, 0.1, 2, 2, [](double) { return std::nan(""); }), doctest::Contains("weight"), Error);
    using SubBands = std::vector<SubBand>;
    CHECK_THROWS_WITH_AS(Band(SubBands{}), doctest::Contains("Band sub_bands"), Error);
    CHECK_THROWS_WITH_AS(Band(SubBands{{1.6e-6, {{1.6e-6, 1.0}, {1.5e-6, 1.0}}}}), doctest::Contains("increasing order"), Error);
    CHECK_THROWS_WITH_AS(Band(SubBands{{1.6e-6, {{1.6e-6, 0.0}}}}), doctest::Contains("positive weight"), Error);
    CHECK_THROWS_WITH_AS(Band(SubBands{{1.6e-6, {}}}), doctest::Contains("at least one wavelength"), Error);

    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model();
    CHECK_THROWS_WITH_AS((void)model.at_wavelength(0), doctest::Contains("at_wavelength wavelength_m"), Error);
    CHECK_THROWS_WITH_AS((void)model.at_wavelength(1e-3), doctest::Contains("ratio"), Error);
    CHECK_THROWS_WITH_AS((void)bench.detector.at_wavelength_ratio(std::nan("")), doctest::Contains("at_wavelength_ratio ratio"), Error);
    const PolychromaticModel<LyotCoronagraph> poly(model, Band::uniform(sphere::wavelength_m, 0.05, 2));
    CHECK_THROWS_WITH_AS((void)poly.sub_band_model(2), doctest::Contains("PolychromaticModel sub-band"), Error);
    CHECK_THROWS_WITH_AS((void)poly.sub_band_intensity(model.flat_command(), 5), doctest::Contains("PolychromaticModel sub-band"), Error);
    const Region dark_hole = test::small_half_dark_hole(bench.detector);
    CHECK(dark_hole.on(poly.sub_band_model(1).focal_grid()).count() == dark_hole.count());
    CHECK_THROWS_WITH_AS((void)dark_hole.on(FocalGrid(3.0, 10)), doctest::Contains("Region::on grid"), Error);
    CHECK_THROWS_WITH_AS(BroadbandInstrument<LyotCoronagraph>(poly, BandCamera::broadband, {.exposure_s = -1}),
                         doctest::Contains("NoiseOptions exposure_s"), Error);
}
