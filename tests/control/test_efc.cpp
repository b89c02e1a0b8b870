#include <doctest/doctest.h>

#include <LBFGS.h>
#include <random>

#include "darkhole/darkhole.hpp"
#include "sphere_fixture.hpp"

using namespace darkhole;

namespace {
/// A small random Jacobian with its bookkeeping.
Jacobian random_jacobian(Eigen::Index pixels, int actuators, unsigned seed) {
    std::srand(seed);
    Jacobian j;
    j.matrix = Eigen::MatrixXcd::Random(pixels, actuators);
    for (int k = 0; k < actuators; ++k) j.actuators.push_back(k);
    j.actuator_count = actuators;
    for (Eigen::Index p = 0; p < pixels; ++p) j.pixels.push_back(p);
    j.command = Vector::Zero(actuators);
    return j;
}
FieldEstimate all_valid(const ComplexVector& field) {
    return {field, Eigen::Array<bool, Eigen::Dynamic, 1>::Constant(field.size(), true), {}};
}
Eigen::MatrixXd stacked(const Eigen::MatrixXcd& g) {
    Eigen::MatrixXd s(2 * g.rows(), g.cols());
    s << g.real(), g.imag();
    return s;
}
Vector stacked(const ComplexVector& e) {
    Vector s(2 * e.size());
    s << e.real(), e.imag();
    return s;
}
}  // namespace

TEST_CASE("truncated SVD and Tikhonov steps equal direct dense least-squares solutions") {
    const Jacobian g = random_jacobian(40, 15, 3);
    const ComplexVector e = ComplexVector::Random(40);
    const Eigen::MatrixXd a = stacked(g.matrix);
    const Vector x = stacked(e);
    const Eigen::JacobiSVD<Eigen::MatrixXd> svd(a, Eigen::ComputeThinU | Eigen::ComputeThinV);

    SUBCASE("all modes: the least-squares solution") {
        Efc<TruncatedSvd> efc(g, {15}, {.gain = 1.0});
        const Vector expected = -a.colPivHouseholderQr().solve(x);
        CHECK((efc.step(all_valid(e)) - expected).norm() < 1e-10 * expected.norm());
        CHECK(efc.rank() == 15);
        CHECK((efc.singular_values() - svd.singularValues()).norm() < 1e-10 * svd.singularValues()(0));
    }
    SUBCASE("five modes: the pseudo-inverse restricted to the five largest singular values") {
        Efc<TruncatedSvd> efc(g, {5}, {.gain = 0.5});
        const Vector s = svd.singularValues().head(5);
        const Vector expected = -0.5 * svd.matrixV().leftCols(5) * (svd.matrixU().leftCols(5).transpose() * x).cwiseQuotient(s);
        CHECK((efc.step(all_valid(e)) - expected).norm() < 1e-9 * expected.norm());
    }
    SUBCASE("Tikhonov: the regularised normal equations, α relative to the largest singular value") {
        Efc<Tikhonov> efc(g, {0.3}, {.gain = 1.0});
        const double alpha = 0.3 * svd.singularValues()(0);
        const Eigen::MatrixXd normal = a.transpose() * a + alpha * alpha * Eigen::MatrixXd::Identity(15, 15);
        const Vector expected = -normal.ldlt().solve(a.transpose() * x);
        CHECK((efc.step(all_valid(e)) - expected).norm() < 1e-10 * expected.norm());
        // a new α costs no new decomposition, and the step follows the new filter factors s / (s² + α²) on the
        // same singular vectors: solved apart, by the normal equations with α = 0.01·s_max
        efc.set_regularization({0.01});
        CHECK(efc.decompositions() == 1);
        const double alpha2 = 0.01 * svd.singularValues()(0);
        const Vector expected2 =
            -(a.transpose() * a + alpha2 * alpha2 * Eigen::MatrixXd::Identity(15, 15)).ldlt().solve(a.transpose() * x);
        CHECK((efc.step(all_valid(e)) - expected2).norm() < 1e-10 * expected2.norm());
        CHECK((expected2 - expected).norm() > 1e-3 * expected.norm());  // the two α give different steps
    }
    SUBCASE("excluded pixels are left out of the least-squares problem") {
        Efc<TruncatedSvd> efc(g, {15}, {.gain = 1.0});
        FieldEstimate partial = all_valid(e);
        partial.valid.head(10) = false;
        partial.field.head(10).setConstant(Complex(1e6, 1e6));  // ignored, whatever it holds
        const Eigen::MatrixXd a_kept = stacked(Eigen::MatrixXcd(g.matrix.bottomRows(30)));
        const Vector expected = -a_kept.colPivHouseholderQr().solve(stacked(ComplexVector(e.tail(30))));
        CHECK((efc.step(partial) - expected).norm() < 1e-9 * expected.norm());
        CHECK(efc.decompositions() == 2);
    }
}

TEST_CASE("EFC with a perfect estimator and model = truth reduces the field by (1 − g) per iteration") {
    // A perfect coronagraph leaves no field of its own, and an aberration made by the DM itself (0.05 nm
    // heights, far inside the linear regime) puts the whole field in the range of the Jacobian.
    const auto bench = test::small_sphere();
    const Image amplitude = bench.pupil * bench.apodizer;
    const OpticalModel<PerfectCoronagraph> model(PerfectCoronagraph(bench.pupil_grid, bench.detector, amplitude, bench.lyot_stop),
                                                 amplitude, DeformableMirror(bench.pupil_grid, bench.dm), sphere::wavelength_m);
    Vector a0 = model.flat_command();
    for (int k : model.dm().active_actuators()) a0(k) = 5e-11 * std::cos(0.71 * k + 0.3);
    const auto truth = model.with_aberrations({.log_amplitude = {}, .phase = -model.dm_phase(a0)});
    const Region dh = test::small_half_dark_hole(bench.detector);
    const Jacobian g = jacobian(truth, dh, truth.flat_command());
    Efc<TruncatedSvd> probe_rank(g, {1});
    const Vector& s = probe_rank.singular_values();
    const int modes = static_cast<int>((s.array() > 1e-3 * s(0)).count());
    for (double gain : {0.3, 0.6}) {
        CAPTURE(gain);
        Efc<TruncatedSvd> efc(g, {modes}, {.gain = gain});
        SimulatedInstrument instrument(truth);
        PerfectEstimator estimator(dh);
        const auto records = run_dark_hole_loop(instrument, estimator, efc, truth.flat_command(), LoopOptions<TruncatedSvd>{.iterations = 4});
        for (std::size_t it = 1; it <= 4; ++it) {
            const double rate = std::sqrt(records[it].mean_normalized_intensity / records[it - 1].mean_normalized_intensity);
            MESSAGE("gain ", gain, " iteration ", it, ": field ratio ", rate);
            CHECK(rate == doctest::Approx(1 - gain).epsilon(0.01).scale(0));
        }
    }
}

TEST_CASE("stroke limit clips and reports, and dead actuators are never commanded") {
    const Jacobian g = random_jacobian(30, 10, 5);
    Efc<TruncatedSvd> efc(g, {10}, {.gain = 1.0, .stroke_limit_m = 1e-3});
    const Correction c = efc.correct(all_valid(ComplexVector::Random(30) * 1e3), Vector::Zero(10));
    CHECK(c.clipped > 0);
    CHECK(c.command.cwiseAbs().maxCoeff() <= 1e-3);

    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model();
    const Region dh = test::small_half_dark_hole(bench.detector);
    Efc<TruncatedSvd> sphere_efc(jacobian(model, dh, model.flat_command()), {200});
    SimulatedInstrument instrument(model.with_aberrations(sphere::paper_aberrations(bench)));
    PerfectEstimator estimator(dh);
    const Correction step = sphere_efc.correct(estimator.estimate(instrument, model.flat_command()), model.flat_command());
    for (const auto& d : sphere::dead_actuators()) CHECK(step.command(d.index) == 0.0);
    CHECK(step.command.cwiseAbs().maxCoeff() > 0.0);
}

TEST_CASE("EFC rejects what it cannot use") {
    const Jacobian g = random_jacobian(20, 8, 7);
    CHECK_THROWS_WITH_AS(Efc<TruncatedSvd>(g, {9}), doctest::Contains("expected at most the rank of the Jacobian, got 9 (rank 8)"), Error);
    CHECK_THROWS_WITH_AS(Efc<TruncatedSvd>(g, {0}), doctest::Contains("modes"), Error);
    CHECK_THROWS_WITH_AS(Efc<Tikhonov>(g, {-1.0}), doctest::Contains("alpha"), Error);
    CHECK_THROWS_WITH_AS(Efc<Tikhonov>(g, {0.1}, {.gain = 3.0}), doctest::Contains("gain"), Error);
    Efc<TruncatedSvd> efc(g, {4});
    CHECK_THROWS_WITH_AS((void)efc.step(all_valid(ComplexVector::Zero(19))), doctest::Contains("expected 20 values (one per dark-hole pixel), got 19"), Error);
    FieldEstimate none = all_valid(ComplexVector::Zero(20));
    none.valid.setConstant(false);
    CHECK_THROWS_WITH_AS((void)efc.step(none), doctest::Contains("usable pixel"), Error);
    CHECK_THROWS_WITH_AS((void)efc.correct(all_valid(ComplexVector::Zero(20)), Vector::Zero(3)), doctest::Contains("command"), Error);
    Jacobian bad = g;
    bad.matrix(0, 0) = Complex(std::nan(""), 0);
    CHECK_THROWS_WITH_AS(Efc<TruncatedSvd>(bad, {4}), doctest::Contains("finite"), Error);
}

TEST_CASE("pixel weights: the step minimises Σ w·|E + G·Δa|², solved independently by the weighted normal equations") {
    const Jacobian g = random_jacobian(40, 15, 11);
    const ComplexVector e = ComplexVector::Random(40);
    Vector w = Vector::Ones(40);
    w.head(8).setConstant(9.0);  // an inner ring, say, counted nine times
    w(20) = 0.25;
    // the weighted problem written out: rows of [Re G; Im G] and of [Re E; Im E] carry their pixel's weight
    const Eigen::MatrixXd a = stacked(g.matrix);
    const Vector x = stacked(e);
    const Vector w2 = w.replicate(2, 1);
    const Eigen::MatrixXd awa = a.transpose() * w2.asDiagonal() * a;
    const Vector awx = a.transpose() * w2.asDiagonal() * x;

    SUBCASE("all modes: the weighted least-squares solution") {
        Efc<TruncatedSvd> efc(g, {15}, {.gain = 1.0, .pixel_weights = w});
        const Vector expected = -awa.ldlt().solve(awx);
        CHECK((efc.step(all_valid(e)) - expected).norm() < 1e-9 * expected.norm());
        // unweighted, the step is another one
        Efc<TruncatedSvd> plain(g, {15}, {.gain = 1.0});
        CHECK((plain.step(all_valid(e)) - expected).norm() > 1e-2 * expected.norm());
    }
    SUBCASE("Tikhonov: α relative to the largest singular value of the weighted matrix") {
        Efc<Tikhonov> efc(g, {0.2}, {.gain = 0.5, .pixel_weights = w});
        const Eigen::JacobiSVD<Eigen::MatrixXd> svd(w2.cwiseSqrt().asDiagonal() * a);
        const double alpha = 0.2 * svd.singularValues()(0);
        const Vector expected = -0.5 * (awa + alpha * alpha * Eigen::MatrixXd::Identity(15, 15)).ldlt().solve(awx);
        CHECK((efc.step(all_valid(e)) - expected).norm() < 1e-9 * expected.norm());
    }
    SUBCASE("flagged pixels leave the problem with their weights") {
        Efc<TruncatedSvd> efc(g, {15}, {.gain = 1.0, .pixel_weights = w});
        FieldEstimate partial = all_valid(e);
        partial.valid.segment(4, 6) = false;
        Vector kept = w2;
        for (Eigen::Index p = 4; p < 10; ++p) kept(p) = kept(40 + p) = 0.0;
        const Vector expected = -(a.transpose() * kept.asDiagonal() * a).ldlt().solve(a.transpose() * kept.asDiagonal() * x);
        CHECK((efc.step(partial) - expected).norm() < 1e-9 * expected.norm());
    }
    SUBCASE("weights of 1 are no weights, bit for bit") {
        Efc<TruncatedSvd> ones(g, {9}, {.gain = 0.7, .pixel_weights = Vector::Ones(40)});
        Efc<TruncatedSvd> none(g, {9}, {.gain = 0.7});
        CHECK((ones.step(all_valid(e)) - none.step(all_valid(e))).cwiseAbs().maxCoeff() == 0.0);
    }
    SUBCASE("bad weights are refused by name") {
        CHECK_THROWS_WITH_AS(Efc<TruncatedSvd>(g, {5}, {.pixel_weights = Vector::Ones(39)}),
                             doctest::Contains("EfcOptions pixel_weights: expected none or one weight per Jacobian row (40), got 39"), Error);
        Vector bad = w;
        bad(3) = 0.0;
        CHECK_THROWS_WITH_AS(Efc<TruncatedSvd>(g, {5}, {.pixel_weights = bad}), doctest::Contains("positive, finite weights"), Error);
        bad(3) = std::nan("");
        CHECK_THROWS_WITH_AS(Efc<TruncatedSvd>(g, {5}, {.pixel_weights = bad}), doctest::Contains("pixel_weights"), Error);
    }
}

TEST_CASE("radial weights: each pixel gets the product of the rings around the star that hold it") {
    const FocalGrid grid(3.5, 64);
    const Region dh = half_dark_hole(grid);
    const std::vector<Eigen::Index> pixels = dh.indices();
    const Vector w = radial_weights(dh, {{0.0, 4.0, 3.0}, {3.5, 6.0, 2.0}});
    REQUIRE(w.size() == static_cast<Eigen::Index>(pixels.size()));
    // the radius computed here from the pixel's column-major position and the grid's centred coordinates
    const double centre = (64 - 1) / 2.0;
    int counts[4] = {0, 0, 0, 0};
    for (std::size_t p = 0; p < pixels.size(); ++p) {
        const double col = static_cast<double>(pixels[p] / 64), row = static_cast<double>(pixels[p] % 64);
        const double r = std::hypot(col - centre, row - centre) / 3.5;
        const double expected = (r < 4.0 ? 3.0 : 1.0) * (r >= 3.5 && r < 6.0 ? 2.0 : 1.0);
        CHECK(w(static_cast<Eigen::Index>(p)) == doctest::Approx(expected).scale(0));
        counts[expected == 3.0 ? 0 : expected == 6.0 ? 1 : expected == 2.0 ? 2 : 3]++;
    }
    for (int c : counts) CHECK(c > 0);  // every case occurs in this dark hole
    CHECK_THROWS_WITH_AS((void)radial_weights(dh, {{4.0, 3.0, 2.0}}), doctest::Contains("RadialWeight radii"), Error);
    CHECK_THROWS_WITH_AS((void)radial_weights(dh, {{0.0, 3.0, -1.0}}), doctest::Contains("RadialWeight weight: expected a positive weight"), Error);
}

TEST_CASE("EFC through a linear model: the first step is the EFC step and the next ones find nothing to add") {
    const Jacobian g = random_jacobian(40, 15, 11);
    const ComplexVector e = ComplexVector::Random(40), f0 = ComplexVector::Random(40);
    const Vector c0 = Vector::Random(15);
    int calls = 0;
    const auto linear = [&](const Vector& c) -> ComplexVector {
        ++calls;
        return f0 + g.matrix * (c - c0).cast<Complex>();
    };
    SUBCASE("Tikhonov") {
        Efc<Tikhonov> efc(g, {0.05}, {.gain = 0.7});
        const Vector step = efc.correct(all_valid(e), c0).command;
        CHECK(efc.correct_through(all_valid(e), c0, linear, 1).command == step);
        CHECK(calls == 0);
        const Vector through = efc.correct_through(all_valid(e), c0, linear, 4).command;
        CHECK((through - step).norm() < 1e-10 * (step - c0).norm());
        CHECK(calls >= 2);  // the field at c0 and at the first step at least
    }
    SUBCASE("truncated SVD") {
        Efc<TruncatedSvd> efc(g, {6}, {.gain = 1.0});
        const Vector step = efc.correct(all_valid(e), c0).command;
        const Vector through = efc.correct_through(all_valid(e), c0, linear, 4).command;
        CHECK((through - step).norm() < 1e-10 * (step - c0).norm());
    }
}

TEST_CASE("EFC through a non-linear model: the steps of a dense normal-equations solve, and a cost between the linear step's and the least") {
    const Jacobian g = random_jacobian(40, 15, 13);
    const ComplexVector e = 0.5 * ComplexVector::Random(40);
    // F(c) = G·c + β·(G·c)²: the field's change is quadratic in the strokes (about 15 % here); dF = (1 + 2β·G·c)∘(G·dc)
    const double beta = 0.3;
    const auto model = [&](const Vector& c) -> ComplexVector {
        const ComplexVector l = g.matrix * c.cast<Complex>();
        return l + beta * l.cwiseProduct(l);
    };
    Efc<Tikhonov> efc(g, {0.1}, {.gain = 1.0});
    const double mu = std::pow(0.1 * efc.singular_values()(0), 2);
    const Vector zero = Vector::Zero(15);
    const auto residual = [&](const Vector& c) { return stacked(ComplexVector(e + model(c) - model(zero))); };
    const auto cost = [&](const Vector& c) { return residual(c).squaredNorm() + mu * c.squaredNorm(); };
    // the same steps by the normal equations: Δ = −(AᵀA + μ)⁻¹·(Aᵀ·r + μ·c), halved until the cost falls
    const Eigen::MatrixXd a = stacked(g.matrix);
    const auto normal = (a.transpose() * a + mu * Eigen::MatrixXd::Identity(15, 15)).ldlt();
    const int steps = 6;
    Vector dense = zero;
    for (int k = 0; k < steps; ++k) {
        const Vector direction = -normal.solve(a.transpose() * residual(dense) + mu * dense);
        bool fell = false;
        for (int h = 0; h <= 5 && !fell; ++h)
            if (cost(dense + std::ldexp(1.0, -h) * direction) < cost(dense)) dense += std::ldexp(1.0, -h) * direction, fell = true;
        if (!fell) break;
    }
    const Vector through = efc.correct_through(all_valid(e), zero, model, steps).command;
    CHECK((through - dense).norm() < 1e-9 * dense.norm());
    // the model's least cost, by L-BFGS on the analytic gradient 2·Re[Jᴴ·r] + 2μ·c: the steps get part of the way there
    LBFGSpp::LBFGSParam<double> param;
    param.epsilon = 1e-12;
    param.max_iterations = 2000;
    LBFGSpp::LBFGSSolver<double> solver(param);
    Vector least = zero;
    double least_cost = 0;
    auto objective = [&](const Vector& c, Vector& gradient) {
        const ComplexVector l = g.matrix * c.cast<Complex>();
        const Eigen::MatrixXcd j = (ComplexVector::Ones(40) + 2 * beta * l).asDiagonal() * g.matrix;
        gradient = 2 * (j.adjoint() * (e + model(c) - model(zero))).real() + 2 * mu * c;
        return cost(c);
    };
    solver.minimize(objective, least, least_cost);
    const Vector linear = efc.correct(all_valid(e), zero).command;
    MESSAGE("cost: start ", cost(zero), ", linear step ", cost(linear), ", through the model ", cost(through), ", least ", least_cost);
    CHECK(least_cost < cost(through));
    CHECK(cost(through) < cost(linear) - 0.1 * (cost(linear) - least_cost));
}

TEST_CASE("EFC through a model rejects a bad step count and a model field of the wrong size") {
    const Jacobian g = random_jacobian(20, 8, 7);
    Efc<Tikhonov> efc(g, {0.1});
    const ComplexVector e = ComplexVector::Random(20);
    const auto field = [&](const Vector& c) -> ComplexVector { return g.matrix * c.cast<Complex>(); };
    CHECK_THROWS_WITH_AS((void)efc.correct_through(all_valid(e), Vector::Zero(8), field, 0), doctest::Contains("Efc::correct_through steps"), Error);
    const auto short_field = [](const Vector&) -> ComplexVector { return ComplexVector::Zero(19); };
    CHECK_THROWS_WITH_AS((void)efc.correct_through(all_valid(e), Vector::Zero(8), short_field, 2),
                         doctest::Contains("model_field: expected 20 values (one per Jacobian row), got 19"), Error);
    const auto nan_field = [](const Vector&) -> ComplexVector { return ComplexVector::Constant(20, Complex(std::nan(""), 0)); };
    CHECK_THROWS_WITH_AS((void)efc.correct_through(all_valid(e), Vector::Zero(8), nan_field, 2), doctest::Contains("finite"), Error);
}
