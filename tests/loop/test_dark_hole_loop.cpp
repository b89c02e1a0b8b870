#include <doctest/doctest.h>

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
