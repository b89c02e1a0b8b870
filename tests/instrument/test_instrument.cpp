#include <doctest/doctest.h>

#include <spawn.h>
#include <sys/wait.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <numeric>
#include <random>

#include "darkhole/instrument/instrument.hpp"
#include "darkhole/io/command_map_file.hpp"
#include "darkhole/io/file_exchange.hpp"
#include "darkhole/optics/placed_detector.hpp"
#include "sphere_fixture.hpp"
#include "test_support.hpp"

using namespace darkhole;

namespace {

/// The small SPHERE bench whose detector sees the star `dx`, `dy` pixels off the array's centre.
OpticalModel<LyotCoronagraph> offset_truth(const sphere::Bench& bench, double dx, double dy) {
    const FocalGrid& g = bench.detector;
    const FocalGrid shifted(g.pixels_per_lambda_d(), g.rows(), g.cols(), -dx / g.pixels_per_lambda_d(), -dy / g.pixels_per_lambda_d());
    const OpticalModel<LyotCoronagraph> model(LyotCoronagraph(bench.pupil_grid, shifted, bench.fpm, bench.lyot_stop), bench.pupil * bench.apodizer,
                                              DeformableMirror(bench.pupil_grid, bench.dm), sphere::wavelength_m);
    // The paper's amplitude aberrations only: any phase aberration moves the star's image itself (tip and tilt
    // shift it, coma skews it), and the test is of the measurement, not of where the star is.
    Aberrations ab = sphere::paper_aberrations(bench, 4);
    ab.phase = Image::Zero(ab.phase.rows(), ab.phase.cols());
    return model.with_aberrations(ab);
}

}  // namespace

TEST_CASE("satellite spots find a sub-pixel offset of the star with photon noise") {
    const auto bench = test::small_sphere(sphere::Source::internal, 96, 64);
    const double dx = 0.3, dy = -0.2;
    SimulatedInstrument instrument(offset_truth(bench, dx, dy),
                                   NoiseOptions{.peak_photons_per_second = 1e8, .exposure_s = 0.83, .read_noise_e = 5.0, .seed = 21});
    const DeformableMirror dm(bench.pupil_grid, bench.dm);
    const std::vector<CosinePattern> patterns = {{.cycles = 6.0, .angle_rad = 0.0, .amplitude_m = 10e-9},
                                                 {.cycles = 6.0, .angle_rad = 0.5 * pi, .amplitude_m = 10e-9}};
    const Vector pattern = cosine_command(dm, patterns[0]) + cosine_command(dm, patterns[1]);
    const Image spots = satellite_spot_image(instrument, Vector::Zero(dm.actuator_count()), pattern);
    const SpotMeasurement m = measure_satellite_spots(spots, bench.detector, patterns);
    const double cx = 0.5 * (bench.detector.cols() - 1) + dx, cy = 0.5 * (bench.detector.rows() - 1) + dy;
    MESSAGE("centre found at (", m.centre.x - 0.5 * (bench.detector.cols() - 1), ", ", m.centre.y - 0.5 * (bench.detector.rows() - 1),
            ") px from the array centre; true (", dx, ", ", dy, "); ", m.pixels_per_lambda_d, " px per λ/D; rotation ",
            m.rotation_rad * 180 / pi, "°");
    CHECK(std::abs(m.centre.x - cx) < 0.02);
    CHECK(std::abs(m.centre.y - cy) < 0.02);
    CHECK(m.pixels_per_lambda_d == doctest::Approx(bench.detector.pixels_per_lambda_d()).epsilon(0.005).scale(0));
    CHECK(std::abs(m.rotation_rad) < 0.2 * pi / 180);
    REQUIRE(m.spots.size() == 4);

    // A pattern turned by 0.5° that the finder is not told of reads as a 0.5° rotation of the detector.
    std::vector<CosinePattern> turned = patterns;
    for (auto& p : turned) p.angle_rad += 0.5 * pi / 180;
    const Image turned_spots = satellite_spot_image(instrument, Vector::Zero(dm.actuator_count()),
                                                    cosine_command(dm, turned[0]) + cosine_command(dm, turned[1]));
    const SpotMeasurement r = measure_satellite_spots(turned_spots, bench.detector, patterns);
    MESSAGE("rotation read from a pattern turned by 0.5°: ", r.rotation_rad * 180 / pi, "°");
    CHECK(r.rotation_rad * 180 / pi == doctest::Approx(0.5).epsilon(0.1).scale(0));
}

TEST_CASE("the model's own spot, fitted, reads a shifted and turned detector back where a centroid is biased") {
    // The model imaged on a detector placed by a known shift, turn and scale: the spots of its own optics (dead
    // actuators, the pupil's spiders, the apodizer), without noise or aberrations, so any error is the method's.
    const auto bench = test::small_sphere(sphere::Source::on_sky, 96, 64);
    const OpticalModel<LyotCoronagraph> model(LyotCoronagraph(bench.pupil_grid, bench.detector, bench.fpm, bench.lyot_stop),
                                              bench.pupil * bench.apodizer, DeformableMirror(bench.pupil_grid, bench.dm), sphere::wavelength_m);
    const DeformableMirror& dm = model.dm();
    const std::vector<CosinePattern> patterns = {{.cycles = 6.0, .angle_rad = 0.0, .amplitude_m = 10e-9},
                                                 {.cycles = 6.0, .angle_rad = 0.5 * pi, .amplitude_m = 10e-9}};
    const Vector pattern = cosine_command(dm, patterns[0]) + cosine_command(dm, patterns[1]);
    DetectorPlacement truth = DetectorPlacement::of(bench.detector).moved(0.3, -0.2, 0.5 * pi / 180);
    truth.pixels_per_lambda_d *= 1.002;
    SimulatedInstrument placed(on_placed_detector(model, truth, static_cast<int>(bench.detector.rows()), static_cast<int>(bench.detector.cols())));
    SimulatedInstrument own(model);
    const Vector flat = Vector::Zero(dm.actuator_count());
    const Image spots = satellite_spot_image(placed, flat, pattern), model_spots = satellite_spot_image(own, flat, pattern);
    const SpotMeasurement fitted = measure_satellite_spots(spots, bench.detector, patterns, &model_spots);
    const SpotMeasurement centroid = measure_satellite_spots(spots, bench.detector, patterns);
    const auto errors = [&](const SpotMeasurement& m) {
        return std::array{std::hypot(m.centre.x - truth.star.x, m.centre.y - truth.star.y), std::abs(m.pixels_per_lambda_d / truth.pixels_per_lambda_d - 1),
                          std::abs(m.rotation_rad - truth.rotation_rad) * 180 / pi};
    };
    const auto [fit_centre, fit_scale, fit_rotation] = errors(fitted);
    const auto [centroid_centre, centroid_scale, centroid_rotation] = errors(centroid);
    MESSAGE("fit: centre ", fit_centre, " px, scale ", fit_scale, ", rotation ", fit_rotation, "°; centroid: ", centroid_centre, " px, ",
            centroid_scale, ", ", centroid_rotation, "°");
    CHECK(fit_centre < 1e-3);
    CHECK(fit_scale < 1e-4);
    CHECK(fit_rotation < 2e-3);
    // the model's own spot on its own grid is where the model puts it
    const SpotMeasurement itself = measure_satellite_spots(model_spots, bench.detector, patterns, &model_spots);
    CHECK(std::hypot(itself.centre.x - 0.5 * (bench.detector.cols() - 1), itself.centre.y - 0.5 * (bench.detector.rows() - 1)) < 1e-9);
    // a model spot image of another size is refused by name
    const Image wrong = Image::Zero(8, 8);
    CHECK_THROWS_WITH_AS((void)measure_satellite_spots(spots, bench.detector, patterns, &wrong), doctest::Contains("model_spots"), Error);
}

TEST_CASE("the spots' scatter tells the measurement's uncertainty: it covers the spread over noise draws and the true error") {
    // Four patterns, 45° apart. Their scatter is noise plus what differs between directions (the actuator grid and
    // the pupil's spiders are not round), so each measurement's standard error must (a) match the spread of the
    // star's position over 12 noise draws within 2× where the noise dominates, (b) be no smaller than half that
    // spread for the scale and rotation, and (c) cover the true error of each draw within 3 standard errors.
    const auto bench = test::small_sphere(sphere::Source::internal, 64, 48);
    const DeformableMirror dm(bench.pupil_grid, bench.dm);
    std::vector<CosinePattern> patterns;
    for (int k = 0; k < 4; ++k) patterns.push_back({.cycles = 6.0, .angle_rad = k * 0.25 * pi, .amplitude_m = 5e-9});
    Vector pattern = Vector::Zero(dm.actuator_count());
    for (const auto& p : patterns) pattern += cosine_command(dm, p);
    const double dx = 0.3, dy = -0.2, cx = 0.5 * (bench.detector.cols() - 1) + dx, cy = 0.5 * (bench.detector.rows() - 1) + dy;
    std::vector<double> xs, ys, reported_x, reported_y, scales, reported_scale, rotations, reported_rotation;
    for (std::uint64_t seed = 1; seed <= 12; ++seed) {
        SimulatedInstrument instrument(offset_truth(bench, dx, dy),
                                       NoiseOptions{.peak_photons_per_second = 2e6, .exposure_s = 0.83, .read_noise_e = 5.0, .seed = seed});
        const SpotMeasurement m = measure_satellite_spots(satellite_spot_image(instrument, Vector::Zero(dm.actuator_count()), pattern),
                                                          bench.detector, patterns);
        xs.push_back(m.centre.x), ys.push_back(m.centre.y), reported_x.push_back(m.centre_uncertainty.x), reported_y.push_back(m.centre_uncertainty.y);
        scales.push_back(m.pixels_per_lambda_d), reported_scale.push_back(m.pixels_per_lambda_d_uncertainty);
        rotations.push_back(m.rotation_rad), reported_rotation.push_back(m.rotation_uncertainty_rad);
        CHECK(std::abs(m.centre.x - cx) < 3 * m.centre_uncertainty.x);
        CHECK(std::abs(m.centre.y - cy) < 3 * m.centre_uncertainty.y);
        CHECK(std::abs(m.pixels_per_lambda_d - bench.detector.pixels_per_lambda_d()) < 3 * m.pixels_per_lambda_d_uncertainty);
        CHECK(std::abs(m.rotation_rad) < 3 * m.rotation_uncertainty_rad);
    }
    const auto spread = [](const std::vector<double>& v) {
        const double mu = std::accumulate(v.begin(), v.end(), 0.0) / static_cast<double>(v.size());
        double sum = 0;
        for (double x : v) sum += (x - mu) * (x - mu);
        return std::sqrt(sum / static_cast<double>(v.size() - 1));
    };
    const auto rms = [](const std::vector<double>& v) {
        double sum = 0;
        for (double x : v) sum += x * x;
        return std::sqrt(sum / static_cast<double>(v.size()));
    };
    MESSAGE("star: spread (", spread(xs), ", ", spread(ys), ") px, reported (", rms(reported_x), ", ", rms(reported_y), ") px; scale: ",
            spread(scales), " vs ", rms(reported_scale), " px per λ/D; rotation: ", spread(rotations), " vs ", rms(reported_rotation), " rad");
    CHECK(spread(xs) > 1e-4);  // the noise is strong enough to be seen at all
    const auto within_2x = [](double reported, double actual) { return reported > 0.5 * actual && reported < 2 * actual; };
    CHECK(within_2x(rms(reported_x), spread(xs)));
    CHECK(within_2x(rms(reported_y), spread(ys)));
    CHECK(rms(reported_scale) > 0.5 * spread(scales));
    CHECK(rms(reported_rotation) > 0.5 * spread(rotations));
    // one pattern has no scatter: NaN, not a made-up zero
    SimulatedInstrument quiet(offset_truth(bench, 0.0, 0.0));
    const SpotMeasurement one = measure_satellite_spots(
        satellite_spot_image(quiet, Vector::Zero(dm.actuator_count()), cosine_command(dm, patterns[0])), bench.detector, {patterns[0]});
    CHECK(std::isnan(one.centre_uncertainty.x));
    CHECK(std::isnan(one.rotation_uncertainty_rad));
}

TEST_CASE("satellite spots reject patterns and images they cannot use") {
    const auto bench = test::small_sphere(sphere::Source::internal, 96, 64);
    const DeformableMirror dm(bench.pupil_grid, bench.dm);
    CHECK_THROWS_WITH_AS(cosine_command(dm, {.cycles = 25.0}), doctest::Contains("CosinePattern cycles"), Error);
    CHECK_THROWS_WITH_AS(cosine_command(dm, {.amplitude_m = NAN}), doctest::Contains("amplitude_m"), Error);
    CHECK_THROWS_WITH_AS(measure_satellite_spots(Image::Zero(64, 64), bench.detector, {CosinePattern{.cycles = 6.0}}),
                         doctest::Contains("satellite spot image"), Error);
    CHECK_THROWS_WITH_AS(measure_satellite_spots(Image::Zero(10, 10), bench.detector, {CosinePattern{}}), doctest::Contains("spots"), Error);
    CHECK_THROWS_WITH_AS(measure_satellite_spots(Image::Zero(64, 64), bench.detector, {}), doctest::Contains("patterns"), Error);
}

namespace {

/// A bench that takes "slopes": it recovers heights through the map's left inverse, as a real interaction
/// matrix's reconstructor would, and images them.
struct SlopeBench {
    SimulatedInstrument<LyotCoronagraph>& inner;
    Eigen::MatrixXd reconstructor;
    Vector offset;
    Image image(const Vector& slopes) { return inner.image(reconstructor * (slopes - offset)); }
    [[nodiscard]] FocalGrid focal_grid() const { return inner.focal_grid(); }
};

}  // namespace

TEST_CASE("a command map carries the loop's heights to a bench that takes other commands") {
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model();
    const auto truth = model.with_aberrations(sphere::paper_aberrations(bench));
    const Eigen::Index heights = model.dm().actuator_count(), outputs = heights + 300;
    std::mt19937 rng(5);
    std::normal_distribution<double> normal;
    Eigen::MatrixXd m(outputs, heights);
    for (Eigen::Index i = 0; i < m.size(); ++i) m(i) = normal(rng);
    Vector offset(outputs);
    for (Eigen::Index i = 0; i < outputs; ++i) offset(i) = normal(rng);

    // through a FITS file, as an instrument team would hand it over
    const auto dir = test::scratch("command_map");
    write_fits(dir / "interaction.fits", Image(m.array()));
    const LinearCommandMap from_file = read_command_map(dir / "interaction.fits", heights);
    CHECK((from_file.matrix().array() == m.array()).all());
    const LinearCommandMap map(m, offset);

    SimulatedInstrument direct(truth), behind(truth);
    SlopeBench device{behind, m.completeOrthogonalDecomposition().pseudoInverse(), offset};
    MappedInstrument mapped(device, map);
    static_assert(Instrument<MappedInstrument<SlopeBench>>);
    Vector command = model.flat_command();
    command(model.dm().active_actuators()[40]) = 20e-9;
    const Image a = direct.image(command), b = mapped.image(command);
    CHECK((a - b).abs().maxCoeff() < 1e-9 * a.maxCoeff());

    // the loop runs unchanged through the map
    const Region dh = test::small_half_dark_hole(bench.detector);
    const Jacobian g = jacobian(model, dh, model.flat_command());
    const auto run = [&](auto& instrument) {
        PairwiseEstimator estimator(model, dh, probes_below_obstruction(model.dm(), 0.20, 400e-9));
        Efc<TruncatedSvd> efc(g, {100});
        efc.use_pixels(estimator.usable());
        return run_dark_hole_loop(instrument, estimator, efc, model.flat_command(), LoopOptions<TruncatedSvd>{.iterations = 2});
    };
    SimulatedInstrument direct_loop(truth), behind_loop(truth);
    SlopeBench loop_device{behind_loop, device.reconstructor, offset};
    MappedInstrument loop_mapped(loop_device, map);
    const auto plain = run(direct_loop), through = run(loop_mapped);
    CHECK(through.back().mean_normalized_intensity == doctest::Approx(plain.back().mean_normalized_intensity).epsilon(1e-6).scale(0));
    CHECK(through.back().mean_normalized_intensity < 0.5 * through.front().mean_normalized_intensity);
}

TEST_CASE("command maps refuse matrices and heights that do not fit") {
    CHECK_THROWS_WITH_AS((void)LinearCommandMap(Eigen::MatrixXd(0, 3)), doctest::Contains("LinearCommandMap matrix"), Error);
    Eigen::MatrixXd nan_matrix = Eigen::MatrixXd::Ones(4, 3);
    nan_matrix(1, 1) = NAN;
    CHECK_THROWS_WITH_AS((void)LinearCommandMap(nan_matrix), doctest::Contains("finite"), Error);
    CHECK_THROWS_WITH_AS((void)LinearCommandMap(Eigen::MatrixXd::Ones(4, 3), Vector::Zero(2)), doctest::Contains("offset"), Error);
    const LinearCommandMap map(Eigen::MatrixXd::Ones(4, 3));
    CHECK_THROWS_WITH_AS((void)map(Vector::Zero(5)), doctest::Contains("heights"), Error);
    const auto dir = test::scratch("command_map_bad");
    write_fits(dir / "wide.fits", Image::Ones(4, 7));
    CHECK_THROWS_WITH_AS(read_command_map(dir / "wide.fits", 3), doctest::Contains("one column per actuator"), FileError);
    write_fits(dir / "cube.fits", std::vector<Image>{Image::Ones(4, 3), Image::Ones(4, 3)});
    CHECK_THROWS_WITH_AS(read_command_map(dir / "cube.fits", 3), doctest::Contains("one 2-D matrix"), FileError);
}

namespace {
namespace exchange_test {
/// A fresh folder with an empty outbox and inbox.
std::filesystem::path folders(const std::string& name) {
    const auto dir = test::scratch(name);
    std::filesystem::create_directories(dir / "outbox");
    std::filesystem::create_directories(dir / "inbox");
    return dir;
}
}  // namespace exchange_test
}  // namespace

TEST_CASE("a resumed file exchange goes on numbering after the images it had taken") {
    const auto dir = exchange_test::folders("file_exchange_resume");
    const FocalGrid detector(3.5, 16);
    FileExchangeInstrument instrument(dir / "outbox", dir / "inbox", detector, {.timeout_s = 5});
    instrument.resume_after(7);
    CHECK(instrument.images_taken() == 7);
    const Image frame = Image::Constant(16, 16, 2.5e-6);
    send_image(dir / "inbox", 8, frame);  // the bench's answer to the 8th command
    const Vector command = Vector::LinSpaced(9, -1e-9, 1e-9);
    const Image got = instrument.image(command);
    CHECK((got == frame).all());
    CHECK(instrument.images_taken() == 8);
    const auto sent = next_command(dir / "outbox", 0, 1.0);
    REQUIRE(sent.has_value());
    CHECK(sent->number == 8);
    CHECK((sent->values - command).cwiseAbs().maxCoeff() < 1e-21);
    CHECK_FALSE(std::filesystem::exists(dir / "outbox" / exchange::command_name(1)));
    CHECK_THROWS_WITH_AS(instrument.resume_after(-1), doctest::Contains("FileExchangeInstrument::resume_after images"), Error);
}

TEST_CASE("a loop started again on the same folders numbers above every command sent before, and the bench follows") {
    const auto dir = exchange_test::folders("file_exchange_restart");
    const FocalGrid detector(3.5, 16);
    const Image frame = Image::Constant(16, 16, 1e-6);
    {
        FileExchangeInstrument first(dir / "outbox", dir / "inbox", detector, {.timeout_s = 5});
        send_image(dir / "inbox", 1, frame);
        (void)first.image(Vector::Zero(9));
        CHECK(next_command(dir / "outbox", 0, 1.0)->number == 1);
        // a second loop on the same folders gives up on its command 2 (withdrawn), whose answer comes late
        CHECK_THROWS_AS((void)FileExchangeInstrument(dir / "outbox", dir / "inbox", detector, {.timeout_s = 0.01}).image(Vector::Zero(9)), FileError);
    }
    CHECK_FALSE(std::filesystem::exists(dir / "outbox" / exchange::command_name(2)));
    send_image(dir / "inbox", 2, frame);  // the late answer to command 2
    write_fits(dir / "outbox" / exchange::command_name(2), Image::Zero(1, 9), {{"SEQUENCE", 2.0, ""}});  // as a killed loop leaves it
    FileExchangeInstrument again(dir / "outbox", dir / "inbox", detector, {.timeout_s = 5});
    CHECK(again.sequence() == 2);
    CHECK(again.images_taken() == 0);
    // the stale answer and the unread command are gone
    CHECK_FALSE(std::filesystem::exists(dir / "inbox" / exchange::image_name(2)));
    CHECK_FALSE(std::filesystem::exists(dir / "outbox" / exchange::command_name(2)));
    send_image(dir / "inbox", 3, frame);
    (void)again.image(Vector::Constant(9, 1e-9));
    CHECK(again.images_taken() == 1);
    const auto sent = next_command(dir / "outbox", 1, 1.0);  // a bench that last answered 1 takes the lowest above it
    REQUIRE(sent.has_value());
    CHECK(sent->number == 3);
    CHECK(sent->values(0) == 1e-9);
    again.resume_after(7);  // a checkpoint's count above the folders' number: numbering goes on above it
    CHECK(again.sequence() == 7);
    CHECK(exchange::sequence_number("command-000012.fits", "command") == 12);
    CHECK(exchange::sequence_number(".command-000012.fits.tmp-1-2", "command") == -1);
    CHECK(exchange::sequence_number("command-12a.fits", "command") == -1);
}

TEST_CASE("the file exchange times out clearly, refuses foreign images and stops on request") {
    const auto dir = exchange_test::folders("file_exchange");
    const FocalGrid detector(3.5, 16);
    FileExchangeInstrument instrument(dir / "outbox", dir / "inbox", detector, {.timeout_s = 0.05});
    CHECK_THROWS_WITH_AS((void)instrument.image(Vector::Zero(9)), doctest::Contains("is the bench running"), FileError);
    // the unanswered command is withdrawn, so no bench started later answers it
    CHECK_FALSE(std::filesystem::exists(dir / "outbox" / exchange::command_name(1)));
    // a command goes out under its number, and the bench side reads it back
    write_fits(dir / "inbox" / exchange::image_name(2), Image::Zero(16, 16), {{"SEQUENCE", 2.0, ""}});
    (void)instrument.image(Vector::Constant(9, 1e-9));
    const auto sent = next_command(dir / "outbox", 0, 1.0);
    REQUIRE(sent.has_value());
    CHECK(sent->number == 2);
    CHECK(sent->values.size() == 9);
    // an image of the wrong shape, then one with the wrong sequence number
    send_image(dir / "inbox", 3, Image::Zero(8, 8));
    CHECK_THROWS_WITH_AS((void)instrument.image(Vector::Zero(9)), doctest::Contains("image on the detector grid"), FileError);
    write_fits(dir / "inbox" / exchange::image_name(4), Image::Zero(16, 16), {{"SEQUENCE", 7.0, ""}});
    CHECK_THROWS_WITH_AS((void)instrument.image(Vector::Zero(9)), doctest::Contains("SEQUENCE = 4"), FileError);
    CHECK_THROWS_WITH_AS((void)instrument.image(Vector::Constant(9, NAN)), doctest::Contains("command"), Error);
    instrument.stop_bench();
    CHECK_FALSE(next_command(dir / "outbox", 4, 1.0).has_value());  // commands 3 and 4 were answered wrongly, then stop
    CHECK_THROWS_WITH_AS(next_command(dir / "inbox", 3, 0.05), doctest::Contains("numbered above 3"), FileError);
    CHECK_THROWS_WITH_AS(FileExchangeInstrument(dir / "missing", dir / "inbox", detector), doctest::Contains("existing folder"), FileError);
}

TEST_CASE("over a band each answer is a cube of the sub-band images, its spectral axis checked against the loop's sub-bands") {
    const auto dir = exchange_test::folders("file_exchange_band");
    const FocalGrid detector(3.5, 16);
    // three sub-bands of a 10 % band at 1667 nm: centres 1611.4, 1667 and 1722.6 nm
    const std::vector<double> centres = {1667e-9 * (1 - 0.1 / 3), 1667e-9, 1667e-9 * (1 + 0.1 / 3)};
    FileExchangeInstrument instrument(dir / "outbox", dir / "inbox", detector, {.timeout_s = 5, .wavelengths = centres});
    std::vector<Image> cube;
    for (int b = 0; b < 3; ++b) cube.push_back(Image::Constant(16, 16, 1e-6 * (b + 1)));
    send_images(dir / "inbox", 1, cube, centres);
    const std::vector<Image> got = instrument.images(Vector::Zero(9));
    REQUIRE(got.size() == 3);
    for (int b = 0; b < 3; ++b) CHECK(got[static_cast<std::size_t>(b)](5, 7) == 1e-6 * (b + 1));
    // the file as any FITS reader sees it: a 16 x 16 x 3 cube whose third axis is the wavelength, plane k at
    // CRVAL3 + (k - CRPIX3) CDELT3
    send_images(dir / "inbox", 2, cube, centres);
    const FitsData written = read_fits(dir / "inbox" / exchange::image_name(2));
    CHECK(written.planes.size() == 3);
    CHECK(written.text("CTYPE3") == "WAVE");
    CHECK(written.number("CRVAL3") + (3 - written.number("CRPIX3")) * written.number("CDELT3") == doctest::Approx(centres[2]).epsilon(1e-12).scale(0));
    (void)instrument.images(Vector::Zero(9));
    // one image where a cube is due, a cube of other sub-bands, planes in the wrong order: refused by name
    send_image(dir / "inbox", 3, Image::Zero(16, 16));
    CHECK_THROWS_WITH_AS((void)instrument.images(Vector::Zero(9)), doctest::Contains("a cube of 3 16 x 16 planes"), FileError);
    send_images(dir / "inbox", 4, cube, {1500e-9, 1550e-9, 1600e-9});
    CHECK_THROWS_WITH_AS((void)instrument.images(Vector::Zero(9)), doctest::Contains("CRVAL3, CDELT3"), FileError);
    send_images(dir / "inbox", 5, cube, {centres[2], centres[1], centres[0]});
    CHECK_THROWS_WITH_AS((void)instrument.images(Vector::Zero(9)), doctest::Contains("sub-bands' centre wavelengths"), FileError);
    write_fits(dir / "inbox" / exchange::image_name(6), cube, {{"SEQUENCE", 6.0, ""}});
    CHECK_THROWS_WITH_AS((void)instrument.images(Vector::Zero(9)), doctest::Contains("CTYPE3"), FileError);
    // one image per command is image(); a cube's instrument says so
    CHECK_THROWS_WITH_AS((void)instrument.image(Vector::Zero(9)), doctest::Contains("images()"), Error);
    CHECK_THROWS_WITH_AS(FileExchangeInstrument(dir / "outbox", dir / "inbox", detector, {.wavelengths = {1.6e-6, 1.7e-6, 1.9e-6}}),
                         doctest::Contains("evenly spaced"), Error);
}

TEST_CASE("a command for several DMs carries each DM's range, which the bench reads back and checks") {
    const auto dir = exchange_test::folders("file_exchange_dms");
    const FocalGrid detector(3.5, 16);
    FileExchangeInstrument instrument(dir / "outbox", dir / "inbox", detector, {.timeout_s = 5, .dm_actuators = {5, 3}});
    send_image(dir / "inbox", 1, Image::Zero(16, 16));
    Vector command = Vector::LinSpaced(8, 1e-9, 8e-9);
    (void)instrument.image(command);
    const auto sent = next_command(dir / "outbox", 0, 1.0);
    REQUIRE(sent.has_value());
    CHECK(sent->values == command);
    CHECK(sent->dm_actuators == std::vector<Eigen::Index>{5, 3});
    // the heights must be every DM's
    CHECK_THROWS_WITH_AS((void)instrument.image(Vector::Zero(7)), doctest::Contains("dm_actuators"), Error);
    // an image that says which command it answers: accepted for that one, refused by name for another (a stale frame)
    send_image(dir / "inbox", 2, Image::Zero(16, 16), detail::values_digest(2 * command));
    (void)instrument.image(2 * command);
    send_image(dir / "inbox", 3, Image::Zero(16, 16), detail::values_digest(2 * command));
    CHECK_THROWS_WITH_AS((void)instrument.image(3 * command), doctest::Contains("CMDHASH"), FileError);
    CHECK(detail::values_digest(command) != detail::values_digest(command + Vector::Constant(8, 1e-24)));
    CHECK_THROWS_WITH_AS(FileExchangeInstrument(dir / "outbox", dir / "inbox", detector, {.dm_actuators = {4, 0}}),
                         doctest::Contains("positive count"), Error);
    // a command without ranges (one DM, or through a command map) reads back without them
    write_fits(dir / "outbox" / exchange::command_name(5), Image::Zero(1, 8), {{"SEQUENCE", 5.0, ""}});
    CHECK(next_command(dir / "outbox", 4, 1.0)->dm_actuators.empty());
    // ranges that leave a gap, overlap, or do not cover the row are refused by name
    const auto refused = [&](long n, const FitsHeader& ranges) {
        FitsHeader header = {{"SEQUENCE", static_cast<double>(n), ""}};
        header.insert(header.end(), ranges.begin(), ranges.end());
        write_fits(dir / "outbox" / exchange::command_name(n), Image::Zero(1, 8), header);
        try {
            (void)next_command(dir / "outbox", n - 1, 1.0);
        } catch (const FileError& e) {
            return std::string(e.what());
        }
        return std::string("accepted");
    };
    CHECK_MESSAGE(refused(6, {{"NDM", 2L}, {"DM1FRST", 0L}, {"DM1CNT", 5L}, {"DM2FRST", 6L}, {"DM2CNT", 2L}}).find("DM2FRST") != std::string::npos, "a gap");
    CHECK(refused(7, {{"NDM", 2L}, {"DM1FRST", 0L}, {"DM1CNT", 5L}, {"DM2FRST", 5L}, {"DM2CNT", 4L}}).find("DM2CNT") != std::string::npos);
    CHECK(refused(8, {{"NDM", 2L}, {"DM1FRST", 0L}, {"DM1CNT", 5L}, {"DM2FRST", 5L}, {"DM2CNT", 2L}}).find("covering all 8") != std::string::npos);
    CHECK(refused(9, {{"NDM", 2L}, {"DM1FRST", 0L}, {"DM1CNT", 5L}}).find("DM2FRST") != std::string::npos);
    CHECK(refused(10, {{"NDM", 0L}}).find("from 1 to 9") != std::string::npos);
}

namespace {

/// A camera in counts: the simulated normalised image times the off-axis peak rate and a flat, plus a background.
struct SimulatedCountingCamera {
    SimulatedInstrument<LyotCoronagraph>& inner;
    double peak_rate, exposure;
    Image flat, background;
    Image raw_image(const Vector& command) { return (inner.image(command) * peak_rate * flat + background) * exposure; }
    [[nodiscard]] double exposure_s() const { return exposure; }
    [[nodiscard]] FocalGrid focal_grid() const { return inner.focal_grid(); }
};

}  // namespace

TEST_CASE("calibration frames turn raw counts into normalised intensity, through a neutral-density reference") {
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model();
    const auto truth = model.with_aberrations(sphere::paper_aberrations(bench));
    const int n = bench.detector.rows();
    std::mt19937 rng(8);
    std::uniform_real_distribution<double> uniform(0.9, 1.1);
    Image flat(n, n), background(n, n), bad = Image::Zero(n, n);
    for (Eigen::Index i = 0; i < flat.size(); ++i) flat(i) = uniform(rng), background(i) = 40.0 * uniform(rng);
    bad(10, 12) = bad(30, 31) = 1;
    flat(10, 12) = 0;  // a dead pixel: its flat is meaningless, and the calibration must not mind
    const double peak_rate = 3e9;

    // The reference: the off-axis PSF through ND 1e-3 for 0.01 s; on this even array its brightest pixel sees a
    // fraction of the peak the model knows.
    const Image psf = model.off_axis_psf();
    const double transmission = 1e-3, t_psf = 0.01;
    const Image psf_frame = (psf * peak_rate * transmission * flat + background) * t_psf;
    const OffAxisPeak peak = DetectorCalibration::measure_peak(psf_frame, t_psf, transmission, psf.maxCoeff(), background, flat, bad);
    CHECK(peak.counts_per_second == doctest::Approx(peak_rate).epsilon(1e-9).scale(0));
    CHECK(psf.maxCoeff() < 1.0);  // the fraction matters: the star sits between pixels

    SimulatedInstrument sim(truth), behind(truth);
    SimulatedCountingCamera camera{behind, peak_rate, 0.83, flat, background};
    CalibratedInstrument calibrated(camera, DetectorCalibration(background, flat, bad, peak));
    static_assert(Instrument<CalibratedInstrument<SimulatedCountingCamera>>);
    const Image expected = sim.image(model.flat_command()), got = calibrated.image(model.flat_command());
    CHECK(std::isnan(got(10, 12)));
    CHECK(std::isnan(got(30, 31)));
    double worst = 0;
    for (Eigen::Index i = 0; i < got.size(); ++i)
        if (bad(i) == 0) worst = std::max(worst, std::abs(got(i) - expected(i)));
    CHECK(worst < 1e-12);

    // a bench that sends its counts as images (behind files) goes behind a CountingCamera; the image count of the
    // instrument underneath shows through both wrappers, as a loop's checkpoint needs it
    struct CountsAsImages {
        SimulatedCountingCamera& camera;
        SimulatedInstrument<LyotCoronagraph>& counted;
        Image image(const Vector& c) { return (void)counted.image(c), camera.raw_image(c); }
        FocalGrid focal_grid() const { return camera.focal_grid(); }
        long images_taken() const { return counted.images_taken(); }
        void resume_after(long n) { counted.resume_after(n); }
    };
    SimulatedInstrument counter(truth);
    CountsAsImages bench_in_counts{camera, counter};
    CountingCamera counting(bench_in_counts, 0.83);
    CalibratedInstrument through_files(counting, DetectorCalibration(background, flat, bad, peak));
    const Image again = through_files.image(model.flat_command());
    CHECK(through_files.images_taken() == 1);
    through_files.resume_after(41);
    CHECK(counter.images_taken() == 41);
    double worst_again = 0;
    for (Eigen::Index i = 0; i < again.size(); ++i)
        if (bad(i) == 0) worst_again = std::max(worst_again, std::abs(again(i) - expected(i)));
    CHECK(worst_again < 1e-12);
    CHECK_THROWS_WITH_AS(CountingCamera(bench_in_counts, 0.0), doctest::Contains("CountingCamera exposure_s"), Error);
}

TEST_CASE("calibration frames refuse what cannot calibrate") {
    const Image ones = Image::Ones(8, 8);
    CHECK_THROWS_WITH_AS(DetectorCalibration(Image(), ones, Image(), {1.0}), doctest::Contains("background_rate"), Error);
    CHECK_THROWS_WITH_AS(DetectorCalibration(ones, Image::Ones(4, 4), Image(), {1.0}), doctest::Contains("flat"), Error);
    CHECK_THROWS_WITH_AS(DetectorCalibration(ones, Image::Zero(8, 8), Image(), {1.0}), doctest::Contains("positive response"), Error);
    CHECK_THROWS_WITH_AS(DetectorCalibration(ones, ones, Image(), {0.0}), doctest::Contains("peak"), Error);
    const DetectorCalibration c(ones, ones, Image(), {1.0});
    CHECK_THROWS_WITH_AS((void)c.normalize(ones, 0.0), doctest::Contains("exposure_s"), Error);
    CHECK_THROWS_WITH_AS((void)c.normalize(Image::Ones(3, 3), 1.0), doctest::Contains("raw"), Error);
    CHECK_THROWS_WITH_AS(DetectorCalibration::measure_peak(ones, 1.0, 2.0, 0.9, ones), doctest::Contains("transmission"), Error);
    CHECK_THROWS_WITH_AS(DetectorCalibration::measure_peak(ones, 1.0, 0.5, 0.9, ones), doctest::Contains("positive peak"), Error);
}

#ifdef DARKHOLE_FILE_BENCH_SIMULATOR
#include "bench.hpp"
extern char** environ;

TEST_CASE("a loop through the file exchange with file_bench_simulator in another process gets the in-process records") {
    const auto work = test::scratch("two_processes");
    std::filesystem::create_directories(work / "outbox");
    std::filesystem::create_directories(work / "inbox");
    file_bench::BenchSettings settings;
    settings.pupil_pixels = 64;  // the same exchange at half the cost of 96
    std::vector<std::string> args = {DARKHOLE_FILE_BENCH_SIMULATOR, "--outbox", (work / "outbox").string(), "--inbox", (work / "inbox").string(),
                                     "--pupil-pixels", "64", "--timeout", "300"};
    std::vector<char*> argv;
    for (auto& a : args) argv.push_back(a.data());
    argv.push_back(nullptr);
    pid_t bench_process = 0;
    REQUIRE(posix_spawn(&bench_process, DARKHOLE_FILE_BENCH_SIMULATOR, nullptr, nullptr, argv.data(), environ) == 0);

    const sphere::Bench b = file_bench::bench(settings);
    const auto model = b.aplc_model();
    const Region dh = half_dark_hole(b.detector);
    const Jacobian g = jacobian(model, dh, model.flat_command());
    const auto run = [&](auto& instrument) {
        PairwiseEstimator estimator(model, dh, probes_below_obstruction(model.dm(), 0.20, sphere::probe_height_m));
        Efc<TruncatedSvd> efc(g, {sphere::modes_half_dark_hole}, {.gain = sphere::loop_gain});
        efc.use_pixels(estimator.usable());
        return run_dark_hole_loop(instrument, estimator, efc, model.flat_command(), LoopOptions<TruncatedSvd>{.iterations = 2});
    };
    FileExchangeInstrument remote(work / "outbox", work / "inbox", b.detector, {.timeout_s = 300});
    const auto through_files = run(remote);
    remote.stop_bench();
    int status = 0;
    waitpid(bench_process, &status, 0);
    CHECK((WIFEXITED(status) && WEXITSTATUS(status) == 0));

    SimulatedInstrument local(file_bench::truth(b, settings), file_bench::noise(settings));
    const auto in_process = run(local);
    REQUIRE(through_files.size() == in_process.size());
    // Two binaries: with -march=native the compiler may fuse multiply-adds differently in each, so the same image
    // can differ in its last bits (the file exchange itself is lossless: FITS doubles), and so can what the
    // estimator and EFC make of it: records and commands agree to 1e-9, not bit for bit.
    for (std::size_t i = 0; i < in_process.size(); ++i) {
        CHECK(through_files[i].mean_normalized_intensity == doctest::Approx(in_process[i].mean_normalized_intensity).epsilon(1e-9).scale(0));
        CHECK((through_files[i].command - in_process[i].command).norm() <= 1e-9 * in_process[i].command.norm());
    }
    MESSAGE("through files: ", through_files.front().mean_normalized_intensity, " -> ", through_files.back().mean_normalized_intensity,
            " in ", remote.images_taken(), " images; in process: ", in_process.back().mean_normalized_intensity);
    CHECK(through_files.back().mean_normalized_intensity < 0.5 * through_files.front().mean_normalized_intensity);
    CHECK(std::filesystem::is_empty(work / "inbox"));
    // only `stop` and the number of the last command are left
    std::vector<std::string> left;
    for (const auto& entry : std::filesystem::directory_iterator(work / "outbox")) left.push_back(entry.path().filename().string());
    std::sort(left.begin(), left.end());
    CHECK(left == std::vector<std::string>{exchange::sequence_file, exchange::stop_name});
}
#endif
