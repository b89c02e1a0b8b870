#include <doctest/doctest.h>

#include <limits>
#include <random>

#include "darkhole/darkhole.hpp"
#include "darkhole/io/checkpoint.hpp"
#include "sphere_fixture.hpp"
#include "test_support.hpp"

using namespace darkhole;

namespace {
/// A minimal instrument for the concept: a fixed model, counting the images it gives.
struct CountingInstrument {
    const OpticalModel<LyotCoronagraph>* model;
    int images = 0;
    Image image(const Vector& command) {
        ++images;
        return model->normalized_intensity(command);
    }
    [[nodiscard]] const FocalGrid& focal_grid() const { return model->focal_grid(); }
};
static_assert(Instrument<CountingInstrument>);
static_assert(!FieldInstrument<CountingInstrument>);
static_assert(FieldInstrument<SimulatedInstrument<LyotCoronagraph>>);
static_assert(Controller<Efc<TruncatedSvd>>);
static_assert(Controller<Efc<Tikhonov>>);
static_assert(EstimatorFor<PairwiseEstimator<LyotCoronagraph>, CountingInstrument>);
static_assert(EstimatorFor<PerfectEstimator, SimulatedInstrument<LyotCoronagraph>>);
}  // namespace

TEST_CASE("the loop takes 2k + 1 images per iteration, re-linearises on schedule, and digs the dark hole") {
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model();
    const auto truth = model.with_aberrations(sphere::paper_aberrations(bench, 6));
    const Region dh = test::small_half_dark_hole(bench.detector);
    CountingInstrument instrument{&truth};
    PairwiseEstimator estimator(model, dh, probes_below_obstruction(model.dm(), 0.20, 50e-9, 3));
    Efc<Tikhonov> efc(jacobian(model, dh, model.flat_command()), {3e-2});
    int jacobians = 0;
    std::vector<int> alphas_seen;
    LoopOptions<Tikhonov> options{.iterations = 5, .relinearize_every = 2,
                                  .jacobian = [&](const Vector& c) { ++jacobians; return jacobian(model, dh, c); },
                                  .regularization = [&](int it) -> std::optional<Tikhonov> {
                                      alphas_seen.push_back(it);
                                      return it == 3 ? std::optional<Tikhonov>(Tikhonov{1e-2}) : std::nullopt;
                                  }};
    std::vector<int> observed;
    const auto records = run_dark_hole_loop(instrument, estimator, efc, model.flat_command(), options,
                                            [&](const IterationRecord& r) { observed.push_back(r.iteration); });
    REQUIRE(records.size() == 6);
    CHECK(observed == std::vector<int>{0, 1, 2, 3, 4, 5});
    CHECK(instrument.images == 1 + 5 * (2 * 3 + 1));
    CHECK(jacobians == 2);  // before iterations 3 and 5
    CHECK(records[3].relinearized);
    CHECK(!records[2].relinearized);
    CHECK(alphas_seen.size() == 5);
    CHECK(efc.regularization().alpha == doctest::Approx(1e-2).scale(0));
    CHECK(records.back().mean_normalized_intensity < 0.1 * records.front().mean_normalized_intensity);
    CHECK(records[1].estimate.field.size() == dh.count());
    CHECK(records[1].valid_pixels == records[1].estimate.valid_count());
    // the record's command is the one that made the record's image
    CHECK((truth.normalized_intensity(records[4].command) - records[4].image).abs().maxCoeff() < 1e-12 * records[4].image.maxCoeff());
}

TEST_CASE("a calibration and a re-linearisation on the same command compute one Jacobian, not two") {
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model();
    const auto truth = model.with_aberrations(sphere::paper_aberrations(bench, 6));
    const Region dh = test::small_half_dark_hole(bench.detector);
    const Jacobian g = jacobian(model, dh, model.flat_command());
    std::vector<Vector> linearized_at;
    int calibrations = 0;
    LoopOptions<Tikhonov> options{.iterations = 4, .relinearize_every = 1,
                                  .jacobian = [&](const Vector& c) { linearized_at.push_back(c); return g; }};
    // a calibration that learns nothing: what counts here is when the loop asks for Jacobians
    options.calibrate = [&](const std::vector<Exposure>&) {
        ++calibrations;
        CalibrationReport report;
        report.aberrations = model.aberrations();
        return report;
    };
    options.calibrate_every = 2;  // after iterations 1 and 3; re-linearisations due before iterations 2, 3 and 4
    SimulatedInstrument instrument(truth);
    PerfectEstimator estimator(dh);
    Efc<Tikhonov> efc(g, {3e-2});
    const auto records = run_dark_hole_loop(instrument, estimator, efc, model.flat_command(), options);
    CHECK(calibrations == 2);
    // after iteration 1's calibration, iteration 2 is already linearised; iteration 3 is re-linearised around its
    // own command, and iteration 3's calibration leaves iteration 4 nothing to do
    REQUIRE(linearized_at.size() == 3);
    CHECK(linearized_at[0] == records[1].command);
    CHECK(linearized_at[1] == records[2].command);
    CHECK(linearized_at[2] == records[3].command);
    for (int it = 2; it <= 4; ++it) CHECK(records[static_cast<std::size_t>(it)].relinearized);
    CHECK(records[1].calibrated);
    CHECK(records[3].calibrated);
}

TEST_CASE("RelaxAndBump: α₀, halved each iteration down to its floor, back to α₀ every bump_every iterations") {
    // the schedule written out by hand from the rule, iterations 1 to 11
    const RelaxAndBump schedule{.alpha0 = 1e-2, .floor = 0.25, .bump_every = 5};
    const std::vector<double> expected = {1e-2, 5e-3, 2.5e-3, 2.5e-3, 1e-2, 1e-2, 5e-3, 2.5e-3, 2.5e-3, 1e-2, 1e-2};
    for (std::size_t k = 0; k < expected.size(); ++k) {
        const auto t = schedule(static_cast<int>(k) + 1);
        REQUIRE(t.has_value());
        CAPTURE(k + 1);
        CHECK(t->alpha == doctest::Approx(expected[k]).epsilon(1e-15).scale(0));
    }
    const RelaxAndBump deep{.alpha0 = 3e-2, .floor = 0.1, .bump_every = 6};  // halvings reach 3e-2/8 before the floor
    const std::vector<double> deep_expected = {3e-2, 1.5e-2, 7.5e-3, 3.75e-3, 3e-3, 3e-2};
    for (std::size_t k = 0; k < deep_expected.size(); ++k) CHECK(deep(static_cast<int>(k) + 1)->alpha == doctest::Approx(deep_expected[k]).epsilon(1e-15).scale(0));
    CHECK_THROWS_WITH_AS((void)RelaxAndBump{.alpha0 = 0.0}(1), doctest::Contains("RelaxAndBump alpha0"), Error);
    CHECK_THROWS_WITH_AS((void)RelaxAndBump{.floor = 1.5}(1), doctest::Contains("RelaxAndBump floor"), Error);
    CHECK_THROWS_WITH_AS((void)RelaxAndBump{.bump_every = 0}(1), doctest::Contains("RelaxAndBump bump_every"), Error);
}

TEST_CASE("the loop rejects inconsistent options") {
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model();
    const Region dh = test::small_half_dark_hole(bench.detector);
    SimulatedInstrument instrument(model);
    PerfectEstimator estimator(dh);
    Efc<TruncatedSvd> efc(jacobian(model, dh, model.flat_command()), {50});
    CHECK_THROWS_WITH_AS(run_dark_hole_loop(instrument, estimator, efc, model.flat_command(), LoopOptions<TruncatedSvd>{.iterations = -1}),
                         doctest::Contains("iterations"), Error);
    CHECK_THROWS_WITH_AS(run_dark_hole_loop(instrument, estimator, efc, model.flat_command(),
                                            LoopOptions<TruncatedSvd>{.iterations = 2, .relinearize_every = 1}),
                         doctest::Contains("jacobian"), Error);
    CHECK_THROWS_WITH_AS(run_dark_hole_loop(instrument, estimator, efc, model.flat_command(), LoopOptions<TruncatedSvd>{.model_steps = 0}),
                         doctest::Contains("model_steps"), Error);
    CHECK_THROWS_WITH_AS(run_dark_hole_loop(instrument, estimator, efc, model.flat_command(), LoopOptions<TruncatedSvd>{.model_steps = 3}),
                         doctest::Contains("model_field"), Error);
    Vector bad = model.flat_command();
    bad(0) = std::nan("");
    CHECK_THROWS_WITH_AS(run_dark_hole_loop(instrument, estimator, efc, bad, LoopOptions<TruncatedSvd>{}), doctest::Contains("command"), Error);
}

TEST_CASE("with model_steps the loop corrects through the model: its command is Efc::correct_through's on the same estimate") {
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model();
    const auto truth = model.with_aberrations(sphere::paper_aberrations(bench, 6));
    const Region dh = test::small_half_dark_hole(bench.detector);
    SimulatedInstrument instrument(truth);
    PerfectEstimator estimator(dh);
    const Jacobian g = jacobian(truth, dh, truth.flat_command());
    Efc<Tikhonov> efc(g, {3e-3}, {.gain = 1.0});
    int fields = 0;
    const auto field = model_field(truth, dh);
    LoopOptions<Tikhonov> options{.iterations = 1, .model_steps = 4};
    options.model_field = [&](const Vector& c) {
        ++fields;
        return field(c);
    };
    const auto records = run_dark_hole_loop(instrument, estimator, efc, truth.flat_command(), options);
    CHECK(fields >= 2);
    Efc<Tikhonov> by_hand(g, {3e-3}, {.gain = 1.0});
    const Vector expected = by_hand.correct_through(records[1].estimate, truth.flat_command(), field, 4).command;
    CHECK(records[1].command == expected);
    CHECK((records[1].command - by_hand.correct(records[1].estimate, truth.flat_command()).command).norm() > 0);
}

TEST_CASE("with model_iterations on a model that is the instrument, K corrections per image are K iterations of the loop") {
    // The perfect estimator gives the true field E at a₀, and the model is the truth, so the field it predicts at a,
    // E + F(a) − F(a₀), is the true field there: each model iteration is the iteration an image would have made.
    const auto bench = test::small_sphere();
    const auto truth = bench.aplc_model().with_aberrations(sphere::paper_aberrations(bench, 6));
    const Region dh = test::small_half_dark_hole(bench.detector);
    const auto run = [&](int iterations, int model_iterations) {
        SimulatedInstrument instrument(truth);
        PerfectEstimator estimator(dh);
        Efc<Tikhonov> efc(jacobian(truth, dh, truth.flat_command()), {3e-3}, {.gain = 0.8});
        LoopOptions<Tikhonov> options{.iterations = iterations, .relinearize_every = 1, .model_iterations = model_iterations};
        options.jacobian = relinearization(truth, dh);
        options.model_field = model_field(truth, dh);
        const auto records = run_dark_hole_loop(instrument, estimator, efc, truth.flat_command(), options);
        return std::pair{records, instrument.images_taken()};
    };
    const auto [inner, inner_images] = run(2, 2);
    const auto [outer, outer_images] = run(4, 1);
    const Vector& a = inner.back().command;
    const Vector& b = outer.back().command;
    MESSAGE("2 images x 2 model iterations against 4 images: commands ", (a - b).norm() / b.norm(), " apart; means ",
            inner.back().mean_normalized_intensity, " and ", outer.back().mean_normalized_intensity);
    CHECK((a - b).norm() < 1e-8 * b.norm());
    CHECK(inner.back().mean_normalized_intensity == doctest::Approx(outer.back().mean_normalized_intensity).epsilon(1e-8).scale(0));
    CHECK(inner.back().mean_normalized_intensity < 0.5 * inner[1].mean_normalized_intensity);  // the model iterations dug
    CHECK(inner_images < outer_images);
}

TEST_CASE("model_iterations stop when the field the model predicts stops falling, and are refused without their hooks") {
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model();
    const Region dh = test::small_half_dark_hole(bench.detector);
    SimulatedInstrument instrument(model);
    PerfectEstimator estimator(dh);
    const Jacobian at_flat = jacobian(model, dh, model.flat_command());
    Efc<Tikhonov> efc(at_flat, {3e-3});
    LoopOptions<Tikhonov> options{.iterations = 1, .model_iterations = 5};
    CHECK_THROWS_WITH_AS(run_dark_hole_loop(instrument, estimator, efc, model.flat_command(), options),
                         doctest::Contains("model_iterations"), Error);
    options.jacobian = relinearization(model, dh);
    CHECK_THROWS_WITH_AS(run_dark_hole_loop(instrument, estimator, efc, model.flat_command(), options),
                         doctest::Contains("model_field"), Error);
    // A model whose field never changes predicts no gain: the second correction, re-linearised, is dropped, and no
    // third is tried.
    int jacobians = 0;
    const ComplexVector still = model_field(model, dh)(model.flat_command());
    options.model_field = [&](const Vector&) { return still; };
    options.jacobian = [&](const Vector& c) { return ++jacobians, jacobian(model, dh, c); };
    const auto records = run_dark_hole_loop(instrument, estimator, efc, model.flat_command(), options);
    CHECK(jacobians == 1);
    Efc<Tikhonov> by_hand(at_flat, {3e-3});
    CHECK(records[1].command == by_hand.correct(records[1].estimate, model.flat_command()).command);
    options.model_iterations = 0;
    CHECK_THROWS_WITH_AS(run_dark_hole_loop(instrument, estimator, efc, model.flat_command(), options),
                         doctest::Contains("model_iterations"), Error);
}

TEST_CASE("divergence guard: a wrong-sign Jacobian makes the loop return to its best command and lower the gain") {
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model();
    const auto truth = model.with_aberrations(sphere::paper_aberrations(bench, 8));
    const Region dh = test::small_half_dark_hole(bench.detector);
    Jacobian wrong = jacobian(model, dh, model.flat_command());
    wrong.matrix = -wrong.matrix;
    Efc<Tikhonov> efc(wrong, {3e-2}, {.gain = 0.5});
    SimulatedInstrument instrument(truth);
    PerfectEstimator estimator(dh);
    const auto records = run_dark_hole_loop(instrument, estimator, efc, model.flat_command(),
                                            LoopOptions<Tikhonov>{.iterations = 6, .max_rising_iterations = 2});
    int reverts = 0;
    for (const auto& r : records) {
        reverts += r.reverted;
        if (r.reverted) CHECK(r.command == records.front().command);  // the best command was the initial one
    }
    CHECK(reverts == 3);
    CHECK(efc.options().gain == doctest::Approx(0.5 * 0.125).scale(0));
    CHECK(records.back().mean_normalized_intensity <= records.front().mean_normalized_intensity * (1 + 1e-12));
}

namespace {
/// Hands the estimator its probe images with 1 % of their pixels corrupted: a third NaN, a third saturated, a
/// third hot; which pixels changes from image to image. The loop's corrected images come clean from the real
/// instrument.
struct CorruptingProxy {
    SimulatedInstrument<LyotCoronagraph>* inner;
    double saturation;
    std::mt19937 engine{11};
    Eigen::Index corrupted = 0;
    Image image(const Vector& command) {
        Image out = inner->image(command);
        std::uniform_int_distribution<Eigen::Index> pixel(0, out.size() - 1);
        for (Eigen::Index i = 0; i < out.size() / 100; ++i, ++corrupted)
            out(pixel(engine)) = i % 3 == 0 ? std::numeric_limits<double>::quiet_NaN() : i % 3 == 1 ? 2 * saturation : 0.5 * saturation;
        return out;
    }
    [[nodiscard]] const FocalGrid& focal_grid() const { return inner->focal_grid(); }
};
struct FaultyProbes {
    PairwiseEstimator<LyotCoronagraph>* estimator;
    CorruptingProxy proxy;
    template <class I>
    FieldEstimate estimate(I&, const Vector& command) { return estimator->estimate(proxy, command); }
    [[nodiscard]] const Region& dark_hole() const { return estimator->dark_hole(); }
};
}  // namespace

TEST_CASE("1 % of every probe image corrupted (NaN, saturated, hot): pixels left out and counted, contrast within 3x") {
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model();
    const auto truth = model.with_aberrations(sphere::paper_aberrations(bench, 6));
    const Region dh = test::small_half_dark_hole(bench.detector);
    const Jacobian g = jacobian(model, dh, model.flat_command());
    const auto probes = probes_below_obstruction(model.dm(), 0.20, 50e-9, 2);
    const double saturation = 1e-2;  // normalised intensity: well above the dark hole's speckles
    const LoopOptions<Tikhonov> options{.iterations = 6, .max_rising_iterations = 2};

    SimulatedInstrument clean_instrument(truth);
    PairwiseEstimator clean_estimator(model, dh, probes, {.saturation = saturation, .outlier_factor = 4.0});
    Efc<Tikhonov> clean_efc(g, {3e-2});
    const auto clean = run_dark_hole_loop(clean_instrument, clean_estimator, clean_efc, model.flat_command(), options);

    SimulatedInstrument instrument(truth);
    PairwiseEstimator estimator(model, dh, probes, {.saturation = saturation, .outlier_factor = 4.0});
    FaultyProbes faulty{&estimator, {&instrument, saturation}};
    Efc<Tikhonov> efc(g, {3e-2});
    const auto records = run_dark_hole_loop(instrument, faulty, efc, model.flat_command(), options);
    Eigen::Index bad = 0;
    for (const auto& r : records) {
        bad += r.bad_pixels;
        CHECK(r.estimate.field.allFinite());  // nothing non-finite reaches the controller
        CHECK(r.valid_pixels + r.bad_pixels <= dh.count());
    }
    const double clean_final = clean.back().mean_normalized_intensity, final = records.back().mean_normalized_intensity;
    MESSAGE(faulty.proxy.corrupted, " pixels corrupted, ", bad, " dark-hole pixels left out; final ", final, " vs clean ", clean_final);
    CHECK(bad > 0);
    CHECK(final < 3 * clean_final);
    CHECK(final < 0.1 * records.front().mean_normalized_intensity);
}

TEST_CASE("a bad-pixel map leaves its pixels out of every estimate") {
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model();
    const Region dh = test::small_half_dark_hole(bench.detector);
    BoolMap bad = BoolMap::Constant(bench.detector.rows(), bench.detector.cols(), false);
    const auto pixels = dh.indices();
    bad(pixels[3]) = bad(pixels[10]) = true;
    SimulatedInstrument instrument(model.with_aberrations(sphere::paper_aberrations(bench, 2)));
    // with the outlier test on: small probes, clean images, no pixel beyond the map is left out
    PairwiseEstimator estimator(model, dh, probes_below_obstruction(model.dm(), 0.20, 10e-9, 3), {.bad_pixels = bad, .outlier_factor = 4.0});
    const FieldEstimate e = estimator.estimate(instrument, model.flat_command());
    CHECK(e.bad_pixels == 2);
    CHECK_FALSE(e.valid(3));
    CHECK_FALSE(e.valid(10));
    CHECK_THROWS_WITH_AS(PairwiseEstimator(model, dh, probes_below_obstruction(model.dm(), 0.20, 10e-9), {.bad_pixels = BoolMap(3, 3)}),
                         doctest::Contains("PairwiseOptions bad_pixels"), Error);
    CHECK_THROWS_WITH_AS(PairwiseEstimator(model, dh, probes_below_obstruction(model.dm(), 0.20, 10e-9), {.saturation = -1}),
                         doctest::Contains("PairwiseOptions saturation"), Error);
}

TEST_CASE("through a diverging loop the DM stays within its stroke and step limits and ends at the best command") {
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model();
    const auto truth = model.with_aberrations(sphere::paper_aberrations(bench, 8));
    const Region dh = test::small_half_dark_hole(bench.detector);
    Jacobian wrong = jacobian(model, dh, model.flat_command());
    wrong.matrix = -wrong.matrix;
    const double stroke = 4e-9, step = 1.5e-9;
    Efc<TruncatedSvd> efc(wrong, {60}, {.gain = 1.0, .stroke_limit_m = stroke, .step_limit_m = step});
    SimulatedInstrument instrument(truth);
    PerfectEstimator estimator(dh);
    const auto records = run_dark_hole_loop(instrument, estimator, efc, model.flat_command(),
                                            LoopOptions<TruncatedSvd>{.iterations = 8, .max_rising_iterations = 3, .max_rise_factor = 1.5});
    int reverts = 0, limited = 0;
    for (std::size_t i = 1; i < records.size(); ++i) {
        const auto& r = records[i];
        CHECK(r.command.cwiseAbs().maxCoeff() <= stroke * (1 + 1e-12));
        reverts += r.reverted;
        limited += r.step_scale < 1;
        if (!r.reverted) CHECK((r.command - records[i - 1].command).cwiseAbs().maxCoeff() <= step * (1 + 1e-9));
        if (r.reverted) CHECK(r.command == records.front().command);  // the best command: the one it started from
    }
    MESSAGE(reverts, " reverts, ", limited, " steps scaled to the limit; final ", records.back().mean_normalized_intensity, " vs start ",
            records.front().mean_normalized_intensity);
    CHECK(reverts >= 2);
    CHECK(limited >= 1);
    CHECK(records.back().mean_normalized_intensity <= records.front().mean_normalized_intensity * (1 + 1e-12));
    CHECK(records.back().command == records.front().command);
}

TEST_CASE("an oversized gain: a jump above max_rise_factor returns to the best command at once") {
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model();
    const auto truth = model.with_aberrations(sphere::paper_aberrations(bench, 8));
    const Region dh = test::small_half_dark_hole(bench.detector);
    const Jacobian g = jacobian(model, dh, model.flat_command());
    // every mode the Jacobian has, at gain 2: the weakest modes' steps are far outside the linear regime
    Efc<Tikhonov> efc(g, {1e-4}, {.gain = 2.0});
    SimulatedInstrument instrument(truth);
    PerfectEstimator estimator(dh);
    const auto records = run_dark_hole_loop(instrument, estimator, efc, model.flat_command(),
                                            LoopOptions<Tikhonov>{.iterations = 6, .max_rise_factor = 1.5, .gain_backoff = 0.25});
    CHECK(records[1].reverted);  // the first step overshoots: 1.9x the starting intensity
    CHECK(records[1].command == records[0].command);
    CHECK(efc.options().gain <= 0.5);
    double best = records.front().mean_normalized_intensity;
    for (std::size_t i = 1; i < records.size(); ++i) {
        // a record above 1.5x the best so far would have been reverted to the best
        CHECK(records[i].mean_normalized_intensity <= 1.5 * best);
        best = std::min(best, records[i].mean_normalized_intensity);
    }
    CHECK(records.back().mean_normalized_intensity == best);  // the guarded loop ends at its best
    CHECK(best < 0.3 * records.front().mean_normalized_intensity);
}

namespace {
/// The parts of a record a resumed run must reproduce exactly (all but timings and probe images).
void check_same_record(const IterationRecord& a, const IterationRecord& b) {
    CAPTURE(a.iteration);
    CHECK(a.iteration == b.iteration);
    CHECK(a.mean_normalized_intensity == b.mean_normalized_intensity);
    CHECK(a.valid_pixels == b.valid_pixels);
    CHECK(a.bad_pixels == b.bad_pixels);
    CHECK(a.clipped_actuators == b.clipped_actuators);
    CHECK(a.step_scale == b.step_scale);
    CHECK(a.relinearized == b.relinearized);
    CHECK(a.reverted == b.reverted);
    CHECK(a.command == b.command);
    CHECK((a.image == b.image).all());
    CHECK(a.estimate.field.size() == b.estimate.field.size());
    if (a.estimate.field.size() == b.estimate.field.size() && a.estimate.field.size() > 0) {
        CHECK((a.estimate.field.array() == b.estimate.field.array()).all());
        CHECK((a.estimate.valid == b.estimate.valid).all());
    }
}
}  // namespace

TEST_CASE("a loop resumed from its checkpoint file ends with the same records and command as one that never stopped") {
    const auto bench = test::small_sphere(sphere::Source::internal, 64, 48);  // the same state to keep, at half the cost
    const auto model = bench.aplc_model();
    const auto truth = model.with_aberrations(sphere::paper_aberrations(bench, 6));
    const Region dh = test::small_half_dark_hole(bench.detector);
    const auto probes = probes_below_obstruction(model.dm(), 0.20, 50e-9, 3);
    const NoiseOptions noise{.peak_photons_per_second = 1e10, .read_noise_e = 2, .seed = 5};
    const std::filesystem::path dir = test::scratch("resume");
    const int stop_after = 3;
    LoopOptions<Tikhonov> options{.iterations = 5, .relinearize_every = 2,
                                  .jacobian = [&](const Vector& c) { return jacobian(model, dh, c); },
                                  .regularization = RelaxAndBump{.alpha0 = 3e-2, .bump_every = 4}, .max_rising_iterations = 2};
    // the whole state is in these objects; a resumed run builds them afresh, as a restarted process does
    const auto fresh_run = [&](auto&& go) {
        SimulatedInstrument instrument(truth, noise);
        PairwiseEstimator estimator(model, dh, probes, {.saturation = 1e-2});
        Efc<Tikhonov> efc(jacobian(model, dh, model.flat_command()), {3e-2}, {.gain = 0.7, .stroke_limit_m = 60e-9, .step_limit_m = 10e-9});
        return go(instrument, estimator, efc);
    };

    auto writing = options;
    writing.checkpoint = [&](const LoopCheckpoint& state) {
        write_checkpoint(dir / "checkpoint.fits", state, {{"CFGHASH", std::string("test"), ""}});
        if (state.iteration() == stop_after) std::filesystem::copy_file(dir / "checkpoint.fits", dir / "at_3.fits");
    };
    const auto whole = fresh_run([&](auto& i, auto& e, auto& k) { return run_dark_hole_loop(i, e, k, model.flat_command(), writing); });
    REQUIRE(whole.size() == 6);
    CHECK(whole[3].relinearized);
    CHECK(whole[5].relinearized);

    const CheckpointFile file = read_checkpoint(dir / "at_3.fits");
    CHECK(file.keywords.at("CFGHASH") == "test");
    REQUIRE(file.state.iteration() == stop_after);
    CHECK(file.state.jacobian_command.has_value());
    CHECK(file.state.images_taken == 1 + 3 * 7);
    std::vector<int> seen;
    const auto resumed = fresh_run([&](auto& i, auto& e, auto& k) {
        // a checkpoint of more iterations than asked for, or records out of order, is refused, and the refusal leaves
        // the objects as they were: the resumption below still matches the run that never stopped
        auto fewer = options;
        fewer.iterations = 2;
        CHECK_THROWS_WITH_AS(resume_dark_hole_loop(i, e, k, file.state, fewer), doctest::Contains("LoopCheckpoint records"), Error);
        LoopCheckpoint shuffled = file.state;
        std::swap(shuffled.records[1], shuffled.records[2]);
        CHECK_THROWS_WITH_AS(resume_dark_hole_loop(i, e, k, shuffled, options), doctest::Contains("in order"), Error);
        return resume_dark_hole_loop(i, e, k, file.state, options, [&](const IterationRecord& r) { seen.push_back(r.iteration); });
    });
    CHECK(seen == std::vector<int>{0, 1, 2, 3, 4, 5});
    REQUIRE(resumed.size() == whole.size());
    for (std::size_t i = 0; i < whole.size(); ++i) check_same_record(resumed[i], whole[i]);
    CHECK(whole.back().mean_normalized_intensity < 0.1 * whole.front().mean_normalized_intensity);

    // told to, the resumed loop first sends the checkpoint's command again (a bench left with a probe on its DM),
    // then goes on: one image more, and it is of the command the checkpoint holds
    struct Recording {
        SimulatedInstrument<LyotCoronagraph>& inner;
        std::vector<Vector> sent = {};
        Image image(const Vector& c) { return sent.push_back(c), inner.image(c); }
        FocalGrid focal_grid() const { return inner.focal_grid(); }
        long images_taken() const { return inner.images_taken(); }
        void resume_after(long n) { inner.resume_after(n); }
    };
    int resent = 0;
    auto resending = options;
    resending.resent_command = [&](const Image& image) {
        ++resent;
        CHECK(image.rows() == bench.detector.rows());
    };
    SimulatedInstrument inner(truth, noise);
    Recording recording{inner};
    PairwiseEstimator estimator(model, dh, probes, {.saturation = 1e-2});
    Efc<Tikhonov> efc(jacobian(model, dh, model.flat_command()), {3e-2}, {.gain = 0.7, .stroke_limit_m = 60e-9, .step_limit_m = 10e-9});
    const auto again = resume_dark_hole_loop(recording, estimator, efc, file.state, resending);
    CHECK(resent == 1);
    REQUIRE_FALSE(recording.sent.empty());
    CHECK(recording.sent.front() == file.state.command);
    CHECK(again.size() == whole.size());
    CHECK(inner.images_taken() == 1 + 5 * 7 + 1);
}
