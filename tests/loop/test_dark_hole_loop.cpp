#include <doctest/doctest.h>

#include <limits>
#include <random>

#include "darkhole/darkhole.hpp"
#include "sphere_fixture.hpp"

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
    CHECK(efc.regularization().alpha == doctest::Approx(1e-2));
    CHECK(records.back().mean_normalized_intensity < 0.1 * records.front().mean_normalized_intensity);
    CHECK(records[1].estimate.field.size() == dh.count());
    CHECK(records[1].valid_pixels == records[1].estimate.valid_count());
    // the record's command is the one that made the record's image
    CHECK((truth.normalized_intensity(records[4].command) - records[4].image).abs().maxCoeff() < 1e-12 * records[4].image.maxCoeff());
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
    Vector bad = model.flat_command();
    bad(0) = std::nan("");
    CHECK_THROWS_WITH_AS(run_dark_hole_loop(instrument, estimator, efc, bad, LoopOptions<TruncatedSvd>{}), doctest::Contains("command"), Error);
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
    CHECK(efc.options().gain == doctest::Approx(0.5 * 0.125));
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
