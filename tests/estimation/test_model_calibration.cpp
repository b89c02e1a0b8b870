#include <doctest/doctest.h>

#include <random>

#include "darkhole/darkhole.hpp"
#include "darkhole/io/checkpoint.hpp"
#include "sphere_fixture.hpp"
#include "test_support.hpp"

using namespace darkhole;

namespace {

Complex inner(const Field& a, const Field& b) { return (a.conjugate() * b).sum(); }

/// A map the test makes itself, independent of the library's screen generator: `count` sinusoids with frequencies
/// spread evenly in area over f_min ≤ |f| ≤ f_max cycles per pupil (a flat power spectrum in that band), random
/// orientations and phases, scaled to `rms` over `pupil`.
Image random_sinusoids(const PupilGrid& grid, const Image& pupil, double f_min, double f_max, double rms, unsigned seed, int count = 60) {
    std::mt19937 engine(seed);
    std::uniform_real_distribution<double> uniform(0.0, 1.0);
    const Image x = grid.x(), y = grid.y();
    Image map = Image::Zero(grid.size(), grid.size());
    for (int i = 0; i < count; ++i) {
        const double f = std::sqrt(f_min * f_min + uniform(engine) * (f_max * f_max - f_min * f_min));
        const double angle = 2 * pi * uniform(engine), phase = 2 * pi * uniform(engine);
        map += (2 * pi * f * (std::cos(angle) * x + std::sin(angle) * y) + phase).cos();
    }
    const double w = pupil.sum(), mean = (map * pupil).sum() / w;
    map -= mean;
    return map * (rms / std::sqrt((map.square() * pupil).sum() / w));
}

/// The exposures a loop takes: the flat image, then per iteration the probe images and the corrected image.
std::vector<Exposure> loop_exposures(SimulatedInstrument<LyotCoronagraph>& instrument, PairwiseEstimator<LyotCoronagraph>& estimator,
                                     Efc<TruncatedSvd>& controller, int iterations, Vector& command) {
    std::vector<Exposure> exposures{{command, instrument.image(command)}};
    for (int it = 0; it < iterations; ++it) {
        const FieldEstimate e = estimator.estimate(instrument, command);
        for (std::size_t i = 0; i < e.images.size(); ++i) exposures.push_back({e.commands[i], e.images[i]});
        command = controller.correct(e, command).command;
        exposures.push_back({command, instrument.image(command)});
    }
    return exposures;
}

/// Checks a calibration's analytic gradient against central differences of its cost, along a random direction at a
/// random point near the ideal model (coefficients of about 0.02).
void check_gradient(const ModelCalibration<LyotCoronagraph>& calibration, const std::vector<Exposure>& exposures, unsigned seed) {
    std::mt19937 engine(seed);
    std::normal_distribution<double> normal;
    const Eigen::Index n = calibration.coefficients().size();
    Vector at(n), direction(n);
    for (Eigen::Index i = 0; i < n; ++i) at(i) = 0.02 * normal(engine), direction(i) = normal(engine);
    Vector gradient;
    (void)calibration.cost(exposures, at, &gradient);
    const double h = 1e-5;
    const double numeric = (calibration.cost(exposures, at + h * direction) - calibration.cost(exposures, at - h * direction)) / (2 * h);
    CHECK(gradient.dot(direction) == doctest::Approx(numeric).epsilon(1e-5).scale(0));
}

/// Exposures of `truth` over its band as a camera per sub-band takes them, one per command.
std::vector<Exposure> band_exposures(const PolychromaticModel<LyotCoronagraph>& truth, const std::vector<Vector>& commands) {
    std::vector<Exposure> out;
    for (const Vector& a : commands) {
        std::vector<Image> sub_bands = truth.sub_band_intensities(a);
        out.push_back({a, weighted_by_sub_band(truth.band(), sub_bands), std::move(sub_bands)});
    }
    return out;
}

}  // namespace

TEST_CASE("coronagraph adjoints: <C e, d> = <e, C* d> for every policy, and the low-rank Babinet term equals the full kernels") {
    const auto bench = test::small_sphere();
    const PupilGrid& grid = bench.pupil_grid;
    const NoCoronagraph none(grid, bench.detector, bench.lyot_stop);
    const PerfectCoronagraph perfect(grid, bench.detector, bench.pupil * bench.apodizer, bench.lyot_stop);
    const LyotCoronagraph lyot(grid, bench.detector, bench.fpm, bench.lyot_stop);
    const Field e = test::random_field(grid.size(), grid.size(), 3), d = test::random_field(bench.detector.rows(), bench.detector.cols(), 4);
    const auto check_adjoint = [&](const auto& c) {
        const Complex lhs = inner(c.detector_field(e), d), rhs = inner(e, c.detector_field_adjoint(d));
        CHECK(std::abs(lhs - rhs) <= 1e-12 * std::abs(lhs));
    };
    check_adjoint(none);
    check_adjoint(perfect);
    check_adjoint(lyot);
    // Babinet through the full mask-grid MFTs, E − B⁻¹[M·B[E]], against the low-rank kernels the policy applies
    const Field full = e - lyot.fpm_mft().inverse(lyot.fpm_mft().forward(e) * lyot.fpm_area());
    CHECK((lyot.lyot_plane_field(e) - full).abs().maxCoeff() <= 1e-12 * full.abs().maxCoeff());
    CHECK(lyot.fpm_kernel_y().v.cols() < lyot.fpm_area().rows());  // the low rank is real: fewer vectors than mask samples
}

TEST_CASE("registration: resampling's adjoint, and the detector pixels a model grid covers") {
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model();
    const DetectorPlacement placement = DetectorPlacement::of(bench.detector).moved(0.3, -0.2, 0.01);
    const FocalGrid detector = placement.detector_grid(64, 64);
    const Region covered = Registration::coverable_region(model.focal_grid(), placement, detector);
    CHECK(covered.count() > 40 * 40);
    CHECK(covered.count() < 64 * 64);  // the turned, shifted detector's corners lie beyond the model grid's margin
    const Registration registration = Registration::of(model, placement, covered);  // every covered pixel is accepted
    const Field f = test::random_field(64, 64, 5);
    const ComplexVector v = test::random_field(covered.count(), 1, 6).matrix();
    const Complex lhs = registration.resample(f).dot(v), rhs = inner(f, registration.resample_adjoint(v));
    CHECK(std::abs(lhs - rhs) <= 1e-12 * std::abs(lhs));
    // one pixel beyond the covered ones is refused by a registration
    const Region outside = Region(detector, BoolMap::Constant(64, 64, true)).minus(covered);
    REQUIRE(!outside.empty());
    BoolMap one = BoolMap::Constant(64, 64, false);
    one(outside.indices().front()) = true;
    CHECK_THROWS_WITH_AS(Registration::of(model, placement, Region(detector, one)), doctest::Contains("Registration dark_hole"), Error);
}

TEST_CASE("calibration bases: map and project are adjoint, and each basis spans what it should") {
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model();
    const Image& support = model.entrance_amplitude();
    const CalibrationBasis dm = CalibrationBasis::influence_functions(model.dm(), support);
    const CalibrationBasis fine = CalibrationBasis::finer_than(model.dm(), support);
    const CalibrationBasis pixels = CalibrationBasis::pixels(bench.pupil_grid, support);
    // the DM's functions that meet the pupil: its in-pupil actuators and a ring around them, never more than all
    CHECK(dm.size() >= static_cast<Eigen::Index>(model.dm().actuators_in_pupil().size()));
    CHECK(dm.size() <= model.dm().actuator_count());
    CHECK(fine.size() > 3 * dm.size());  // twice as dense along each axis
    CHECK(pixels.size() == (support > 0).count());
    CHECK(pixels.rms_per_unit_coefficient((support > 0).cast<double>()) == doctest::Approx(1.0).scale(0));
    std::mt19937 engine(2);
    std::normal_distribution<double> normal;
    for (const CalibrationBasis* b : {&dm, &fine, &pixels}) {
        Vector c(b->size());
        for (Eigen::Index i = 0; i < c.size(); ++i) c(i) = normal(engine);
        const Image m = test::random_field(bench.pupil_grid.size(), bench.pupil_grid.size(), 7).real();
        CHECK((b->map(c) * m).sum() == doctest::Approx(c.dot(b->project(m))).epsilon(1e-12).scale(0));
    }
}

TEST_CASE("a basis on a binned grid: the same functions, the maps binned, and bad requests refused") {
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model();
    const PupilGrid coarse = bench.pupil_grid.binned(2);
    CHECK(coarse.pixels_across() == 48);
    CHECK(coarse.pixel_size() == 2 * bench.pupil_grid.pixel_size());
    // binning keeps a map's mean (a transmission passes as much light)
    CHECK(binned(bench.apodizer, bench.pupil_grid, 2).mean() == doctest::Approx(bench.apodizer.mean()).epsilon(1e-12).scale(0));
    CHECK_THROWS_WITH_AS((void)bench.pupil_grid.binned(5), doctest::Contains("PupilGrid::binned factor"), Error);
    const CalibrationBasis dm = CalibrationBasis::influence_functions(model.dm(), model.entrance_amplitude());
    std::mt19937 engine(4);
    std::normal_distribution<double> normal;
    Vector c(dm.size());
    for (Eigen::Index i = 0; i < c.size(); ++i) c(i) = normal(engine);
    // on its own grid the basis is itself; on the binned grid each function is sampled at the coarse pixels'
    // centres, which differs from the binned fine map by the curvature over a pixel: (h²/24)·|∇²m| for pixel h,
    // a few per cent for Gaussians 1.5 coarse pixels wide
    CHECK((dm.on_grid(bench.pupil_grid).map(c) == dm.map(c)).all());
    const CalibrationBasis on_coarse = dm.on_grid(coarse);
    REQUIRE(on_coarse.size() == dm.size());
    const Image fine_binned = binned(dm.map(c), bench.pupil_grid, 2);
    const double relative = std::sqrt((on_coarse.map(c) - fine_binned).square().sum() / fine_binned.square().sum());
    CAPTURE(relative);
    CHECK(relative < 0.1);
    CHECK_THROWS_WITH_AS((void)CalibrationBasis::pixels(bench.pupil_grid, model.entrance_amplitude()).on_grid(coarse),
                         doctest::Contains("CalibrationBasis::on_grid"), Error);
    // the two-step search hands the coarse fit's coefficients on: with no refinement they are the coarse
    // calibration's own, bit for bit, and the refinement stays within its iterations
    const auto truth = model.with_aberrations(sphere::paper_aberrations(bench, 3));
    std::vector<Exposure> exposures{{model.flat_command(), truth.normalized_intensity(model.flat_command())}};
    for (const auto& p : probes_below_obstruction(model.dm(), 0.20, 100e-9)) exposures.push_back({p, truth.normalized_intensity(p)});
    ModelCalibration alone(model, dm, {.max_iterations = 5});
    const CalibrationReport r_alone = alone.calibrate(exposures);
    for (const int refine : {0, 3}) {
        ModelCalibration two_step(model, dm, {.max_iterations = 50, .refine_iterations = refine});
        two_step.search_first_on(ModelCalibration(model, dm, {.max_iterations = 5}));
        const CalibrationReport r = two_step.calibrate(exposures);
        CHECK(r.coarse_iterations == r_alone.iterations);
        CHECK(r.iterations <= refine);
        if (refine == 0) CHECK((r.coefficients.array() == r_alone.coefficients.array()).all());
        CHECK(r.final_cost <= r_alone.final_cost);
        CHECK(r.stop.find("coarse search") == 0);
    }
    ModelCalibration calibration(model, dm);
    const auto coarse_bench = test::small_sphere(sphere::Source::internal, 48);
    const auto coarse_model = coarse_bench.aplc_model();
    CHECK_THROWS_WITH_AS(calibration.search_first_on(ModelCalibration(coarse_model, CalibrationBasis::finer_than(coarse_model.dm(), coarse_model.entrance_amplitude()))),
                         doctest::Contains("ModelCalibration::search_first_on coarse"), Error);
}

TEST_CASE("calibration: a coarse search whose maps the model does not keep is the last one") {
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model();
    const CalibrationBasis dm = CalibrationBasis::influence_functions(model.dm(), model.entrance_amplitude());
    const auto truth = model.with_aberrations(sphere::paper_aberrations(bench, 3));
    std::vector<Exposure> exposures{{model.flat_command(), truth.normalized_intensity(model.flat_command())}};
    for (const auto& p : probes_below_obstruction(model.dm(), 0.20, 100e-9)) exposures.push_back({p, truth.normalized_intensity(p)});
    // the model near its own optimum, and a coarse calibration of optics that believe 1 rad rms more phase than the
    // model's: its fit moves the maps towards another optimum, which this model's cost finds worse
    ModelCalibration converged(model, dm, {.max_iterations = 40});
    const Vector start = converged.calibrate(exposures).coefficients;
    const Image offset = random_sinusoids(bench.pupil_grid, bench.pupil, 3, 8, 1.0, 11);
    const auto misled = model.with_aberrations({.log_amplitude = {}, .phase = offset});
    const int refine = 4;
    ModelCalibration two_step(model, dm, {.max_iterations = 50, .refine_iterations = refine});
    two_step.search_first_on(ModelCalibration(misled, dm, {.max_iterations = 10}));
    two_step.set_coefficients(start);
    const CalibrationReport first = two_step.calibrate(exposures);
    CHECK(first.coarse_evaluations > 0);
    CHECK_FALSE(first.coarse_kept);
    // the next calibration searches on the model alone, for the refining iterations: the search a calibration with
    // no coarse one makes from the same start, bit for bit
    const Vector second_start = two_step.coefficients();
    const CalibrationReport second = two_step.calibrate(exposures);
    CHECK(second.coarse_evaluations == 0);
    CHECK_FALSE(second.coarse_kept);
    CHECK(second.stop.find("no coarse search") == 0);
    ModelCalibration alone(model, dm, {.max_iterations = refine});
    alone.set_coefficients(second_start);
    const CalibrationReport plain = alone.calibrate(exposures);
    CHECK(second.iterations == plain.iterations);
    CHECK((second.coefficients.array() == plain.coefficients.array()).all());
    // a new coarse calibration searches again, and one of the model's own optics is kept from the ideal model
    two_step.search_first_on(ModelCalibration(model, dm, {.max_iterations = 10}));
    two_step.set_coefficients(Vector::Zero(start.size()));
    const CalibrationReport third = two_step.calibrate(exposures);
    CHECK(third.coarse_evaluations > 0);
    CHECK(third.coarse_kept);
}

TEST_CASE("calibration: a coarse search is retired once the model's refined maps fit no better than the coarse model fitted itself") {
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model();
    const CalibrationBasis dm = CalibrationBasis::influence_functions(model.dm(), model.entrance_amplitude());
    const Aberrations true_maps = sphere::paper_aberrations(bench, 3);
    const auto truth = model.with_aberrations(true_maps);
    std::vector<Exposure> exposures{{model.flat_command(), truth.normalized_intensity(model.flat_command())}};
    for (const auto& p : probes_below_obstruction(model.dm(), 0.20, 100e-9)) exposures.push_back({p, truth.normalized_intensity(p)});
    // both searches start from coefficients of 0.3 rms, far from the ideal model
    const Vector start = 0.3 * Vector(test::random_field(2 * dm.size(), 1, 5).real().matrix());
    const CalibrationOptions options{.max_iterations = 50, .refine_iterations = 4};
    SUBCASE("a coarse model that fits the images better than the model can (the truth's own optics) searches once") {
        ModelCalibration two_step(model, dm, options);
        two_step.search_first_on(ModelCalibration(truth, dm, {.max_iterations = 30}));
        two_step.set_coefficients(start);
        const CalibrationReport first = two_step.calibrate(exposures);
        CHECK(first.coarse_evaluations > 0);
        CHECK(first.coarse_kept);
        const CalibrationReport second = two_step.calibrate(exposures);
        CHECK(second.coarse_evaluations == 0);
        CHECK(second.stop.find("no coarse search") == 0);
    }
    SUBCASE("a coarse model of the same optics, whose maps the model refines further, searches again") {
        ModelCalibration two_step(model, dm, options);
        two_step.search_first_on(ModelCalibration(model, dm, {.max_iterations = 5}));
        two_step.set_coefficients(start);
        const CalibrationReport first = two_step.calibrate(exposures);
        CHECK(first.coarse_kept);
        CHECK(first.final_cost < first.initial_cost);
        const CalibrationReport second = two_step.calibrate(exposures);
        CHECK(second.coarse_evaluations > 0);
    }
}

TEST_CASE("calibration in single precision: the cost and gradient of double precision to float's rounding") {
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model();
    const auto truth = model.with_aberrations(sphere::paper_aberrations(bench, 3));
    const auto probes = probes_below_obstruction(model.dm(), 0.20, 400e-9);
    const CalibrationBasis basis = CalibrationBasis::finer_than(model.dm(), model.entrance_amplitude());
    const Vector at = 0.02 * Vector(test::random_field(2 * basis.size(), 1, 6).real().matrix());
    const CalibrationOptions single{.patch_propagation = CalibrationOptions::Patches::never, .single_precision = true},
        twice{.patch_propagation = CalibrationOptions::Patches::never};
    // float's 6e-8 on each product, summed over about a thousand terms: far below 1e-5 of the cost, and not zero
    const auto compare = [&](const auto& a, const auto& b, const std::vector<Exposure>& data) {
        Vector g_single, g_double;
        const double f_single = a.cost(data, at, &g_single), f_double = b.cost(data, at, &g_double);
        CHECK(f_single == doctest::Approx(f_double).epsilon(1e-5).scale(0));
        CHECK(f_single != f_double);
        CHECK((g_single - g_double).norm() < 1e-4 * g_double.norm());
    };
    std::vector<Exposure> exposures{{model.flat_command(), truth.normalized_intensity(model.flat_command())}};
    for (const auto& p : probes) exposures.push_back({p, truth.normalized_intensity(p)});
    SUBCASE("Lyot coronagraph") { compare(ModelCalibration(model, basis, single), ModelCalibration(model, basis, twice), exposures); }
    SUBCASE("vortex coronagraph (its own adjoint of the mask's transform)") {
        const OpticalModel<VortexCoronagraph> vortex(VortexCoronagraph(bench.pupil_grid, bench.detector, VortexMask(2), bench.lyot_stop),
                                                     bench.pupil, DeformableMirror(bench.pupil_grid, bench.dm), model.wavelength_m());
        const auto vortex_truth = vortex.with_aberrations(truth.aberrations());
        std::vector<Exposure> data{{vortex.flat_command(), vortex_truth.normalized_intensity(vortex.flat_command())}};
        for (const auto& p : probes) data.push_back({p, vortex_truth.normalized_intensity(p)});
        compare(ModelCalibration(vortex, basis, single), ModelCalibration(vortex, basis, twice), data);
    }
}

TEST_CASE("calibration cost: the analytic gradient matches central differences, for both priors") {
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model();
    const auto truth = model.with_aberrations(sphere::paper_aberrations(bench, 3));
    const auto probes = probes_below_obstruction(model.dm(), 0.20, 100e-9);
    std::vector<Exposure> exposures{{model.flat_command(), truth.normalized_intensity(model.flat_command())}};
    for (const auto& p : probes) exposures.push_back({p, truth.normalized_intensity(p)});
    for (const bool pixels : {false, true}) {
        CAPTURE(pixels);
        CalibrationOptions options{.prior = pixels ? CalibrationOptions::Prior::power_law : CalibrationOptions::Prior::white};
        const ModelCalibration calibration(model,
                                           pixels ? CalibrationBasis::pixels(bench.pupil_grid, model.entrance_amplitude())
                                                  : CalibrationBasis::finer_than(model.dm(), model.entrance_amplitude()),
                                           options);
        check_gradient(calibration, exposures, pixels ? 10 : 9);
    }
}

TEST_CASE("calibration: the probe exposures propagated as patches give the cost and gradient of whole propagations") {
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model();
    const auto truth = model.with_aberrations(sphere::paper_aberrations(bench, 4));
    const auto probes = probes_below_obstruction(model.dm(), 0.20, 400e-9);
    // the flat DM, its probes, a correction over the whole DM, the probes around it, and that command again
    Vector corrected = model.flat_command();
    for (int k : model.dm().active_actuators()) corrected(k) = 5e-9 * std::sin(0.37 * k);
    std::vector<Vector> commands{model.flat_command()};
    for (const auto& p : probes) commands.push_back(p);
    commands.push_back(corrected);
    for (const auto& p : probes) commands.push_back(corrected + p - model.flat_command());
    commands.push_back(corrected);
    std::vector<Exposure> exposures;
    for (const Vector& a : commands) exposures.push_back({a, truth.normalized_intensity(a)});
    const CalibrationBasis basis = CalibrationBasis::finer_than(model.dm(), model.entrance_amplitude());
    const Vector at = Vector::Constant(2 * basis.size(), 0.01);
    // each compared calibration searches for 2 iterations only: what is checked there is which exposures were patches
    const CalibrationOptions patches{.max_iterations = 2, .patch_propagation = CalibrationOptions::Patches::always},
        whole{.max_iterations = 2, .patch_propagation = CalibrationOptions::Patches::never};
    const auto compare = [&](const auto& with_patches, const auto& without, const std::vector<Exposure>& data) {
        Vector g_patches, g_whole;
        const double f_patches = with_patches.cost(data, at, &g_patches), f_whole = without.cost(data, at, &g_whole);
        CHECK(f_patches == doctest::Approx(f_whole).epsilon(1e-11).scale(0));
        CHECK((g_patches - g_whole).norm() < 1e-9 * g_whole.norm());
        // every exposure but the flat and the corrected command is a patch of one of them (the repeat too)
        auto a = with_patches;
        CHECK(a.calibrate(data).patch_exposures == static_cast<Eigen::Index>(data.size()) - 2);
        auto b = without;
        CHECK(b.calibrate(data).patch_exposures == 0);
    };
    SUBCASE("on the model's grid") {
        compare(ModelCalibration(model, basis, patches), ModelCalibration(model, basis, whole), exposures);
    }
    SUBCASE("on a registered detector") {
        const DetectorPlacement placement = DetectorPlacement::of(bench.detector).moved(0.3, -0.2, 0.01);
        const Registration registration =
            Registration::of(model, placement, Registration::coverable_region(model.focal_grid(), placement, placement.detector_grid(64, 64)));
        compare(ModelCalibration(model, basis, registration, patches), ModelCalibration(model, basis, registration, whole), exposures);
    }
    SUBCASE("over a band") {
        const Band band = Band::with_wavelengths(model.wavelength_m(), 0.2, 2, 4);
        const PolychromaticModel<LyotCoronagraph> ideal(model, band), band_truth(truth, band);
        compare(ModelCalibration(ideal, basis, patches), ModelCalibration(ideal, basis, whole), band_exposures(band_truth, commands));
    }
}

TEST_CASE("calibration recovers phase and log-amplitude maps with a flat spectrum from the loop's own images") {
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model();
    const Image& pupil = bench.pupil;
    // a flat spectrum from 1 to 10 cycles per pupil, unlike the generator's power law
    const Aberrations true_maps{.log_amplitude = random_sinusoids(bench.pupil_grid, pupil, 1.0, 10.0, 0.05, 21),
                                .phase = random_sinusoids(bench.pupil_grid, pupil, 1.0, 10.0, 0.25, 22)};
    const auto truth = model.with_aberrations(true_maps);
    SimulatedInstrument instrument(truth);
    const Region dh = test::small_half_dark_hole(bench.detector);
    PairwiseEstimator estimator(model, dh, probes_below_obstruction(model.dm(), 0.20, 400e-9));
    Efc<TruncatedSvd> controller(jacobian(model, dh, model.flat_command()), {300});
    Vector command = model.flat_command();
    const std::vector<Exposure> exposures = loop_exposures(instrument, estimator, controller, 2, command);
    REQUIRE(exposures.size() == 11);

    ModelCalibration calibration(model, CalibrationBasis::finer_than(model.dm(), model.entrance_amplitude()), {.max_iterations = 200});
    const CalibrationReport report = calibration.calibrate(exposures);
    CHECK(report.final_cost < 1e-3 * report.initial_cost);
    CHECK(report.exposures == 11);
    CHECK(report.data_points == 11 * 64 * 64);
    CHECK((report.aberrations.phase == calibration.model().aberrations().phase).all());
    // what the 64-pixel detector sees: 3 cycles (outside the mask) to 8 (inside its ±9 λ/D field)
    const MapComparison phase = compare_in_band(report.aberrations.phase, true_maps.phase, bench.pupil_grid, bench.lyot_stop, 3.0, 8.0);
    const MapComparison amplitude =
        compare_in_band(report.aberrations.log_amplitude, true_maps.log_amplitude, bench.pupil_grid, bench.lyot_stop, 3.0, 8.0);
    CAPTURE(phase.relative_error);
    CAPTURE(amplitude.relative_error);
    CHECK(phase.true_rms > 0.1);
    CHECK(phase.relative_error < 0.25);
    CHECK(amplitude.relative_error < 0.25);
    // the calibrated model's Jacobian and probe fields describe the bench: closer to the truth's than the ideal model's
    const auto relative = [](const Eigen::MatrixXcd& a, const Eigen::MatrixXcd& b) { return (a - b).norm() / b.norm(); };
    const Jacobian g_truth = jacobian(truth, dh, command);
    CHECK(relative(jacobian(calibration.model(), dh, command).matrix, g_truth.matrix) <
          0.25 * relative(jacobian(model, dh, command).matrix, g_truth.matrix));
}

TEST_CASE("the loop calibrates on schedule, keeps its exposures, and digs deeper than without calibration") {
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model();
    const auto truth = model.with_aberrations(sphere::paper_aberrations(bench, 4));
    const Region dh = test::small_half_dark_hole(bench.detector);
    const auto probes = probes_below_obstruction(model.dm(), 0.20, 400e-9);
    const Jacobian initial = jacobian(model, dh, model.flat_command());
    bool controller_kept_its_jacobian = false;
    const auto run = [&](bool calibrate, bool relinearize_controller = true) {
        SimulatedInstrument instrument(truth);
        PairwiseEstimator estimator(model, dh, probes, {.follow_dm = true});
        Efc<Tikhonov> controller(jacobian(model, dh, model.flat_command()), {3e-2});
        ModelCalibration calibration(model, CalibrationBasis::finer_than(model.dm(), model.entrance_amplitude()), {.max_iterations = 60});
        LoopOptions<Tikhonov> options{.iterations = 5, .jacobian = relinearization(calibration.model(), dh)};
        std::vector<std::size_t> kept;
        if (calibrate) {
            calibrate_with(options, calibration);
            options.calibration_relinearizes_controller = relinearize_controller;
            options.calibrate_every = 2;
            options.calibration_exposures = 12;
            options.checkpoint = [&](const LoopCheckpoint& state) { kept.push_back(state.exposures.size()); };
        }
        auto records = run_dark_hole_loop(instrument, estimator, controller, model.flat_command(), options);
        if (calibrate) {
            // the estimator's model holds the calibration's aberrations
            CHECK((estimator.model().aberrations().phase == calibration.model().aberrations().phase).all());
            // 1 image, then 5 per iteration, at most 12 kept
            CHECK(kept == std::vector<std::size_t>{1, 6, 11, 12, 12, 12});
        }
        controller_kept_its_jacobian = (controller.jacobian().matrix.array() == initial.matrix.array()).all();
        return records;
    };
    const auto plain = run(false);
    CHECK(controller_kept_its_jacobian);
    const auto calibrated = run(true);
    // each calibration gave the controller a Jacobian of the calibrated model
    CHECK(!controller_kept_its_jacobian);
    // or, told not to, only the estimator follows the calibration: the controller keeps its Jacobian, and the loop
    // still digs deeper than without calibration
    const auto estimator_only = run(true, false);
    CHECK(controller_kept_its_jacobian);
    CHECK(estimator_only.back().mean_normalized_intensity < 0.5 * plain.back().mean_normalized_intensity);
    std::vector<int> when;
    for (const auto& r : calibrated)
        if (r.calibrated) when.push_back(r.iteration);
    CHECK(when == std::vector<int>{1, 3});  // after 1, then every 2, never after the last (5)
    CHECK(calibrated[1].seconds_calibration > 0);
    CHECK(calibrated[1].calibration_iterations > 0);
    CHECK(calibrated[2].seconds_calibration == 0);
    const auto error = [&](const std::vector<IterationRecord>& records, int it) {
        return estimation_error(records[it].estimate, truth.detector_field(records[it - 1].command), dh).relative;
    };
    CAPTURE(error(plain, 2));
    CAPTURE(error(calibrated, 2));
    CHECK(error(calibrated, 2) < 0.5 * error(plain, 2));
    CHECK(calibrated.back().mean_normalized_intensity < 0.5 * plain.back().mean_normalized_intensity);
}

TEST_CASE("a calibrating loop resumed from its checkpoint file ends as one that never stopped") {
    const auto bench = test::small_sphere(sphere::Source::internal, 64, 48);  // the same state to keep, at half the cost
    const auto model = bench.aplc_model();
    const auto truth = model.with_aberrations(sphere::paper_aberrations(bench, 5));
    const Region dh = test::small_half_dark_hole(bench.detector);
    const auto probes = probes_below_obstruction(model.dm(), 0.20, 200e-9);
    const std::filesystem::path dir = test::scratch("resume_calibration");
    const auto fresh_run = [&](auto&& go) {
        SimulatedInstrument instrument(truth, {.peak_photons_per_second = 1e10, .seed = 3});
        PairwiseEstimator estimator(model, dh, probes, {.follow_dm = true, .adaptive = {.enabled = true, .reference = 1e-7}});
        Efc<Tikhonov> controller(jacobian(model, dh, model.flat_command()), {3e-2});
        ModelCalibration calibration(model, CalibrationBasis::finer_than(model.dm(), model.entrance_amplitude()), {.max_iterations = 15});
        LoopOptions<Tikhonov> options{.iterations = 4, .jacobian = relinearization(calibration.model(), dh)};
        calibrate_with(options, calibration);
        options.calibrate_every = 1;
        return go(instrument, estimator, controller, options);
    };
    const auto whole = fresh_run([&](auto& i, auto& e, auto& k, auto options) {
        options.checkpoint = [&](const LoopCheckpoint& state) {
            if (state.iteration() == 2) write_checkpoint(dir / "at_2.fits", state);
        };
        return run_dark_hole_loop(i, e, k, truth.flat_command(), options);
    });
    REQUIRE(whole.size() == 5);
    CHECK(whole.back().mean_normalized_intensity < 0.1 * whole.front().mean_normalized_intensity);
    CHECK(whole[2].calibrated);
    CHECK(whole[2].probe_scale < 1.0);  // adaptive probes shrank as the dark hole deepened
    const CheckpointFile file = read_checkpoint(dir / "at_2.fits");
    REQUIRE(file.state.calibration.has_value());
    CHECK(file.state.exposures.size() == 11);
    const auto resumed = fresh_run([&](auto& i, auto& e, auto& k, auto options) {
        // without the hook that restores it, a checkpoint's calibration is refused, not dropped; and the refusal
        // leaves the objects as they were, so that the resumption below still matches the run that never stopped
        auto without_restore = options;
        without_restore.restore_calibration = {};
        CHECK_THROWS_WITH_AS(resume_dark_hole_loop(i, e, k, file.state, without_restore), doctest::Contains("restore_calibration"), Error);
        return resume_dark_hole_loop(i, e, k, file.state, options);
    });
    REQUIRE(resumed.size() == whole.size());
    for (std::size_t i = 0; i < whole.size(); ++i) {
        CAPTURE(i);
        CHECK(resumed[i].command == whole[i].command);
        CHECK(resumed[i].mean_normalized_intensity == whole[i].mean_normalized_intensity);
        CHECK(resumed[i].calibrated == whole[i].calibrated);
        CHECK(resumed[i].calibration_cost == whole[i].calibration_cost);
        CHECK(resumed[i].probe_scale == whole[i].probe_scale);
    }
}

namespace {

/// The coefficients of `maps` on `CalibrationBasis::pixels(grid, support)` (β's then α's) and the default white
/// prior at them, ½·(Σβ²/σ_β² + Σα²/σ_α²) with σ_β = 0.5 rad and σ_α = 0.15 (a pixel function has unit rms).
std::pair<Vector, double> pixel_coefficients(const Image& support, const Aberrations& maps) {
    std::vector<double> beta, alpha;
    for (Eigen::Index c = 0; c < support.cols(); ++c)
        for (Eigen::Index r = 0; r < support.rows(); ++r)
            if (support(r, c) > 0) beta.push_back(maps.phase(r, c)), alpha.push_back(maps.log_amplitude(r, c));
    Vector coefficients(static_cast<Eigen::Index>(2 * beta.size()));
    double prior = 0;
    for (std::size_t j = 0; j < beta.size(); ++j) {
        coefficients(static_cast<Eigen::Index>(j)) = beta[j];
        coefficients(static_cast<Eigen::Index>(beta.size() + j)) = alpha[j];
        prior += 0.5 * (beta[j] * beta[j] / (0.5 * 0.5) + alpha[j] * alpha[j] / (0.15 * 0.15));
    }
    return {coefficients, prior};
}

}  // namespace

TEST_CASE("calibration over a band: the gradient through each wavelength's phase scale matches central differences") {
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model();
    const Aberrations true_maps = sphere::paper_aberrations(bench, 3);
    const Band band = Band::with_wavelengths(model.wavelength_m(), 0.2, 2, 4);
    const PolychromaticModel<LyotCoronagraph> ideal(model, band), truth(model.with_aberrations(true_maps), band);
    std::vector<Vector> commands{model.flat_command()};
    for (const auto& p : probes_below_obstruction(model.dm(), 0.20, 100e-9)) commands.push_back(p);
    const std::vector<Exposure> exposures = band_exposures(truth, commands);
    for (const SubBandFit fit : {SubBandFit::centre, SubBandFit::wavelengths}) {
        const ModelCalibration calibration(ideal, CalibrationBasis::finer_than(model.dm(), model.entrance_amplitude()), {}, std::nullopt, fit);
        CHECK(calibration.camera_count() == 2);
        check_gradient(calibration, exposures, fit == SubBandFit::centre ? 11 : 12);
        // with every wavelength modelled, the true maps fit the images exactly: at them the cost is the white prior's
        // alone, ½·(Σβ²/σ_β² + Σα²/σ_α²) per data point (one pixel-basis coefficient per pupil pixel, of unit rms)
        if (fit == SubBandFit::wavelengths) {
            const Image& support = model.entrance_amplitude();
            const ModelCalibration exact(ideal, CalibrationBasis::pixels(bench.pupil_grid, support), {}, std::nullopt, fit);
            const auto [coefficients, prior] = pixel_coefficients(support, true_maps);
            const double data_points = static_cast<double>(exposures.size() * 2) * 64 * 64;
            CHECK(exact.cost(exposures, coefficients) == doctest::Approx(prior / data_points).epsilon(1e-9).scale(0));
        }
    }
}

TEST_CASE("calibration over a band: one wavelength is the monochromatic calibration bit for bit") {
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model();
    const auto truth = model.with_aberrations(sphere::paper_aberrations(bench, 6));
    const PolychromaticModel<LyotCoronagraph> mono_band(model, Band::monochromatic(model.wavelength_m()));
    std::vector<Exposure> exposures;
    for (const Vector& a : {model.flat_command(), Vector(probes_below_obstruction(model.dm(), 0.20, 100e-9).front())}) {
        const Image image = truth.normalized_intensity(a);
        exposures.push_back({a, image, {image}});
    }
    const CalibrationBasis basis = CalibrationBasis::finer_than(model.dm(), model.entrance_amplitude());
    ModelCalibration mono(model, basis, {.max_iterations = 5}), band(mono_band, basis, {.max_iterations = 5});
    Vector at = Vector::Constant(mono.coefficients().size(), 0.01), g_mono, g_band;
    CHECK(mono.cost(exposures, at, &g_mono) == band.cost(exposures, at, &g_band));
    CHECK(g_mono == g_band);
    const CalibrationReport a = mono.calibrate(exposures), b = band.calibrate(exposures);
    CHECK(a.coefficients == b.coefficients);
    CHECK((band.band_model().sub_band_model(0).aberrations().phase == mono.model().aberrations().phase).all());
}

namespace {

/// The bench's truth over `band` built wavelength by wavelength without `at_wavelength` (`aplc_model_by_hand`), its
/// exposures summed as a camera per sub-band takes them (each sample's share of its sub-band's light).
std::vector<Exposure> hand_built_band_exposures(const sphere::Bench& bench, const Band& band, const Aberrations& maps,
                                                const std::vector<Vector>& commands) {
    std::vector<std::vector<OpticalModel<LyotCoronagraph>>> models(band.sub_bands().size());
    for (std::size_t b = 0; b < band.sub_bands().size(); ++b)
        for (const SpectralSample& s : band.sub_bands()[b].samples) models[b].push_back(test::aplc_model_by_hand(bench, s.wavelength_m, maps));
    std::vector<Exposure> out;
    for (const Vector& a : commands) {
        std::vector<Image> sub_bands;
        for (std::size_t b = 0; b < models.size(); ++b) {
            const SubBand& sub = band.sub_bands()[b];
            Image sum = Image::Zero(bench.detector.rows(), bench.detector.cols());
            for (std::size_t k = 0; k < models[b].size(); ++k) sum += sub.samples[k].weight / sub.weight() * models[b][k].normalized_intensity(a);
            sub_bands.push_back(sum);
        }
        out.push_back({a, weighted_by_sub_band(band, sub_bands), std::move(sub_bands)});
    }
    return out;
}

}  // namespace

TEST_CASE("calibration over a band recovers the maps at the reference wavelength from sub-band images of a truth built by hand") {
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model();
    const Image& pupil = bench.pupil;
    const Aberrations true_maps{.log_amplitude = random_sinusoids(bench.pupil_grid, pupil, 1.0, 8.0, 0.05, 31),
                                .phase = random_sinusoids(bench.pupil_grid, pupil, 1.0, 8.0, 0.25, 32)};
    // a 20 % band whose three sub-bands' phases differ by 20 % from each other: one set of maps fits all three only
    // if each sub-band sees them scaled by λ₀/λ. The truth scales them here, not through `at_wavelength`, so a wrong
    // scaling in the library fails this test instead of being shared by truth and model.
    const Band band = Band::with_wavelengths(model.wavelength_m(), 0.2, 3, 3);
    const PolychromaticModel<LyotCoronagraph> ideal(model, band);
    std::vector<Vector> commands{model.flat_command()};
    for (const auto& p : probes_below_obstruction(model.dm(), 0.20, 400e-9))
        for (const double sign : {1.0, -1.0}) commands.push_back(sign * p);
    const std::vector<Exposure> exposures = hand_built_band_exposures(bench, band, true_maps, commands);
    // the hand-built truth is the library's PolychromaticModel of the same maps, to rounding
    const PolychromaticModel<LyotCoronagraph> library_truth(model.with_aberrations(true_maps), band);
    CHECK(test::relative_max_difference(library_truth.sub_band_intensity(commands[1], 2), exposures[1].sub_band_images[2]) < 1e-12);
    ModelCalibration calibration(ideal, CalibrationBasis::finer_than(model.dm(), model.entrance_amplitude()), {.max_iterations = 150});
    const CalibrationReport report = calibration.calibrate(exposures);
    CHECK(report.data_points == 5 * 3 * 64 * 64);
    CHECK(report.final_cost < 1e-3 * report.initial_cost);
    const MapComparison phase = compare_in_band(report.aberrations.phase, true_maps.phase, bench.pupil_grid, bench.lyot_stop, 3.0, 8.0);
    const MapComparison amplitude =
        compare_in_band(report.aberrations.log_amplitude, true_maps.log_amplitude, bench.pupil_grid, bench.lyot_stop, 3.0, 8.0);
    MESSAGE("band calibration against the hand-built truth: phase ", phase.relative_error, ", log-amplitude ", amplitude.relative_error);
    CHECK(phase.relative_error < 0.1);       // measured 0.024
    CHECK(amplitude.relative_error < 0.2);   // measured 0.075
    // the believed band follows: each sub-band's model holds the fitted maps scaled by λ₀ over its centre
    for (std::size_t b = 0; b < 3; ++b) {
        const Image expected = report.aberrations.phase * (model.wavelength_m() / band.sub_bands()[b].center_m);
        CHECK((calibration.band_model().sub_band_model(b).aberrations().phase - expected).abs().maxCoeff() <= 1e-15 * expected.abs().maxCoeff());
        CHECK((calibration.band_model().sub_band_model(b).aberrations().log_amplitude - report.aberrations.log_amplitude).abs().maxCoeff() == 0.0);
    }
    // exposures without their sub-band images are refused by name
    std::vector<Exposure> broadband = exposures;
    for (Exposure& e : broadband) e.sub_band_images.clear();
    CHECK_THROWS_WITH_AS(calibration.calibrate(broadband), doctest::Contains("sub_band_images"), Error);
}

TEST_CASE("a calibrating loop over a band keeps each exposure's sub-band images, through its checkpoint, and calibrates every sub-band's model") {
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model();
    const Band band = Band::with_wavelengths(model.wavelength_m(), 0.1, 2, 4);
    const PolychromaticModel<LyotCoronagraph> ideal(model, band), truth(model.with_aberrations(sphere::paper_aberrations(bench, 7)), band);
    const Region dh = test::small_half_dark_hole(bench.detector);
    const std::vector<double> weights = sub_band_weights(band);
    BroadbandInstrument instrument(truth, BandCamera::per_sub_band);
    BandPairwiseEstimator estimator(ideal, dh, probes_below_obstruction(model.dm(), 0.20, 200e-9), {.follow_dm = true});
    Efc<Tikhonov> controller(band_jacobian(ideal, dh, model.flat_command(), weights), {3e-2});
    ModelCalibration calibration(ideal, CalibrationBasis::finer_than(model.dm(), model.entrance_amplitude()), {.max_iterations = 20});
    LoopOptions<Tikhonov> options{.iterations = 2, .jacobian = band_relinearization(calibration.band_model(), dh, weights)};
    calibrate_with(options, calibration);
    const std::filesystem::path dir = test::scratch("band_calibration");
    options.checkpoint = [&](const LoopCheckpoint& state) {
        if (state.iteration() == 1) write_checkpoint(dir / "at_1.fits", state);
    };
    const auto records = run_dark_hole_loop(instrument, estimator, controller, model.flat_command(), options);
    CHECK(records[1].calibrated);
    const CheckpointFile file = read_checkpoint(dir / "at_1.fits");
    REQUIRE(file.state.exposures.size() == 6);  // the first image, 4 probe images, the corrected image
    for (const Exposure& e : file.state.exposures) {
        REQUIRE(e.sub_band_images.size() == 2);
        // each exposure's image is its sub-band images weighted by their light, as the instrument sums them
        CHECK((weighted_by_sub_band(band, e.sub_band_images) - e.image).abs().maxCoeff() <= 1e-15 * e.image.abs().maxCoeff());
    }
    // the probe images are the instrument's sub-band images of the probe commands (noiseless)
    const Exposure& probe = file.state.exposures[1];
    CHECK((probe.sub_band_images[1] - truth.sub_band_intensity(probe.command, 1)).abs().maxCoeff() <= 1e-15);
    // the estimator's sub-band models hold the calibrated maps, each at its sub-band's centre
    for (std::size_t b = 0; b < 2; ++b)
        CHECK((estimator.sub_band(b).model().aberrations().phase - calibration.band_model().sub_band_model(b).aberrations().phase).abs().maxCoeff() <=
              1e-15);
    // and those maps are the truth's, more than the ideal model's zeros are
    const MapComparison phase = compare_in_band(calibration.model().aberrations().phase, truth.reference().aberrations().phase, bench.pupil_grid,
                                                bench.lyot_stop, 3.0, 8.0);
    MESSAGE("calibrating loop over a band: the phase ", phase.relative_error, " of the truth's rms wrong");
    CHECK(phase.relative_error < 0.6);  // measured 0.41 (20 L-BFGS iterations on 6 images)
}

TEST_CASE("calibration with a DM out of the pupil: the propagations' adjoints, the gradient, and the truth's images fitted exactly") {
    constexpr double distance_m = 0.6, beam_m = 0.04;
    const auto bench = sphere::bench({.pupil_pixels = 96, .detector_pixels = 64,
                                      .pupil_grid_pixels = sphere::pupil_grid_for_second_dm(96, distance_m, beam_m, sphere::wavelength_m)});
    const auto model = bench.two_dm_model(distance_m, beam_m);
    REQUIRE(!model.dms_in_pupil());
    const int n = bench.pupil_grid.size();
    // <P u, v> = <u, P* v> for a Fresnel step, and for the whole way through the DMs' planes
    const FresnelPropagator step(bench.pupil_grid, beam_m, sphere::wavelength_m, distance_m);
    const Field u = test::random_field(n, n, 41), v = test::random_field(n, n, 42);
    const Complex lhs = inner(step(u), v), rhs = inner(u, step.adjoint(v));
    CHECK(std::abs(lhs - rhs) <= 1e-12 * std::abs(lhs));
    Vector command = model.flat_command();
    for (int k : model.active_actuators()) command(k) = 15e-9 * std::sin(0.37 * k) + 5e-9 * std::cos(0.11 * k);
    const DmPlaneFields through = model.dm_plane_fields(command);
    const Complex lhs_dms = inner(model.through_dms(u, through.phase_factor), v), rhs_dms = inner(u, model.through_dms_adjoint(v, through.phase_factor));
    CHECK(std::abs(lhs_dms - rhs_dms) <= 1e-12 * std::abs(lhs_dms));
    CHECK((model.through_dms(model.aberrated_field(), through.phase_factor) - model.entrance_field(command)).abs().maxCoeff() == 0.0);

    const Aberrations true_maps = sphere::paper_aberrations(bench, 8);
    const auto truth = model.with_aberrations(true_maps);
    std::vector<Exposure> exposures;
    for (const double scale : {0.0, 1.0, -1.0}) exposures.push_back({scale * command, truth.normalized_intensity(scale * command)});
    const Image& support = model.amplitude_before_dms();
    check_gradient(ModelCalibration(model, CalibrationBasis::finer_than(model.dm(), support)), exposures, 13);
    // on a basis of pupil pixels the true maps are a point of it, where the images' misfit vanishes: the cost is the
    // white prior's alone
    const ModelCalibration exact(model, CalibrationBasis::pixels(bench.pupil_grid, support));
    const auto [coefficients, prior] = pixel_coefficients(support, true_maps);
    CHECK(exact.cost(exposures, coefficients) == doctest::Approx(prior / (3.0 * 64 * 64)).epsilon(1e-9).scale(0));
}

TEST_CASE("adaptive probes: heights follow sqrt(mean x reference), bounded, and stay put when off") {
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model();
    const Region dh = test::small_half_dark_hole(bench.detector);
    const auto probes = probes_below_obstruction(model.dm(), 0.20, 20e-9);
    PairwiseEstimator fixed(model, dh, probes);
    fixed.follow_intensity(1e-9);
    CHECK(fixed.probe_scale() == 1.0);
    PairwiseEstimator adaptive(model, dh, probes, {.adaptive = {.enabled = true, .reference = 1e-5, .min_scale = 0.05, .max_scale = 1.0}});
    const double nominal = adaptive.probe_fields().cwiseAbs2().mean();
    // a 20 nm poke is a small phase (0.15 rad): its intensity scales as the height squared
    const double mean = 1e-10, target = std::sqrt(mean * 1e-5);
    adaptive.follow_intensity(mean);
    const double expected = std::sqrt(target / nominal);
    REQUIRE(expected > 0.05);
    REQUIRE(expected < 1.0);
    CHECK(adaptive.probe_scale() == doctest::Approx(expected).scale(0));
    CHECK(adaptive.probes()[0].cwiseAbs().maxCoeff() == doctest::Approx(expected * 20e-9).scale(0));
    CHECK(adaptive.probe_fields().cwiseAbs2().mean() == doctest::Approx(target).epsilon(0.01).scale(0));
    adaptive.follow_intensity(1e-20);
    CHECK(adaptive.probe_scale() == 0.05);
    adaptive.follow_intensity(1.0);
    CHECK(adaptive.probe_scale() == 1.0);
    CHECK_THROWS_WITH_AS(PairwiseEstimator(model, dh, probes, {.adaptive = {.enabled = true, .min_scale = 2.0, .max_scale = 1.0}}),
                         doctest::Contains("AdaptiveProbes min_scale"), Error);
}

TEST_CASE("band_pass is the padded FFT's filter, and comparisons in a band see only that band") {
    const PupilGrid grid(64, 1.0);
    const Image aperture = circular_aperture(grid);
    const Image map = test::random_field(64, 64, 11).real() + 3.0;
    const Image kept = band_pass(map, grid, aperture, 3.0, 15.0);
    // the independent computation: the map less its piston, through the aperture, padded to 128, filtered by
    // Eigen's FFT (bin k at k/2 cycles per D), back
    const double piston = (map * aperture).sum() / aperture.sum();
    Field spectrum = test::fft2(((map - piston) * aperture).cast<Complex>(), 128);
    for (int c = 0; c < 128; ++c)
        for (int r = 0; r < 128; ++r) {
            const double fy = 0.5 * (r < 64 ? r : r - 128), fx = 0.5 * (c < 64 ? c : c - 128), f = std::hypot(fx, fy);
            if (f < 3.0 || f > 15.0) spectrum(r, c) = 0;
        }
    const Image expected = test::fft2(spectrum, 128, true).topLeftCorner(64, 64).real();
    CHECK((kept - expected).abs().maxCoeff() < 1e-12 * expected.abs().maxCoeff());
    CHECK(std::abs((kept * aperture).sum()) < 0.05 * aperture_rms(kept, aperture) * aperture.sum());  // no piston left to speak of
    const MapComparison same = compare_in_band(map, map, grid, aperture, 3.0, 15.0);
    CHECK(same.error_rms == 0.0);
    CHECK(same.true_rms == doctest::Approx(aperture_rms(kept, aperture)).scale(0));
    // a change at 25 cycles, far beyond the band, barely counts; the same change at 8 cycles counts whole
    const Image x = grid.x();
    const MapComparison far = compare_in_band(map + 0.3 * (2 * pi * 25.0 * x).cos(), map, grid, aperture, 3.0, 15.0);
    const MapComparison inside = compare_in_band(map + 0.3 * (2 * pi * 8.0 * x).cos(), map, grid, aperture, 3.0, 15.0);
    CHECK(far.error_rms < 0.1 * inside.error_rms);
    CHECK(inside.error_rms == doctest::Approx(0.3 / std::sqrt(2.0)).epsilon(0.05).scale(0));
    CHECK_THROWS_WITH_AS(band_pass(map, grid, aperture, 15.0, 3.0), doctest::Contains("band_pass f_min/f_max"), Error);
    CHECK_THROWS_WITH_AS(band_pass(map, grid, aperture, 3.0, 40.0), doctest::Contains("Nyquist"), Error);
}

TEST_CASE("model calibration rejects bad input with a message naming the argument") {
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model();
    const CalibrationBasis basis = CalibrationBasis::influence_functions(model.dm(), model.entrance_amplitude());
    const auto other = test::small_sphere(sphere::Source::internal, 64, 32);
    CHECK_THROWS_WITH_AS(ModelCalibration(model, CalibrationBasis::influence_functions(other.aplc_model().dm(), other.pupil)),
                         doctest::Contains("ModelCalibration basis"), Error);
    CHECK_THROWS_WITH_AS(ModelCalibration(model, basis, {.phase_rms_rad = 0}), doctest::Contains("phase_rms_rad"), Error);
    CHECK_THROWS_WITH_AS(ModelCalibration(model, basis, {.log_amplitude_rms = 1e-300}), doctest::Contains("log_amplitude_rms"), Error);
    CHECK_THROWS_WITH_AS(ModelCalibration(model, basis, {.peak_photons = -1}), doctest::Contains("peak_photons"), Error);
    CHECK_THROWS_WITH_AS(ModelCalibration(model, basis, {.max_iterations = 0}), doctest::Contains("max_iterations"), Error);
    CHECK_THROWS_WITH_AS(ModelCalibration(model, basis, {.bad_pixels = BoolMap::Constant(3, 3, false)}), doctest::Contains("bad_pixels"), Error);
    CHECK_THROWS_WITH_AS(ModelCalibration(model, basis, {}, Region(other.detector, BoolMap::Constant(32, 32, true))),
                         doctest::Contains("fit_region"), Error);
    ModelCalibration calibration(model, basis);
    CHECK_THROWS_WITH_AS(calibration.calibrate({}), doctest::Contains("exposures"), Error);
    CHECK_THROWS_WITH_AS(calibration.calibrate({{model.flat_command(), Image::Zero(5, 5)}}), doctest::Contains("exposure image"), Error);
    CHECK_THROWS_WITH_AS(calibration.calibrate({{Vector::Zero(3), Image::Zero(64, 64)}}), doctest::Contains("exposure command"), Error);
    const Image all_nan = Image::Constant(64, 64, std::nan(""));
    CHECK_THROWS_WITH_AS(calibration.calibrate({{model.flat_command(), all_nan}}), doctest::Contains("usable pixels"), Error);
    Vector bad = calibration.coefficients();
    bad(0) = std::nan("");
    CHECK_THROWS_WITH_AS(calibration.set_coefficients(bad), doctest::Contains("ModelCalibration coefficients"), Error);
    CHECK_THROWS_WITH_AS(calibration.set_coefficients(Vector::Zero(4)), doctest::Contains("ModelCalibration coefficients"), Error);
    CHECK_THROWS_WITH_AS(CalibrationBasis::finer_than(model.dm(), model.entrance_amplitude(), 0), doctest::Contains("refinement"), Error);
    CHECK_THROWS_WITH_AS(CalibrationBasis::gaussian_grid(bench.pupil_grid, model.entrance_amplitude(), 1), doctest::Contains("across"), Error);
    CHECK_THROWS_WITH_AS(CalibrationBasis::pixels(bench.pupil_grid, Image::Zero(96, 96)), doctest::Contains("support"), Error);
    // a loop told to calibrate needs a Jacobian hook (of the calibrated model) and a sensible schedule
    const Region dh = test::small_half_dark_hole(bench.detector);
    SimulatedInstrument instrument(model);
    PerfectEstimator estimator(dh);
    Efc<TruncatedSvd> efc(jacobian(model, dh, model.flat_command()), {50});
    LoopOptions<TruncatedSvd> options{.iterations = 2};
    calibrate_with(options, calibration);
    CHECK_THROWS_WITH_AS(run_dark_hole_loop(instrument, estimator, efc, model.flat_command(), options), doctest::Contains("jacobian"), Error);
    options.jacobian = relinearization(calibration.model(), dh);
    options.calibrate_after = 0;
    CHECK_THROWS_WITH_AS(run_dark_hole_loop(instrument, estimator, efc, model.flat_command(), options), doctest::Contains("calibrate_after"), Error);
}

TEST_CASE("the calibration's option names read back as their enumerators, and a name of none as nothing") {
    for (std::size_t i = 0; i < patch_propagation_names.size(); ++i) {
        const auto p = static_cast<CalibrationOptions::Patches>(i);
        CHECK(enum_named<CalibrationOptions::Patches>(patch_propagation_names, name_of(patch_propagation_names, p)) == p);
    }
    CHECK(name_of(patch_propagation_names, CalibrationOptions::Patches::never) == "never");
    CHECK(name_of(sub_band_fit_names, SubBandFit::wavelengths) == "wavelengths");
    CHECK(enum_named<SubBandFit>(sub_band_fit_names, "centre") == SubBandFit::centre);
    CHECK_FALSE(enum_named<SubBandFit>(sub_band_fit_names, "center").has_value());
    CHECK_FALSE(enum_named<CalibrationOptions::Patches>(patch_propagation_names, "").has_value());
}

TEST_CASE("calibration over a band on a registered detector: the gradient, and the truth's images fitted at the true maps") {
    const auto bench = test::small_sphere(sphere::Source::internal, 96, 64);
    const auto model = bench.aplc_model();
    const DetectorPlacement placement = DetectorPlacement::of(bench.detector).moved(0.3, -0.2, 0.5 * pi / 180);
    const Band band = Band::uniform(model.wavelength_m(), 0.10, 3);
    const PolychromaticModel<LyotCoronagraph> ideal(model, band);
    const FocalGrid detector = placement.detector_grid(64, 64);
    const Region covered = half_dark_hole(detector, Side::right, 2.85, 4.5, 12.0);
    const std::vector<Registration> registrations = sub_band_registrations(ideal, placement, covered);
    // the truth on the placed detector, each wavelength through its own exact transform
    const Aberrations true_maps = sphere::paper_aberrations(bench, 4);
    const PolychromaticModel<PlacedDetector<LyotCoronagraph>> truth(on_placed_detector(model.with_aberrations(true_maps), placement, 64, 64), band);
    std::vector<Exposure> exposures;
    std::vector<Vector> commands{model.flat_command()};
    for (const auto& p : probes_below_obstruction(model.dm(), 0.20, 100e-9)) commands.push_back(p);
    for (const Vector& a : commands) {
        std::vector<Image> sub_bands = truth.sub_band_intensities(a);
        exposures.push_back({a, weighted_by_sub_band(band, sub_bands), std::move(sub_bands)});
    }
    const ModelCalibration calibration(ideal, registrations, CalibrationBasis::finer_than(model.dm(), model.entrance_amplitude()));
    CHECK(calibration.camera_count() == 3);
    CHECK(calibration.image_grid().pixels_per_lambda_d() == doctest::Approx(detector.pixels_per_lambda_d()).epsilon(1e-14).scale(0));
    CHECK(calibration.image_grid().center_x() == doctest::Approx(detector.center_x()).epsilon(1e-14).scale(1));
    check_gradient(calibration, exposures, 14);
    // at the true maps (a point of the pixel basis) what is left beside the prior is the resampling's error: a
    // millionth of the misfit of the ideal model, and far below what the detector's pixels read unregistered leave
    const Image& support = model.entrance_amplitude();
    const CalibrationBasis pixels = CalibrationBasis::pixels(bench.pupil_grid, support);
    const ModelCalibration exact(ideal, registrations, pixels);
    const auto [coefficients, prior] = pixel_coefficients(support, true_maps);
    const double data_points = static_cast<double>(exposures.size() * 3 * covered.count());
    const double at_truth = exact.cost(exposures, coefficients) - prior / data_points, at_ideal = exact.cost(exposures, Vector::Zero(coefficients.size()));
    const ModelCalibration unregistered(ideal, pixels, {}, covered.on(model.focal_grid()));
    const double misread = unregistered.cost(exposures, coefficients) - prior / data_points;
    MESSAGE("misfit at the true maps: ", at_truth, " registered, ", misread, " unregistered; at the ideal model ", at_ideal);
    CHECK(std::abs(at_truth) < 1e-6 * at_ideal);
    CHECK(misread > 1e4 * std::abs(at_truth));
    // registrations of other sub-bands, or of another dark hole, are refused by name
    std::vector<Registration> swapped = registrations;
    std::swap(swapped[0], swapped[2]);
    CHECK_THROWS_WITH_AS(ModelCalibration(ideal, swapped, pixels), doctest::Contains("ModelCalibration registrations"), Error);
    std::vector<Registration> other = registrations;
    other[1] = sub_band_registrations(ideal, placement, covered & rectangle(detector, 3, 6, -3, 3))[1];
    CHECK_THROWS_WITH_AS(ModelCalibration(ideal, other, pixels), doctest::Contains("ModelCalibration registrations"), Error);
}
