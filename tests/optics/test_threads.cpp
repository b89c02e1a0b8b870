#include <doctest/doctest.h>

#include <thread>

#include "darkhole/darkhole.hpp"
#include "sphere_fixture.hpp"

using namespace darkhole;

TEST_CASE("one optical model and one Jacobian shared by threads for reading give each thread the serial results") {
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model().with_aberrations(sphere::paper_aberrations(bench, 3));
    const Region dh = test::small_half_dark_hole(bench.detector);
    std::vector<Vector> commands;
    for (int t = 0; t < 4; ++t) {
        Vector c = model.flat_command();
        c(model.dm().active_actuators()[static_cast<std::size_t>(40 * t)]) = 5e-9 * (t + 1);
        commands.push_back(c);
    }
    std::vector<Image> serial;
    for (const auto& c : commands) serial.push_back(model.normalized_intensity(c));
    const Jacobian g = jacobian(model, dh, model.flat_command());
    const PairwiseInversion inversion(g.matrix.leftCols(2), 20.0);
    Eigen::MatrixXd differences = Eigen::MatrixXd::Random(g.matrix.rows(), 2);
    ComplexVector serial_estimate;
    Eigen::Array<bool, Eigen::Dynamic, 1> serial_valid;
    inversion.estimate(differences, serial_estimate, serial_valid);

    std::vector<Image> shared(commands.size());
    std::vector<ComplexVector> estimates(commands.size());
    std::vector<std::thread> threads;
    for (std::size_t t = 0; t < commands.size(); ++t)
        threads.emplace_back([&, t] {
            for (int repeat = 0; repeat < 3; ++repeat) shared[t] = model.normalized_intensity(commands[t]);
            Eigen::Array<bool, Eigen::Dynamic, 1> valid;
            inversion.estimate(differences, estimates[t], valid);
        });
    for (auto& th : threads) th.join();
    for (std::size_t t = 0; t < commands.size(); ++t) {
        CHECK((shared[t] == serial[t]).all());
        CHECK((estimates[t].array() == serial_estimate.array()).all());
    }
}

// The suite runs one OpenMP thread per test (scripts/test.sh: CTest already fills the cores), so the parallel
// kernels get their threads here, and must give what one thread gives, bit for bit: every thread owns whole
// columns or batches.
TEST_CASE("the Jacobian, its registration on a turned detector and the PW precompute on 2 OpenMP threads equal 1 thread's") {
    const auto bench = test::small_sphere(sphere::Source::internal, 64, 64);
    const auto model = bench.aplc_model().with_aberrations(sphere::paper_aberrations(bench, 3));
    const DetectorPlacement placement = DetectorPlacement::of(bench.detector).moved(0.3, 0, 0.01);
    const Region dh = half_dark_hole(placement.detector_grid(64, 64), Side::right, 2.85, 4.5, 12.0);
    const Registration registration = Registration::of(model, placement, dh);
    const int before = threads();
    const auto run = [&](int count) {
        set_threads(count);
        Jacobian j = jacobian(model, registration, model.flat_command());
        PairwiseInversion inversion(j.matrix.leftCols(3), 20.0);
        return std::pair{std::move(j), inversion.smallest_singular_value()};
    };
    const auto [one, one_sv] = run(1);
    const auto [two, two_sv] = run(2);
    set_threads(before);
    CHECK((one.matrix.array() == two.matrix.array()).all());
    CHECK((one_sv == two_sv).all());
}

TEST_CASE("a model calibration's cost and gradient on 2 OpenMP threads equal 1 thread's") {
    const auto bench = test::small_sphere(sphere::Source::internal, 64, 64);
    const auto model = bench.aplc_model();
    const auto truth = model.with_aberrations(sphere::paper_aberrations(bench, 3));
    std::vector<Exposure> exposures;
    for (const auto& p : probes_below_obstruction(model.dm(), 0.20, 100e-9, 6))
        for (const double sign : {1.0, -1.0}) exposures.push_back({sign * p, truth.normalized_intensity(sign * p)});
    // wholly propagated, and with 11 probe images as patches of the first (their Babinet terms shared among threads)
    for (const auto patches : {CalibrationOptions::Patches::never, CalibrationOptions::Patches::always}) {
        const ModelCalibration calibration(model, CalibrationBasis::finer_than(model.dm(), model.entrance_amplitude()),
                                           {.patch_propagation = patches});
        const Vector at = Vector::Constant(calibration.coefficients().size(), 0.01);
        const int before = threads();
        const auto run = [&](int count) {
            set_threads(count);
            Vector gradient;
            const double cost = calibration.cost(exposures, at, &gradient);
            return std::pair{cost, gradient};
        };
        const auto [one, one_gradient] = run(1);
        const auto [two, two_gradient] = run(2);
        set_threads(before);
        CHECK(one == two);
        CHECK((one_gradient.array() == two_gradient.array()).all());
    }
}
