#include <doctest/doctest.h>

#include <cmath>
#include <random>

#include "darkhole/darkhole.hpp"
#include "sphere_fixture.hpp"

using namespace darkhole;

namespace {
namespace adjoint_test {

/// A command with tens of nm on every active actuator, where a loop would be after some iterations.
Vector shaped(const std::vector<int>& active, int count) {
    Vector c = Vector::Zero(count);
    for (int k : active) c(k) = 12e-9 * std::sin(0.37 * k) + 4e-9 * std::cos(0.11 * k);
    return c;
}
Vector random_vector(Eigen::Index n, unsigned seed) {
    std::mt19937 random(seed);
    std::normal_distribution<double> normal;
    Vector v(n);
    for (Eigen::Index k = 0; k < n; ++k) v(k) = normal(random);
    return v;
}
ComplexVector random_field(Eigen::Index n, unsigned seed) {
    return random_vector(n, seed).cast<Complex>() + Complex(0, 1) * random_vector(n, seed + 1).cast<Complex>();
}
/// A full command with heights `v` (m) on the response's active actuators.
Vector on_actuators(const std::vector<int>& actuators, int count, const Vector& v) {
    Vector c = Vector::Zero(count);
    for (std::size_t i = 0; i < actuators.size(); ++i) c(actuators[i]) = v(static_cast<Eigen::Index>(i));
    return c;
}

/// Checks G·v against central differences of `field` (the model's dark-hole rows at a command) along v, δ·v 0.1 pm
/// rms; and Re⟨G·v, u⟩ = ⟨v, Re(Gᴴ·u)⟩ for random u (the transpose of the product, to rounding).
template <class C, class Field>
void check_products(ModelResponse<C>& response, const Vector& command, Field&& field) {
    response.linearize(command);
    const auto n = static_cast<Eigen::Index>(response.actuators().size());
    const Vector v = random_vector(n, 7);
    const double step = 1e-13;
    const Vector dv = on_actuators(response.actuators(), response.actuator_count(), step * v);
    const ComplexVector fd = (field(command + dv) - field(command - dv)) / (2 * step);
    const ComplexVector gv = response.times(v);
    REQUIRE(gv.size() == response.rows());
    const double error = (gv - fd).norm() / fd.norm();
    MESSAGE("G·v against central differences: ", error, " relative");
    CHECK(error < 1e-5);
    const ComplexVector u = random_field(response.rows(), 11);
    const double left = (gv.conjugate().cwiseProduct(u)).sum().real(), right = v.dot(response.adjoint_times(u));
    MESSAGE("Re<Gv, u> ", left, ", <v, Re(G^H u)> ", right);
    CHECK(std::abs(left - right) < 1e-12 * gv.norm() * u.norm());
}

}  // namespace adjoint_test
}  // namespace

TEST_CASE("the model's response: G·v is the field's derivative along v and Re(Gᴴ·u) its transpose, through DMs in and out of the pupil, a band and a registration") {
    const auto bench = test::small_sphere(sphere::Source::internal, 64, 64);
    const auto model = bench.aplc_model().with_aberrations(sphere::paper_aberrations(bench));
    const Region dh = test::small_half_dark_hole(bench.detector);
    const Vector command = adjoint_test::shaped(model.active_actuators(), model.actuator_count());
    SUBCASE("one DM in the pupil") {
        ModelResponse<LyotCoronagraph> response(model, dh);
        adjoint_test::check_products(response, command, model_field(model, dh));
    }
    SUBCASE("a second DM 0.5 m after the pupil") {
        const auto wide = sphere::bench({.pupil_pixels = 64, .detector_pixels = 64,
                                         .pupil_grid_pixels = sphere::pupil_grid_for_second_dm(64, 0.5, 0.04, sphere::wavelength_m)});
        const auto two = wide.two_dm_model(0.5, 0.04).with_aberrations(sphere::paper_aberrations(wide));
        ModelResponse<LyotCoronagraph> response(two, dh);
        CHECK(response.dm_columns().size() == 2);
        adjoint_test::check_products(response, adjoint_test::shaped(two.active_actuators(), two.actuator_count()), model_field(two, dh));
    }
    SUBCASE("a 10 % band in three sub-bands, weighted") {
        const PolychromaticModel<LyotCoronagraph> band(model, Band::uniform(sphere::wavelength_m, 0.1, 3));
        const std::vector<double> weights = {0.5, 0.3, 0.2};
        ModelResponse<LyotCoronagraph> response(band, dh, weights);
        adjoint_test::check_products(response, command, band_model_field(band, dh, weights));
    }
    SUBCASE("a detector shifted by (0.3, −0.2) px and turned by 0.5°") {
        const DetectorPlacement placement = DetectorPlacement::of(bench.detector).moved(0.3, -0.2, 0.5 * pi / 180);
        const Region on_detector = half_dark_hole(placement.detector_grid(64, 64), Side::right, 2.85, 5.0, 8.0);
        const Registration registration = Registration::of(model, placement, on_detector);
        ModelResponse<LyotCoronagraph> response(model, registration);
        adjoint_test::check_products(response, command, model_field(model, registration));
    }
}

TEST_CASE("adjoint EFC on the SPHERE half dark hole: without bounds, the step of Efc<Tikhonov> at the same α around the same command") {
    const auto bench = test::small_sphere(sphere::Source::internal, 64, 64);
    const auto model = bench.aplc_model().with_aberrations(sphere::paper_aberrations(bench));
    const auto truth = model.with_aberrations(sphere::paper_aberrations(bench, 3));
    const Region dh = test::small_half_dark_hole(bench.detector);
    const Vector command = adjoint_test::shaped(model.active_actuators(), model.actuator_count());
    // the reference: the Jacobian column by column through whole propagations, decomposed by Efc
    const Jacobian g = jacobian_by_propagation(model, dh, command);
    const Field e = truth.detector_field(command);
    FieldEstimate estimate{ComplexVector(dh.count()), Eigen::Array<bool, Eigen::Dynamic, 1>::Constant(dh.count(), true)};
    const auto pixels = dh.indices();
    for (std::size_t p = 0; p < pixels.size(); ++p) estimate.field(static_cast<Eigen::Index>(p)) = e(pixels[p]);
    for (Eigen::Index p = 0; p < estimate.valid.size(); p += 9) estimate.valid(p) = false;  // some pixels left out
    const Vector weights = radial_weights(dh, {{0.0, 4.0, 3.0}});
    // α = 3e-2 keeps the test short; the benchmarks compare α = 1e-2 too, at 256 pupil pixels
    const double alpha = 3e-2;
    const EfcOptions options{.gain = 0.6, .pixel_weights = weights};
    Efc<Tikhonov> efc(g, {alpha}, options);
    AdjointEfc<LyotCoronagraph> adjoint(ModelResponse<LyotCoronagraph>(model, dh), {alpha}, options);
    const Vector expected = efc.step(estimate);
    const Correction c = adjoint.correct(estimate, command);
    Vector step(expected.size());
    for (std::size_t k = 0; k < g.actuators.size(); ++k)
        step(static_cast<Eigen::Index>(k)) = c.command(g.actuators[k]) - command(g.actuators[k]);
    const double difference = (step - expected).norm() / expected.norm();
    MESSAGE("α = ", alpha, ": adjoint step against Efc<Tikhonov>: ", difference, " relative; s_max ", adjoint.last_solve().largest_singular_value,
            " against ", efc.singular_values()(0), "; ", adjoint.last_solve().lanczos_steps, " Lanczos steps, ", adjoint.last_solve().iterations,
            " conjugate-gradient iterations");
    CHECK(difference < 1e-6);
    CHECK(adjoint.last_solve().largest_singular_value == doctest::Approx(efc.singular_values()(0)).epsilon(1e-9).scale(0));
    // the correction moves the active actuators only
    for (const auto& d : sphere::dead_actuators()) CHECK(c.command(d.index) == command(d.index));
    CHECK(c.clipped == 0);
    CHECK(c.pixels_used == estimate.valid.count());
}

namespace {

/// min ½·yᵀHy + bᵀy over lower ≤ y ≤ upper (0 inside) by the primal active-set method: the free variables' equations
/// solved exactly, a blocking bound added on the way, a bound released when its multiplier has the wrong sign.
Vector box_qp(const Eigen::MatrixXd& h, const Vector& b, const Vector& lower, const Vector& upper) {
    const Eigen::Index n = b.size();
    Vector y = Vector::Zero(n);
    std::vector<int> state(static_cast<std::size_t>(n), 0);  // −1 at lower, +1 at upper, 0 free
    for (int round = 0; round < 10 * n; ++round) {
        std::vector<Eigen::Index> free;
        for (Eigen::Index i = 0; i < n; ++i)
            if (state[static_cast<std::size_t>(i)] == 0) free.push_back(i);
        Vector target = y;
        if (!free.empty()) {
            const auto f = static_cast<Eigen::Index>(free.size());
            Eigen::MatrixXd hff(f, f);
            Vector rhs(f);
            for (Eigen::Index a = 0; a < f; ++a) {
                rhs(a) = -b(free[a]);
                for (Eigen::Index i = 0; i < n; ++i)
                    if (state[static_cast<std::size_t>(i)] != 0) rhs(a) -= h(free[a], i) * y(i);
                for (Eigen::Index c = 0; c < f; ++c) hff(a, c) = h(free[a], free[c]);
            }
            const Vector yf = hff.ldlt().solve(rhs);
            for (Eigen::Index a = 0; a < f; ++a) target(free[a]) = yf(a);
        }
        // walk from y towards the target as far as the box allows
        double t = 1.0;
        Eigen::Index blocking = -1;
        for (Eigen::Index i : free) {
            const double d = target(i) - y(i);
            if (d > 0 && y(i) + d > upper(i) && (upper(i) - y(i)) / d < t) t = (upper(i) - y(i)) / d, blocking = i;
            if (d < 0 && y(i) + d < lower(i) && (lower(i) - y(i)) / d < t) t = (lower(i) - y(i)) / d, blocking = i;
        }
        y += t * (target - y);
        if (blocking >= 0) {
            const bool up = target(blocking) > y(blocking) || std::abs(y(blocking) - upper(blocking)) < std::abs(y(blocking) - lower(blocking));
            y(blocking) = up ? upper(blocking) : lower(blocking);
            state[static_cast<std::size_t>(blocking)] = up ? 1 : -1;
            continue;
        }
        // at the free variables' minimum: release the bound whose multiplier has the wrong sign the most
        const Vector gradient = h * y + b;
        Eigen::Index release = -1;
        double worst = 0;
        for (Eigen::Index i = 0; i < n; ++i) {
            const int s = state[static_cast<std::size_t>(i)];
            const double wrong = s == -1 ? -gradient(i) : s == 1 ? gradient(i) : 0.0;  // wants to leave its bound
            if (wrong > worst) worst = wrong, release = i;
        }
        if (release < 0) return y;
        state[static_cast<std::size_t>(release)] = 0;
    }
    FAIL("the active-set method did not converge");
    return y;
}

}  // namespace

TEST_CASE("adjoint EFC with stroke and step limits: the bound-constrained least-squares step of a small bench, solved apart by an active-set method") {
    // a 12 × 12 DM (about 100 actuators) keeps the written-out solve small
    auto bench = test::small_sphere(sphere::Source::internal, 64, 64);
    DmGeometry coarse{.actuators_across = 12, .pitch = 1.0 / 11.0, .coupling = 0.15, .support_radius = 2.5};
    const OpticalModel<LyotCoronagraph> model(LyotCoronagraph(bench.pupil_grid, bench.detector, bench.fpm, bench.lyot_stop),
                                              bench.pupil * bench.apodizer, DeformableMirror(bench.pupil_grid, coarse), sphere::wavelength_m,
                                              sphere::paper_aberrations(bench));
    const Region dh = test::small_half_dark_hole(bench.detector);
    const Vector command = 0.3 * adjoint_test::shaped(model.active_actuators(), model.actuator_count());
    const Jacobian g = jacobian_by_propagation(model, dh, command);
    const Field e = model.detector_field(command);
    FieldEstimate estimate{ComplexVector(dh.count()), Eigen::Array<bool, Eigen::Dynamic, 1>::Constant(dh.count(), true)};
    const auto pixels = dh.indices();
    for (std::size_t p = 0; p < pixels.size(); ++p) estimate.field(static_cast<Eigen::Index>(p)) = e(pixels[p]);
    const double alpha = 1e-2;
    AdjointEfc<LyotCoronagraph> free(ModelResponse<LyotCoronagraph>(model, dh), {alpha}, {.gain = 1.0});
    const Vector unbounded = free.step(estimate, command);
    // limits that bind on a part of the actuators: a stroke below the largest height the free step reaches, a
    // step limit below its largest change
    const auto n = static_cast<Eigen::Index>(g.actuators.size());
    Vector now(n);
    for (Eigen::Index k = 0; k < n; ++k) now(k) = command(g.actuators[static_cast<std::size_t>(k)]);
    const double stroke = 0.6 * (now + unbounded).cwiseAbs().maxCoeff(), step_limit = 0.5 * unbounded.cwiseAbs().maxCoeff();
    REQUIRE(now.cwiseAbs().maxCoeff() < stroke);
    AdjointEfc<LyotCoronagraph> bounded(ModelResponse<LyotCoronagraph>(model, dh), {alpha},
                                        {.gain = 1.0, .stroke_limit_m = stroke, .step_limit_m = step_limit});
    const Correction c = bounded.correct(estimate, command);
    // apart: ½·Δaᵀ(AᵀA + (α·s_max)²)·Δa + (Aᵀx)ᵀ·Δa over the box, A = [Re G; Im G] of the explicit Jacobian
    Eigen::MatrixXd a(2 * g.matrix.rows(), n);
    a << g.matrix.real(), g.matrix.imag();
    Vector x(2 * g.matrix.rows());
    x << estimate.field.real(), estimate.field.imag();
    const double smax = Eigen::JacobiSVD<Eigen::MatrixXd>(a).singularValues()(0);
    const Eigen::MatrixXd h = a.transpose() * a + std::pow(alpha * smax, 2) * Eigen::MatrixXd::Identity(n, n);
    const Vector lower = (-stroke - now.array()).max(-step_limit).matrix(), upper = (stroke - now.array()).min(step_limit).matrix();
    const Vector expected = box_qp(h, a.transpose() * x, lower, upper);
    Vector got(n);
    for (Eigen::Index k = 0; k < n; ++k) got(k) = c.command(g.actuators[static_cast<std::size_t>(k)]) - now(k);
    const Eigen::Index at_bounds = ((expected - lower).array().abs() < 1e-15 || (expected - upper).array().abs() < 1e-15).count();
    const double difference = (got - expected).norm() / expected.norm();
    const auto cost = [&](const Vector& y) { return 0.5 * y.dot(h * y) + (a.transpose() * x).dot(y); };
    MESSAGE("cost of the L-BFGS-B step ", cost(got), ", of the active-set step ", cost(expected), ", of none ", cost(Vector::Zero(n)));
    MESSAGE(n, " actuators, ", at_bounds, " at a bound; L-BFGS-B against the active-set solve: ", difference, " relative (",
            bounded.last_solve().bounded_evaluations, " L-BFGS-B evaluations, ", bounded.last_solve().iterations, " conjugate-gradient iterations)");
    CHECK(at_bounds > 0);
    CHECK(difference < 1e-6);
    CHECK(((got - lower).array() >= -1e-18).all());
    CHECK(((upper - got).array() >= -1e-18).all());
    CHECK((got - unbounded).norm() > 1e-2 * unbounded.norm());  // the bounds changed the step
    // with a gain g the limits hold for the applied step g·y: y is the box's minimiser with the box divided by g
    AdjointEfc<LyotCoronagraph> half(ModelResponse<LyotCoronagraph>(model, dh), {alpha}, {.gain = 0.5, .stroke_limit_m = stroke, .step_limit_m = step_limit});
    const Correction ch = half.correct(estimate, command);
    Vector applied(n);
    for (Eigen::Index k = 0; k < n; ++k) applied(k) = ch.command(g.actuators[static_cast<std::size_t>(k)]) - now(k);
    const Vector expected_half = 0.5 * box_qp(h, a.transpose() * x, lower / 0.5, upper / 0.5);
    MESSAGE("gain 0.5: ", (applied - expected_half).norm() / expected_half.norm());
    CHECK((applied - expected_half).norm() < 1e-6 * expected_half.norm());
    CHECK(((applied - lower).array() >= -1e-18).all());
    CHECK(((upper - applied).array() >= -1e-18).all());
}

TEST_CASE("adjoint EFC refuses what it cannot use, naming the argument") {
    const auto bench = test::small_sphere(sphere::Source::internal, 64, 64);
    const auto model = bench.aplc_model();
    const Region dh = test::small_half_dark_hole(bench.detector);
    const ModelResponse<LyotCoronagraph> response(model, dh);
    CHECK_THROWS_WITH_AS(AdjointEfc<LyotCoronagraph>(response, {-1.0}), doctest::Contains("alpha"), Error);
    CHECK_THROWS_WITH_AS(AdjointEfc<LyotCoronagraph>(response, {1e-3}, {.gain = 3.0}), doctest::Contains("gain"), Error);
    CHECK_THROWS_WITH_AS(AdjointEfc<LyotCoronagraph>(response, {1e-3}, {.dms = {{}, {}}}), doctest::Contains("EfcOptions dms"), Error);
    CHECK_THROWS_WITH_AS(AdjointEfc<LyotCoronagraph>(response, {1e-3}, {.pixel_weights = Vector::Ones(3)}), doctest::Contains("pixel_weights"), Error);
    CHECK_THROWS_WITH_AS(AdjointEfc<LyotCoronagraph>(response, {1e-3}, {}, {.tolerance = 0}), doctest::Contains("tolerance"), Error);
    AdjointEfc<LyotCoronagraph> controller(response, {1e-3});
    const FieldEstimate short_estimate{ComplexVector::Zero(3), Eigen::Array<bool, Eigen::Dynamic, 1>::Constant(3, true)};
    CHECK_THROWS_WITH_AS((void)controller.correct(short_estimate, model.flat_command()), doctest::Contains("AdjointEfc estimate"), Error);
    CHECK_THROWS_WITH_AS((void)controller.correct(short_estimate, Vector::Zero(4)), doctest::Contains("AdjointEfc command"), Error);
    ModelResponse<LyotCoronagraph> unlinearized(model, dh);
    CHECK_THROWS_WITH_AS((void)unlinearized.times(Vector::Zero(static_cast<Eigen::Index>(model.active_actuators().size()))),
                         doctest::Contains("linearize"), Error);
    CHECK_THROWS_WITH_AS(ModelResponse<LyotCoronagraph>(model, Region(FocalGrid(2.0, 16), BoolMap::Constant(16, 16, true))),
                         doctest::Contains("ModelResponse dark_hole"), Error);
}
