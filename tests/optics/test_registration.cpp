#include <doctest/doctest.h>

#include <cmath>

#include "darkhole/darkhole.hpp"
#include "sphere_fixture.hpp"

using namespace darkhole;

namespace {

/// The small SPHERE bench's model with the paper's aberrations (tip and tilt taken out: the star on the mask).
OpticalModel<LyotCoronagraph> aberrated(const sphere::Bench& bench, std::uint64_t seed = 3) {
    Aberrations ab = sphere::paper_aberrations(bench, seed);
    ab.phase = without_tip_tilt(bench.pupil_grid, bench.pupil, ab.phase);
    return bench.aplc_model().with_aberrations(ab);
}

/// The bench's detector with the star (0.3, −0.2) px off the array centre and turned by 0.5°.
DetectorPlacement misplaced(const FocalGrid& grid) {
    return DetectorPlacement::of(grid).moved(0.3, -0.2, 0.5 * pi / 180);
}

/// A half dark hole that leaves the model's 64-pixel grid room for the interpolation's 4-pixel margin on a
/// shifted, turned detector: 2.85 to 7.35 λ/D, ±6 λ/D.
Region dark_hole_on(const FocalGrid& grid) { return half_dark_hole(grid, Side::right, 2.85, 4.5, 12.0); }

/// rms of a − b over rms of b.
double field_error(const ComplexVector& a, const ComplexVector& b) { return (a - b).norm() / b.norm(); }

ComplexVector on_region(const Field& f, const Region& region) {
    const auto idx = region.indices();
    ComplexVector v(static_cast<Eigen::Index>(idx.size()));
    for (std::size_t i = 0; i < idx.size(); ++i) v(static_cast<Eigen::Index>(i)) = f(idx[i]);
    return v;
}

/// The small bench's aberrated model, a 64-pixel detector shifted and turned against it (the truth, imaged
/// exactly), a dark hole on that detector and the model's registration on it.
struct MisplacedDetector {
    sphere::Bench bench = test::small_sphere(sphere::Source::internal, 96, 64);
    OpticalModel<LyotCoronagraph> model = aberrated(bench);
    DetectorPlacement placement = misplaced(bench.detector);
    OpticalModel<PlacedDetector<LyotCoronagraph>> truth = on_placed_detector(model, placement, 64, 64);
    Region dh = dark_hole_on(placement.detector_grid(64, 64));
    Registration registration = Registration::of(model, placement, dh);
};

}  // namespace

TEST_CASE("a placed detector where the model expects it images as the MFT does, and turned by 90° it sees the image turned") {
    const auto bench = test::small_sphere(sphere::Source::internal, 64, 32);
    const auto model = aberrated(bench);
    const Field entrance = model.entrance_field(model.flat_command());
    const Field mft = model.coronagraph().detector_field(entrance);
    const PlacedDetector<LyotCoronagraph> same(model.coronagraph(), DetectorPlacement::of(bench.detector), 32, 32);
    CHECK((same.detector_field(entrance) - mft).abs().maxCoeff() < 1e-12 * mft.abs().maxCoeff());

    // Turned counter-clockwise by 90° about the array centre: the optics' +x lands on the detector's +y, so
    // detector pixel (row, col) sees the model's pixel (N − 1 − col, row).
    const DetectorPlacement turned = DetectorPlacement::of(bench.detector).moved(0, 0, 0.5 * pi);
    const Field quarter = PlacedDetector<LyotCoronagraph>(model.coronagraph(), turned, 32, 32).detector_field(entrance);
    double worst = 0;
    for (int r = 0; r < 32; ++r)
        for (int c = 0; c < 32; ++c) worst = std::max(worst, std::abs(quarter(r, c) - mft(31 - c, r)));
    CHECK(worst < 1e-12 * mft.abs().maxCoeff());

    // Normalisation: the off-axis peak stays 1 on any placement (it is the field at the star, wherever it falls).
    const auto placed = on_placed_detector(model, misplaced(bench.detector), 32, 32);
    CHECK(placed.field_scale() == doctest::Approx(model.field_scale()).epsilon(1e-12).scale(0));
}

TEST_CASE("registration resamples the model at a shifted, turned detector's pixels as the exact transform images them") {
    const MisplacedDetector f;
    // A model field holds no frequency beyond the Lyot stop's half-width (0.96 D / 2, to the pixel).
    CHECK(detail::detector_band_limit(f.model) == doctest::Approx(0.48).epsilon(0.02).scale(0));

    const Vector command = cosine_command(f.model.dm(), {.cycles = 5.0, .angle_rad = 0.3, .amplitude_m = 5e-9});
    const ComplexVector exact = on_region(f.truth.detector_field(command), f.dh);
    const ComplexVector resampled = f.registration.resample(f.model.detector_field(command));
    const ComplexVector unregistered = on_region(f.model.detector_field(command), f.dh);
    const double error = field_error(resampled, exact), ignored = field_error(unregistered, exact);
    MESSAGE("resampled model against the exact transform: ", error, " rms relative; the model's own pixels: ", ignored);
    CHECK(error < 1e-4);
    CHECK(ignored > 0.05);
    CHECK(f.registration.model_region().count() > f.dh.count());

    // Weights of a pixel interpolate: they sum to 1 (a constant field is kept) up to the band-limited fit's error.
    CHECK(f.registration.weights(0).sum() == doctest::Approx(1.0).epsilon(1e-4).scale(0));

    // The identity placement reads each pixel itself, exactly.
    const Region plain = dark_hole_on(f.bench.detector);
    const Registration identity = Registration::of(f.model, DetectorPlacement::of(f.bench.detector), plain);
    const Field field = f.model.detector_field(command);
    CHECK((identity.resample(field).array() == on_region(field, plain).array()).all());
}

TEST_CASE("a placed detector images two DMs, one out of the pupil, as the model does, and registration resamples their field") {
    const auto bench = test::small_sphere(sphere::Source::internal, 64, 32);
    Aberrations ab = sphere::paper_aberrations(bench, 5);
    ab.phase = without_tip_tilt(bench.pupil_grid, bench.pupil, ab.phase);
    const auto model = bench.two_dm_model().with_aberrations(ab);
    REQUIRE(model.dm_count() == 2);
    REQUIRE(model.dm_distance_m(1) != 0.0);
    // both DMs moved: a cosine on the first, another on the second
    const Vector command = model.command_for_dm(cosine_command(model.dm(0), {.cycles = 5.0, .angle_rad = 0.3, .amplitude_m = 5e-9}), 0) +
                           model.command_for_dm(cosine_command(model.dm(1), {.cycles = 4.0, .angle_rad = 1.1, .amplitude_m = 5e-9}), 1);
    const Field mft = model.detector_field(command);
    const auto same = on_placed_detector(model, DetectorPlacement::of(bench.detector), 32, 32);
    REQUIRE(same.dm_count() == 2);
    CHECK(same.dm_distance_m(1) == model.dm_distance_m(1));
    CHECK((same.detector_field(command) - mft).abs().maxCoeff() < 1e-12 * mft.abs().maxCoeff());
    // shifted and turned: the model's field resampled at the placed pixels is the placed detector's exact field
    const DetectorPlacement placement = misplaced(bench.detector);
    const auto placed = on_placed_detector(model, placement, 32, 32);
    const FocalGrid detector = placement.detector_grid(32, 32);
    const Region dh = half_dark_hole(detector, Side::right, 2.85, 2.5, 6.0) & Registration::coverable_region(model.focal_grid(), placement, detector);
    REQUIRE(dh.count() > 20);
    const Registration registration = Registration::of(model, placement, dh);
    const ComplexVector exact = on_region(placed.detector_field(command), registration.dark_hole());
    CHECK(field_error(registration.resample(mft), exact) < 1e-3);
    CHECK_THROWS_WITH_AS((void)model.with_coronagraph(LyotCoronagraph(bench.pupil_grid.binned(2), bench.detector, bench.fpm, binned(bench.lyot_stop, bench.pupil_grid, 2))),
                         doctest::Contains("OpticalModel::with_coronagraph coronagraph"), Error);
}

TEST_CASE("registration refuses dark holes off the model's grid, coarse model grids and foreign regions") {
    const auto bench = test::small_sphere(sphere::Source::internal, 64, 32);
    const auto model = bench.aplc_model();
    const FocalGrid& g = bench.detector;
    const DetectorPlacement p = misplaced(g);
    // the whole 32-pixel detector needs model pixels beyond the model's 32-pixel grid
    const Region everything(p.detector_grid(32, 32), BoolMap::Constant(32, 32, true));
    CHECK_THROWS_WITH_AS(Registration::of(model, p, everything), doctest::Contains("inside the model's focal grid"), Error);
    const Region small = dark_hole_on(p.detector_grid(32, 32)) & rectangle(p.detector_grid(32, 32), 2, 5, -2, 2);
    CHECK_THROWS_WITH_AS(Registration(FocalGrid(1.1, 32, 32), 0.48, p, small), doctest::Contains("Nyquist"), Error);
    CHECK_THROWS_WITH_AS(Registration::of(model, p, dark_hole_on(g)), doctest::Contains("placement's detector grid"), Error);
    CHECK_THROWS_WITH_AS(Registration::of(model, p, small, 1), doctest::Contains("taps"), Error);
    // a model-field hook of one model through another model's registration
    const MisplacedDetector other;
    CHECK_THROWS_WITH_AS((void)model_field(model, other.registration), doctest::Contains("model_field registration"), Error);
    DetectorPlacement bad = p;
    bad.pixels_per_lambda_d = -1;
    CHECK_THROWS_WITH_AS((void)bad.detector_grid(32, 32), doctest::Contains("DetectorPlacement pixels_per_lambda_d"), Error);
    bad = p;
    bad.star.x = std::nan("");
    CHECK_THROWS_WITH_AS(bad.validate(), doctest::Contains("DetectorPlacement star"), Error);
}

TEST_CASE("on a registered detector, pair-wise probing and the Jacobian see the detector's pixels") {
    const MisplacedDetector f;
    SimulatedInstrument instrument(f.truth);

    // A model that knows the aberrations, registered: the estimate is the true field on the turned detector.
    const auto probes = probes_below_obstruction(f.model.dm(), 0.20, 20e-9);
    const PairwiseEstimator registered_pw(f.model, f.registration, probes);
    const Vector flat = f.model.flat_command();
    const FieldEstimate e = registered_pw.estimate_from([&] {
        std::vector<Image> images;
        for (const auto& probe : probes) images.push_back(instrument.image(probe)), images.push_back(instrument.image(-probe));
        return images;
    }());
    const ComplexVector exact = on_region(instrument.true_field(flat), f.dh);
    double error = 0, norm = 0;
    for (Eigen::Index p = 0; p < exact.size(); ++p)
        if (e.valid(p)) error += std::norm(e.field(p) - exact(p)), norm += std::norm(exact(p));
    MESSAGE("registered pair-wise estimate against the true field: ", std::sqrt(error / norm), " rms relative (", e.valid_count(), " pixels)");
    CHECK(std::sqrt(error / norm) < 1e-3);
    CHECK(e.valid_count() > exact.size() / 2);

    // The registered Jacobian against central differences of the exact transform, for three actuators.
    const Jacobian j = jacobian(f.model, f.registration, flat);
    REQUIRE(j.matrix.rows() == f.dh.count());
    CHECK(j.pixels == f.dh.indices());
    const double h = 1e-10;
    for (int column : {100, 700, 1200}) {
        Vector step = Vector::Zero(f.model.dm().actuator_count());
        step(j.actuators[static_cast<std::size_t>(column)]) = h;
        const ComplexVector difference = (on_region(f.truth.detector_field(step), f.dh) - on_region(f.truth.detector_field(-step), f.dh)) / (2 * h);
        const double rel = field_error(j.matrix.col(column), difference);
        MESSAGE("actuator column ", column, ": registered Jacobian against finite differences ", rel);
        CHECK(rel < 1e-4);
    }
    // re-linearisation goes through the same registration
    const Jacobian again = relinearization(f.model, f.registration)(flat);
    CHECK((again.matrix - j.matrix).norm() < 1e-12 * j.matrix.norm());
    // and so does the model-field hook of the steps through the model: the exact transform's field at the
    // detector's dark-hole pixels, in the registered Jacobian's rows
    const Vector command = cosine_command(f.model.dm(), {.cycles = 6.0, .angle_rad = 0.2, .amplitude_m = 5e-9});
    const ComplexVector hooked = model_field(f.model, f.registration)(command);
    REQUIRE(hooked.size() == j.matrix.rows());
    CHECK(field_error(hooked, on_region(f.truth.detector_field(command), f.dh)) < 1e-4);
}

TEST_CASE("satellite spots measure a detector turned by 0.5° and shifted by (0.3, -0.2) px, and the registered loop digs as deep as a well-placed one") {
    const auto bench = test::small_sphere(sphere::Source::internal, 96, 64);
    const auto model = bench.aplc_model();
    const auto truth = aberrated(bench, 1);
    const DetectorPlacement placement = misplaced(bench.detector);
    const NoiseOptions noise{.peak_photons_per_second = 1e9, .exposure_s = 0.83, .read_noise_e = 5.0, .seed = 7};
    SimulatedInstrument instrument(on_placed_detector(truth, placement, 64, 64), noise);
    const DeformableMirror& dm = model.dm();
    const std::vector<CosinePattern> patterns = {{.cycles = 6.0, .angle_rad = 0.0, .amplitude_m = 10e-9},
                                                 {.cycles = 6.0, .angle_rad = 0.5 * pi, .amplitude_m = 10e-9}};
    const Image spots = satellite_spot_image(instrument, model.flat_command(), cosine_command(dm, patterns[0]) + cosine_command(dm, patterns[1]));
    const SpotMeasurement m = measure_satellite_spots(spots, bench.detector, patterns);
    MESSAGE("star found at (", m.centre.x - placement.star.x, ", ", m.centre.y - placement.star.y, ") px from the truth; rotation ",
            m.rotation_rad * 180 / pi, "° for 0.5°; ", m.pixels_per_lambda_d, " px per λ/D for ", placement.pixels_per_lambda_d);
    // The phase aberrations' coma moves the spots' mid-point a few hundredths of a pixel (the amplitude-only test
    // in test_instrument.cpp holds it to 0.02 px).
    CHECK(std::hypot(m.centre.x - placement.star.x, m.centre.y - placement.star.y) < 0.1);
    CHECK(m.rotation_rad * 180 / pi == doctest::Approx(0.5).epsilon(0.05).scale(0));
    CHECK(m.pixels_per_lambda_d == doctest::Approx(placement.pixels_per_lambda_d).epsilon(0.005).scale(0));

    const auto run = [&](auto& bench_instrument, const DetectorPlacement& assumed) {
        const Region dh = dark_hole_on(assumed.detector_grid(64, 64));
        const Registration registration = Registration::of(model, assumed, dh);
        PairwiseEstimator estimator(model, registration, probes_below_obstruction(dm, 0.20, sphere::probe_height_m));
        Efc<TruncatedSvd> efc(jacobian(model, registration, model.flat_command()), {100}, {.gain = sphere::loop_gain});
        efc.use_pixels(estimator.usable());
        return run_dark_hole_loop(bench_instrument, estimator, efc, model.flat_command(),
                                  LoopOptions<TruncatedSvd>{.iterations = 3, .max_rising_iterations = 2});
    };
    const auto registered = run(instrument, m.placement());
    SimulatedInstrument well_placed(truth, noise);
    const auto reference = run(well_placed, DetectorPlacement::of(bench.detector));
    MESSAGE("registered on the measured placement: ", registered.front().mean_normalized_intensity, " -> ",
            registered.back().mean_normalized_intensity, "; detector where the model expects it: ", reference.back().mean_normalized_intensity);
    CHECK(registered.back().mean_normalized_intensity < 0.2 * registered.front().mean_normalized_intensity);
    CHECK(registered.back().mean_normalized_intensity < 3 * reference.back().mean_normalized_intensity);
}

TEST_CASE("tip and tilt leave the phase, what is orthogonal to them stays") {
    const auto bench = test::small_sphere(sphere::Source::internal, 64, 32);
    const Image x = bench.pupil_grid.x(), y = bench.pupil_grid.y();
    const Image astigmatism = x * y;  // orthogonal to piston, tip and tilt on the centred circular pupil
    const Image phase = 0.7 + 2.0 * x - 5.0 * y + astigmatism;
    const Image left = without_tip_tilt(bench.pupil_grid, bench.pupil, phase);
    CHECK(((left - astigmatism) * bench.pupil).abs().maxCoeff() < 1e-12);
    CHECK_THROWS_WITH_AS(without_tip_tilt(bench.pupil_grid, bench.pupil, Image::Zero(3, 3)), doctest::Contains("without_tip_tilt phase"), Error);
}

namespace {

/// The misplaced detector over a 10 % band of three sub-bands of one wavelength each: the true bench on it (each
/// wavelength's placed detector built from its own sampling), the model's band and its sub-bands' registrations.
struct MisplacedBand {
    MisplacedDetector mono;
    Band band = Band::uniform(mono.model.wavelength_m(), 0.10, 3);
    PolychromaticModel<LyotCoronagraph> model{mono.model, band};
    PolychromaticModel<PlacedDetector<LyotCoronagraph>> truth{mono.truth, band};
    std::vector<Registration> registrations = sub_band_registrations(model, mono.placement, mono.dh);
};

}  // namespace

TEST_CASE("over a band each sub-band's registration resamples its model as the placed detector images that wavelength") {
    const MisplacedBand f;
    REQUIRE(f.registrations.size() == 3);
    const Vector command = cosine_command(f.model.dm(), {.cycles = 5.0, .angle_rad = 0.3, .amplitude_m = 5e-9});
    const Registration reference = Registration::of(f.mono.model, f.mono.placement, f.mono.dh);
    for (std::size_t b = 0; b < 3; ++b) {
        const double ratio = f.model.sub_band_model(b).wavelength_m() / f.model.reference().wavelength_m();
        // the detector seen at the sub-band's wavelength: the same star and rotation, ratio times the pixels per λ/D
        const DetectorPlacement& seen = f.registrations[b].placement();
        CHECK(seen.pixels_per_lambda_d == doctest::Approx(ratio * f.mono.placement.pixels_per_lambda_d).epsilon(1e-14).scale(0));
        CHECK(seen.star.x == f.mono.placement.star.x);
        CHECK(seen.rotation_rad == f.mono.placement.rotation_rad);
        CHECK((f.registrations[b].dark_hole().map() == f.mono.dh.map()).all());
        // the truth's exact transform at that wavelength (kernels of its own sampling) against the resampled model
        const ComplexVector exact = on_region(f.truth.sub_band_model(b).detector_field(command), f.mono.dh);
        const Field model_field = f.model.sub_band_model(b).detector_field(command);
        const double error = field_error(f.registrations[b].resample(model_field), exact);
        MESSAGE("sub-band ", b, " (λ/λ0 = ", ratio, "): resampled against the exact transform ", error);
        CHECK(error < 1e-4);
        // the detector's pixels and the model's are both fixed on the sky, so each sub-band reads the model pixels
        // the reference wavelength reads, with the same weights (the band limit per pixel changes by the ratio alone)
        CHECK((f.registrations[b].weights(17) - reference.weights(17)).cwiseAbs().maxCoeff() < 1e-3);
        CHECK(f.registrations[b].model_region().count() == reference.model_region().count());
        // and the model's own pixels, read as if the detector were where the model puts it, are far off
        CHECK(field_error(on_region(model_field, f.mono.dh), exact) > 0.05);
    }
    CHECK_THROWS_WITH_AS(Registration::over_band(f.model.focal_grid(), 0.48, f.mono.placement, f.mono.dh, {}), doctest::Contains("Registration::over_band ratios"), Error);
    CHECK_THROWS_WITH_AS((void)DetectorPlacement(f.mono.placement).at_wavelength_ratio(0), doctest::Contains("DetectorPlacement::at_wavelength_ratio ratio"), Error);
}

TEST_CASE("over a band on a registered detector, sub-band probing, the band's Jacobian and its response see the detector's pixels") {
    const MisplacedBand f;
    const std::vector<double> weights = sub_band_weights(f.band);
    // a model that knows the aberrations: each sub-band's estimate is its true field on the turned detector
    BroadbandInstrument instrument(f.truth, BandCamera::per_sub_band);
    const auto probes = probes_below_obstruction(f.model.dm(), 0.20, 20e-9);
    BandPairwiseEstimator estimator(f.model, f.mono.dh, f.registrations, probes);
    const Vector flat = f.model.flat_command();
    const FieldEstimate e = estimator.estimate(instrument, flat);
    const Eigen::Index n = f.mono.dh.count();
    REQUIRE(e.field.size() == 3 * n);
    for (std::size_t b = 0; b < 3; ++b) {
        const ComplexVector exact = std::sqrt(weights[b]) * on_region(f.truth.sub_band_model(b).detector_field(flat), f.mono.dh);
        double error = 0, norm = 0;
        for (Eigen::Index p = 0; p < n; ++p)
            if (e.valid(static_cast<Eigen::Index>(b) * n + p)) error += std::norm(e.field(static_cast<Eigen::Index>(b) * n + p) - exact(p)), norm += std::norm(exact(p));
        MESSAGE("sub-band ", b, ": registered estimate against the true field ", std::sqrt(error / norm));
        CHECK(std::sqrt(error / norm) < 1e-3);
    }
    // the stacked Jacobian: each sub-band's block against central differences of that wavelength's exact transform
    const Jacobian j = band_jacobian(f.model, f.registrations, flat, weights);
    REQUIRE(j.matrix.rows() == 3 * n);
    const double h = 1e-10;
    const int column = 700;
    Vector step = Vector::Zero(f.model.dm().actuator_count());
    step(j.actuators[static_cast<std::size_t>(column)]) = h;
    for (std::size_t b = 0; b < 3; ++b) {
        const auto& truth = f.truth.sub_band_model(b);
        const ComplexVector difference =
            std::sqrt(weights[b]) * (on_region(truth.detector_field(step), f.mono.dh) - on_region(truth.detector_field(-step), f.mono.dh)) / (2 * h);
        CHECK(field_error(j.matrix.col(column).segment(static_cast<Eigen::Index>(b) * n, n), difference) < 1e-4);
    }
    // re-linearisation, the model-field hook and the adjoint controller's response go through the same registrations
    CHECK((band_relinearization(f.model, f.registrations, weights)(flat).matrix - j.matrix).norm() < 1e-12 * j.matrix.norm());
    const Vector command = cosine_command(f.model.dm(), {.cycles = 6.0, .angle_rad = 0.2, .amplitude_m = 5e-9});
    const ComplexVector hooked = band_model_field(f.model, f.registrations, weights)(command);
    REQUIRE(hooked.size() == 3 * n);
    for (std::size_t b = 0; b < 3; ++b)
        CHECK(field_error(hooked.segment(static_cast<Eigen::Index>(b) * n, n),
                          std::sqrt(weights[b]) * on_region(f.truth.sub_band_model(b).detector_field(command), f.mono.dh)) < 1e-4);
    ModelResponse response(f.model, f.registrations, weights);
    response.linearize(flat);
    Vector v = Vector::Zero(static_cast<Eigen::Index>(j.actuators.size()));
    for (Eigen::Index k = 0; k < v.size(); ++k) v(k) = 1e-9 * std::sin(0.3 * static_cast<double>(k));
    const ComplexVector product = j.matrix * v.cast<Complex>();
    CHECK(field_error(response.times(v), product) < 1e-10);
    // registrations of another band, or too few, are refused by name
    const std::vector<Registration> two(f.registrations.begin(), f.registrations.begin() + 2);
    CHECK_THROWS_WITH_AS((void)band_jacobian(f.model, two, flat, weights), doctest::Contains("band_jacobian registrations"), Error);
    std::vector<Registration> swapped = f.registrations;
    std::swap(swapped[0], swapped[2]);
    CHECK_THROWS_WITH_AS((void)band_relinearization(f.model, swapped, weights), doctest::Contains("band_relinearization registrations"), Error);
    CHECK_THROWS_WITH_AS(BandPairwiseEstimator(f.model, f.mono.dh, two, probes), doctest::Contains("BandPairwiseEstimator registrations"), Error);
    CHECK_THROWS_WITH_AS(ModelResponse(f.model, swapped, weights), doctest::Contains("ModelResponse registrations"), Error);
}
