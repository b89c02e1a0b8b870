#include <doctest/doctest.h>

#include <algorithm>
#include <random>

#include "darkhole/control/jacobian.hpp"
#include "jacobian_check.hpp"
#include "sphere_fixture.hpp"

using namespace darkhole;

namespace {
template <class C>
void check_against_finite_differences(const OpticalModel<C>& model, const Region& dh, const Vector& around) {
    const Jacobian g = jacobian(model, dh, around);
    REQUIRE(g.matrix.rows() == dh.count());
    REQUIRE(g.matrix.cols() == static_cast<Eigen::Index>(model.dm().active_actuators().size()));
    const double worst = test::finite_difference_errors(model, g, 97).worst;
    MESSAGE("largest rms relative difference to central finite differences: ", worst);
    // measured 4.2e-8 (flat and shaped DM): the only check of the Jacobian's scale i·4π/λ·field_scale against the
    // non-linear model, so it must see a factor 1.0001
    CHECK(worst < 1e-6);
}
}  // namespace

TEST_CASE("APLC Jacobian agrees with central finite differences of the non-linear model") {
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model().with_aberrations(sphere::paper_aberrations(bench, 3));
    const Region dh = test::small_half_dark_hole(bench.detector);
    check_against_finite_differences(model, dh, model.flat_command());
    // around a non-flat DM state too: the loop re-linearises there
    Vector shaped = model.flat_command();
    for (int k : model.dm().active_actuators()) shaped(k) = 20e-9 * std::sin(0.37 * k);
    check_against_finite_differences(model, dh, shaped);
}

TEST_CASE("fast Jacobian equals the one-propagation-per-actuator reference for every policy") {
    const auto bench = test::small_sphere(sphere::Source::on_sky);
    const Region dh = test::small_half_dark_hole(bench.detector);
    const auto aplc = bench.aplc_model().with_aberrations(sphere::paper_aberrations(bench, 5));
    Vector command = aplc.flat_command();
    command(aplc.dm().active_actuators()[100]) = 30e-9;
    // a plan built without the aberrations, used on the aberrated model: what a re-linearisation does
    const JacobianPlan<LyotCoronagraph> plan(bench.aplc_model(), dh);
    const Jacobian fast = plan(aplc, command), slow = jacobian_by_propagation(aplc, dh, command);
    CHECK((fast.matrix - slow.matrix).norm() / slow.matrix.norm() < 1e-10);

    // The other policies' exact forms on a coarser pupil: the reference's 1371 propagations are the cost.
    const auto coarse = test::small_sphere(sphere::Source::on_sky, 64);
    const Region coarse_dh = test::small_half_dark_hole(coarse.detector);
    const Image amplitude = coarse.pupil * coarse.apodizer;
    const OpticalModel<PerfectCoronagraph> perfect(PerfectCoronagraph(coarse.pupil_grid, coarse.detector, amplitude, coarse.lyot_stop),
                                                   amplitude, DeformableMirror(coarse.pupil_grid, coarse.dm), sphere::wavelength_m);
    const Eigen::MatrixXcd perfect_reference = jacobian_by_propagation(perfect, coarse_dh, command).matrix;
    CHECK((jacobian(perfect, coarse_dh, command).matrix - perfect_reference).norm() / perfect_reference.norm() < 1e-10);
    const OpticalModel<NoCoronagraph> psf(NoCoronagraph(coarse.pupil_grid, coarse.detector, coarse.lyot_stop), amplitude,
                                          DeformableMirror(coarse.pupil_grid, coarse.dm), sphere::wavelength_m);
    const Eigen::MatrixXcd psf_reference = jacobian_by_propagation(psf, coarse_dh, command).matrix;
    CHECK((jacobian(psf, coarse_dh, command).matrix - psf_reference).norm() / psf_reference.norm() < 1e-10);
}

TEST_CASE("Jacobian rejects a dark hole or command that does not fit the model") {
    const auto bench = test::small_sphere();
    const auto model = bench.aplc_model();
    const Region elsewhere = full_dark_hole(FocalGrid(3.0, 32), 8.0);
    CHECK_THROWS_WITH_AS(jacobian(model, elsewhere, model.flat_command()), doctest::Contains("dark_hole"), Error);
    CHECK_THROWS_WITH_AS(jacobian(model, test::small_half_dark_hole(bench.detector), Vector::Zero(5)),
                         doctest::Contains("command"), Error);
}

TEST_CASE("a Jacobian plan re-linearises any DM state and aberrations of its coronagraph") {
    const auto bench = test::small_sphere(sphere::Source::on_sky, 64);  // a coarse pupil: the reference is costly
    const Region dh = test::small_half_dark_hole(bench.detector);
    const auto perfect_optics = bench.aplc_model();
    const JacobianPlan<LyotCoronagraph> plan(perfect_optics, dh);
    // the low-rank form is in play: fewer mask modes than coefficients, fewer coefficients than mask samples
    const auto [ry, rx] = plan.mask_kernel_ranks();
    const Eigen::Index m = bench.fpm.area_grid().rows();
    CHECK(ry < m);
    CHECK(rx < m);
    CHECK(plan.babinet_modes() < ry * rx);

    // (the test above checks a re-used plan against the propagation reference)
    const auto truth = perfect_optics.with_aberrations(sphere::paper_aberrations(bench, 9));
    Vector shaped = truth.flat_command();
    for (int k : truth.dm().active_actuators()) shaped(k) = 15e-9 * std::cos(0.23 * k);
    const Jacobian g = plan(truth, shaped);
    CHECK((g.matrix.array() == jacobian(truth, dh, shaped).matrix.array()).all());  // a kept plan = a fresh one
    const auto hook = relinearization(truth, dh);  // the loop's re-linearisation hook, on one lazily built plan
    CHECK((hook(shaped).matrix.array() == g.matrix.array()).all());
    CHECK(g.command == shaped);
    CHECK((plan(truth, shaped).matrix.array() == g.matrix.array()).all());  // the plan is not changed by use

    std::vector<Eigen::Index> seen;
    (void)plan(truth, shaped, [&](Eigen::Index done, Eigen::Index total) {
        seen.push_back(done);
        CHECK(total == g.matrix.cols());
    });
    REQUIRE(!seen.empty());
    CHECK(std::is_sorted(seen.begin(), seen.end()));
    CHECK(seen.back() == g.matrix.cols());
}

TEST_CASE("a Jacobian plan refuses a model with another coronagraph") {
    const auto bench = test::small_sphere();
    const Region dh = test::small_half_dark_hole(bench.detector);
    const JacobianPlan<LyotCoronagraph> plan(bench.aplc_model(), dh);
    auto no_patches = test::small_sphere();
    no_patches.lyot_stop = lyot_stop(no_patches.pupil_grid, LyotStopGeometry{});
    CHECK_THROWS_WITH_AS((void)plan(no_patches.aplc_model(), no_patches.aplc_model().flat_command()),
                         doctest::Contains("JacobianPlan model"), Error);
    auto larger_mask = test::small_sphere();
    larger_mask.fpm = OpaqueDisk(2.5);
    CHECK_THROWS_WITH_AS((void)plan(larger_mask.aplc_model(), larger_mask.aplc_model().flat_command()),
                         doctest::Contains("JacobianPlan model"), Error);
    CHECK_THROWS_WITH_AS(JacobianPlan<LyotCoronagraph>(bench.aplc_model(), full_dark_hole(FocalGrid(3.0, 32), 8.0)),
                         doctest::Contains("dark_hole"), Error);
}

TEST_CASE("pivoted Cholesky recovers a positive semi-definite matrix and its rank") {
    std::mt19937 rng(11);
    std::normal_distribution<double> normal;
    for (const Eigen::Index rank : {1, 7, 30}) {
        Eigen::MatrixXcd b(30, rank);
        for (Eigen::Index i = 0; i < b.size(); ++i) b(i) = Complex(normal(rng), normal(rng));
        const Eigen::MatrixXcd a = b * b.adjoint();
        const Eigen::MatrixXcd f = detail::pivoted_cholesky(a, 1e-13);
        CHECK(f.cols() == rank);
        CHECK((f * f.adjoint() - a).norm() / a.norm() < 1e-12);
    }
}
