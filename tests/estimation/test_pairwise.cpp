#include <doctest/doctest.h>

#include <random>

#include "darkhole/estimation/pairwise.hpp"
#include "darkhole/metrics/contrast.hpp"
#include "darkhole/sim/simulated_instrument.hpp"
#include "sphere_fixture.hpp"

using namespace darkhole;

TEST_CASE("pair-wise estimate equals the true field when the model is the truth (noiseless)") {
    const auto bench = test::small_sphere();
    const auto truth = bench.aplc_model().with_aberrations(sphere::paper_aberrations(bench, 2));
    const Region dh = test::small_half_dark_hole(bench.detector);
    SimulatedInstrument instrument(truth);
    const auto& dm = truth.dm();
    // three pokes: two vertical neighbours below the obstruction and a horizontal neighbour
    auto probes = probes_below_obstruction(dm, 0.20, 1e-9, 2);
    const auto third = actuator_pokes(dm, {dm.index(15, 21)}, 1e-9);
    probes.push_back(third.front());
    PairwiseEstimator estimator(truth, dh, probes);
    const Vector command = truth.flat_command();
    const FieldEstimate e = estimator.estimate(instrument, command);
    const double error = estimation_error(e, instrument.true_field(command), dh).relative;
    MESSAGE("relative error ", error, ", ", e.valid_count(), " of ", dh.count(), " pixels usable");
    CHECK(error < 1e-4);
    CHECK(e.valid_count() > 0.9 * static_cast<double>(dh.count()));
    CHECK(e.images.size() == 6);
    CHECK(instrument.images_taken() == 6);
}

TEST_CASE("large probes: the even part of the probe field is removed, so the estimate stays exact") {
    const auto bench = test::small_sphere();
    const auto truth = bench.aplc_model().with_aberrations(sphere::paper_aberrations(bench, 4));
    const Region dh = test::small_half_dark_hole(bench.detector);
    SimulatedInstrument instrument(truth);
    PairwiseEstimator estimator(truth, dh, probes_below_obstruction(truth.dm(), 0.20, 400e-9, 3));
    const FieldEstimate e = estimator.estimate(instrument, truth.flat_command());
    CHECK(estimation_error(e, instrument.true_field(truth.flat_command()), dh).relative < 1e-6);
}

TEST_CASE("two vertical pokes leave an ill-conditioned band that is flagged, not zero-filled") {
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model();
    const Region dh = full_dark_hole(bench.detector, 16.0);
    PairwiseEstimator estimator(model, dh, probes_below_obstruction(model.dm(), 0.20, 1e-9), {.max_condition = 20});
    const auto pixels = dh.indices();
    const Image y = bench.detector.y();
    const Image inverse = estimator.inverse_smallest_singular_value();
    Eigen::Index flagged_near_axis = 0, flagged = 0;
    double worst_kept = 0, best_flagged = INFINITY;
    for (std::size_t p = 0; p < pixels.size(); ++p) {
        const bool usable = estimator.usable()(static_cast<Eigen::Index>(p));
        if (!usable) ++flagged, flagged_near_axis += std::abs(y(pixels[p])) < 1.5;
        (usable ? worst_kept : best_flagged) =
            usable ? std::max(worst_kept, inverse(pixels[p])) : std::min(best_flagged, inverse(pixels[p]));
    }
    MESSAGE(flagged, " flagged, ", flagged_near_axis, " of them within 1.5 λ/D of the horizontal axis");
    CHECK(flagged == estimator.flagged_count());
    CHECK(flagged > 0);
    CHECK(flagged_near_axis > flagged / 2);  // the paper's horizontal bar
    // a flagged estimate is marked invalid, and the flag matches M's condition number
    SimulatedInstrument instrument(model);
    const FieldEstimate e = estimator.estimate(instrument, model.flat_command());
    CHECK(e.valid_count() == static_cast<Eigen::Index>(pixels.size()) - flagged);
}

TEST_CASE("pair-wise estimator rejects bad probes and images") {
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model();
    const Region dh = test::small_half_dark_hole(bench.detector);
    const auto probes = probes_below_obstruction(model.dm(), 0.20, 1e-9);
    CHECK_THROWS_WITH_AS(PairwiseEstimator(model, dh, {probes[0]}), doctest::Contains("at least 2 probes"), Error);
    CHECK_THROWS_WITH_AS(PairwiseEstimator(model, dh, {probes[0], Vector::Zero(probes[0].size())}),
                         doctest::Contains("not all zero"), Error);
    CHECK_THROWS_WITH_AS(PairwiseEstimator(model, dh, {probes[0], Vector::Zero(7)}), doctest::Contains("heights (one per actuator), got 7"), Error);
    Vector nan_probe = probes[1];
    nan_probe(0) = std::nan("");
    CHECK_THROWS_WITH_AS(PairwiseEstimator(model, dh, {probes[0], nan_probe}), doctest::Contains("finite"), Error);
    CHECK_THROWS_WITH_AS(PairwiseEstimator(model, full_dark_hole(FocalGrid(3.0, 40), 8.0), probes), doctest::Contains("dark_hole"), Error);
    CHECK_THROWS_WITH_AS(PairwiseEstimator(model, dh, probes, {.max_condition = 0.5}), doctest::Contains("max_condition"), Error);
    PairwiseEstimator estimator(model, dh, probes);
    SimulatedInstrument instrument(model);
    CHECK_THROWS_WITH_AS((void)estimator.estimate(instrument, Vector::Zero(3)), doctest::Contains("PairwiseEstimator command"), Error);
    CHECK_THROWS_WITH_AS(estimator.relinearize(Vector::Zero(3)), doctest::Contains("PairwiseEstimator command"), Error);
    CHECK_THROWS_WITH_AS((void)estimator.estimate_from({Image::Zero(64, 64)}), doctest::Contains("expected 4 images (a + and a − image per probe), got 1"), Error);
    CHECK_THROWS_WITH_AS((void)estimator.estimate_from(std::vector<Image>(4, Image::Zero(8, 8))), doctest::Contains("image"), Error);
    CHECK_THROWS_WITH_AS(actuator_pokes(model.dm(), {sphere::dead_actuators()[0].index}, 1e-9), doctest::Contains("live actuators"), Error);
    CHECK_THROWS_WITH_AS(actuator_pokes(model.dm(), {5}, 0.0), doctest::Contains("height_m"), Error);
}

TEST_CASE("ring probes: live, distinct pokes on the requested ring") {
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model();
    const auto& dm = model.dm();
    const auto probes = probes_on_ring(dm, 8, 14.0, 100e-9);
    REQUIRE(probes.size() == 8);
    const double centre = 0.5 * (dm.actuators_across() - 1);
    std::vector<int> poked;
    for (const auto& p : probes) {
        CHECK((p.array() != 0).count() == 1);
        int index = 0;
        CHECK(p.cwiseAbs().maxCoeff(&index) == doctest::Approx(100e-9));
        CHECK_FALSE(dm.is_dead(index));
        const double radius = std::hypot(index % dm.actuators_across() - centre, index / dm.actuators_across() - centre);
        CHECK(radius == doctest::Approx(14.0).epsilon(0.05));
        CHECK(std::find(poked.begin(), poked.end(), index) == poked.end());
        poked.push_back(index);
    }
    CHECK_THROWS_WITH_AS(probes_on_ring(dm, 1, 14.0, 1e-9), doctest::Contains("probes_on_ring count"), Error);
    CHECK_THROWS_WITH_AS(probes_on_ring(dm, 4, 25.0, 1e-9), doctest::Contains("probes_on_ring radius"), Error);
    CHECK_THROWS_WITH_AS(probes_on_ring(dm, 4, 10.0, 0.0), doctest::Contains("actuator_pokes height_m"), Error);
}

TEST_CASE("pokes spread on a ring average out the model's ignorance of the aberrations better than neighbours") {
    // A poke's true field carries the unknown local factor (1 + a)·exp(iφ) of the pupil under it; neighbouring
    // pokes share that factor, pokes far apart do not, so the least-squares estimate averages it down.
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model();
    const Region dh = test::small_half_dark_hole(bench.detector);
    double neighbours = 0, ring = 0;
    for (std::uint64_t seed : {1, 2, 3}) {
        SimulatedInstrument instrument(model.with_aberrations(sphere::paper_aberrations(bench, seed)));
        const Field truth = instrument.true_field(model.flat_command());
        PairwiseEstimator close(model, dh, probes_below_obstruction(model.dm(), 0.20, 20e-9, 2));
        PairwiseEstimator spread(model, dh, probes_on_ring(model.dm(), 8, 14.0, 20e-9));
        neighbours += estimation_error(close.estimate(instrument, model.flat_command()), truth, dh).relative / 3;
        ring += estimation_error(spread.estimate(instrument, model.flat_command()), truth, dh).relative / 3;
    }
    MESSAGE("mean relative estimate error over 3 aberration draws: neighbours ", neighbours, ", ring of 8 ", ring);
    CHECK(ring < 0.7 * neighbours);  // 1/√(8/2) = 0.5 for independent phases
}

TEST_CASE("per-pixel inversion: exact for well-posed pixels, singular values as an SVD finds them") {
    std::mt19937 engine(3);
    std::normal_distribution<double> normal;
    for (int k : {2, 3, 4}) {
        const Eigen::Index n = 500;
        Eigen::MatrixXcd probes(n, k);
        for (Eigen::Index i = 0; i < probes.size(); ++i) probes(i) = {normal(engine), normal(engine)};
        probes.row(7) = probes.row(7).real().cast<Complex>();  // a pixel where all probes share one phase: singular
        const PairwiseInversion inversion(probes, 20.0);
        ComplexVector truth(n);
        for (Eigen::Index p = 0; p < n; ++p) truth(p) = {normal(engine), normal(engine)};
        Eigen::MatrixXd differences(n, k);  // D = 4·Re(conj(E)·P) = 4·(Re E·Re P + Im E·Im P)
        for (Eigen::Index p = 0; p < n; ++p)
            for (int m = 0; m < k; ++m) differences(p, m) = 4.0 * (std::conj(truth(p)) * probes(p, m)).real();
        ComplexVector field;
        Eigen::Array<bool, Eigen::Dynamic, 1> valid;
        inversion.estimate(differences, field, valid);
        int checked = 0;
        for (Eigen::Index p = 0; p < n; ++p) {
            Eigen::MatrixXd m(k, 2);
            m.col(0) = probes.row(p).real().transpose();
            m.col(1) = probes.row(p).imag().transpose();
            const Eigen::Vector2d s = Eigen::JacobiSVD<Eigen::MatrixXd>(m).singularValues();
            CHECK(inversion.smallest_singular_value()(p) == doctest::Approx(s(1)).epsilon(1e-6).scale(s(0)));
            CHECK(valid(p) == (s(1) > 1e-12 * s(0) && s(0) / s(1) <= 20.0));
            if (valid(p)) {
                CHECK(std::abs(field(p) - truth(p)) < 1e-9 * (1 + std::abs(truth(p))) * s(0) / s(1));
                ++checked;
            }
        }
        CHECK_FALSE(valid(7));
        CHECK(checked > n / 2);
    }
    CHECK_THROWS_WITH_AS(PairwiseInversion(Eigen::MatrixXcd::Ones(4, 1), 20.0), doctest::Contains("at least 2 probes"), Error);
    CHECK_THROWS_WITH_AS(PairwiseInversion(Eigen::MatrixXcd::Ones(4, 2), 0.5), doctest::Contains("max_condition"), Error);
}
