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
    // measured 5.7e-14: 1 nm probes leave the even part at ~1e-9 of the field, and model = truth
    CHECK(error < 1e-10);
    CHECK(e.valid_count() > 0.9 * static_cast<double>(dh.count()));
    CHECK(e.images.size() == 6);
    CHECK(instrument.images_taken() == 6);
}

TEST_CASE("around a shaped DM: relinearize and follow_dm make the estimate exact again") {
    const auto bench = test::small_sphere();
    const auto truth = bench.aplc_model().with_aberrations(sphere::paper_aberrations(bench, 2));
    const Region dh = test::small_half_dark_hole(bench.detector);
    SimulatedInstrument instrument(truth);
    const auto probes = probes_below_obstruction(truth.dm(), 0.20, 1e-9, 3);
    Vector shaped = truth.flat_command();  // tens of nm, as after a few iterations: the probe fields change
    for (int k : truth.active_actuators()) shaped(k) = 30e-9 * std::sin(0.23 * k);
    const Field field = instrument.true_field(shaped);
    PairwiseEstimator stale(truth, dh, probes);  // linearised at the flat DM
    const double stale_error = estimation_error(stale.estimate(instrument, shaped), field, dh).relative;
    PairwiseEstimator relinearized(truth, dh, probes);
    relinearized.relinearize(shaped);
    CHECK(relinearized.linearization_command() == shaped);
    const double relinearized_error = estimation_error(relinearized.estimate(instrument, shaped), field, dh).relative;
    PairwiseEstimator following(truth, dh, probes, {.follow_dm = true});
    const double following_error = estimation_error(following.estimate(instrument, shaped), field, dh).relative;
    CHECK(following.linearization_command() == shaped);
    MESSAGE("estimate error around a shaped DM: linearised at the flat DM ", stale_error, ", re-linearised ", relinearized_error,
            ", following the DM ", following_error);
    CHECK(stale_error > 1e-3);  // the probe fields at the flat DM are wrong here
    CHECK(relinearized_error < 1e-10);
    CHECK(following_error < 1e-10);
}

TEST_CASE("probes_below_obstruction: pokes in the column through the centre, on the first rows whose influence clears the obstruction") {
    const auto bench = test::small_sphere();
    const DeformableMirror dm(bench.pupil_grid, bench.dm);
    const double pitch = dm.geometry().pitch;
    // more probes than rows between the shadow and the DM's edge
    CHECK_THROWS_WITH_AS((void)probes_below_obstruction(dm, 0.20, 2e-9, dm.actuators_across()), doctest::Contains("probes_below_obstruction count"), Error);
    for (const double obstruction : {0.0, 0.14, 0.20, 0.30}) {
        const auto probes = probes_below_obstruction(dm, obstruction, 2e-9, 3);
        REQUIRE(probes.size() == 3);
        double previous_y = 0;
        for (std::size_t m = 0; m < probes.size(); ++m) {
            Eigen::Index poked = 0;
            const double height = probes[m].maxCoeff(&poked);
            CAPTURE(obstruction);
            CAPTURE(m);
            CHECK(height == 2e-9);
            CHECK((probes[m].array() != 0).count() == 1);
            const double x = dm.actuator_x(static_cast<int>(poked)), y = dm.actuator_y(static_cast<int>(poked));
            CHECK(std::abs(x) < 0.5 * pitch);  // the column through the centre
            CHECK(y < 0);                      // below it
            if (m == 0) {
                // half a pitch of influence clears the obstruction's radius, one row closer would not
                CHECK(std::abs(y) - 0.5 * pitch >= 0.5 * obstruction - 1e-12);
                CHECK(std::abs(y) - 1.5 * pitch < 0.5 * obstruction);
            } else {
                CHECK(y == doctest::Approx(previous_y - pitch).scale(0));  // the next row out, vertical neighbours
            }
            previous_y = y;
        }
    }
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
    // M's condition number per pixel, computed apart from the estimator: the probe fields as the odd part of the
    // model's field, (E(+p) − E(−p))/2, M's rows [Re P_m, Im P_m], its singular values from Eigen's SVD
    const auto probes = probes_below_obstruction(model.dm(), 0.20, 1e-9);
    std::vector<Field> odd;
    for (const Vector& probe : probes) odd.push_back(0.5 * (model.detector_field(probe) - model.detector_field(-probe)));
    Eigen::Index flagged_near_axis = 0, flagged = 0, disagree = 0;
    double worst_kept = 0, best_flagged = INFINITY;
    for (std::size_t p = 0; p < pixels.size(); ++p) {
        Eigen::MatrixXd m(static_cast<Eigen::Index>(probes.size()), 2);
        for (std::size_t k = 0; k < probes.size(); ++k)
            m.row(static_cast<Eigen::Index>(k)) << odd[k](pixels[p]).real(), odd[k](pixels[p]).imag();
        const Eigen::Vector2d s = Eigen::JacobiSVD<Eigen::MatrixXd>(m).singularValues();
        const double condition = s(0) / s(1);
        const bool usable = estimator.usable()(static_cast<Eigen::Index>(p));
        if (!usable) ++flagged, flagged_near_axis += std::abs(y(pixels[p])) < 1.5;
        (usable ? worst_kept : best_flagged) = usable ? std::max(worst_kept, condition) : std::min(best_flagged, condition);
        disagree += usable != (condition <= 20.0) && std::abs(condition / 20.0 - 1.0) > 1e-3;  // (pixels at the threshold may fall either way)
    }
    MESSAGE(flagged, " flagged, ", flagged_near_axis, " of them within 1.5 λ/D of the horizontal axis; condition numbers: ",
            "largest kept ", worst_kept, ", smallest flagged ", best_flagged);
    CHECK(flagged == estimator.flagged_count());
    CHECK(flagged > 0);
    CHECK(flagged_near_axis > flagged / 2);  // the paper's horizontal bar
    // the flag follows M's condition number: every pixel kept is conditioned at most max_condition, every pixel
    // flagged worse
    CHECK(disagree == 0);
    CHECK(worst_kept <= 20.0 * (1 + 1e-3));
    CHECK(best_flagged >= 20.0 * (1 - 1e-3));
    // a flagged estimate is marked invalid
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
        CHECK(p.cwiseAbs().maxCoeff(&index) == doctest::Approx(100e-9).scale(0));
        CHECK_FALSE(dm.is_dead(index));
        const double radius = std::hypot(index % dm.actuators_across() - centre, index / dm.actuators_across() - centre);
        CHECK(radius == doctest::Approx(14.0).epsilon(0.05).scale(0));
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
