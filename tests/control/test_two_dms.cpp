#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>

#include "darkhole/darkhole.hpp"
#include "jacobian_check.hpp"
#include "sphere_fixture.hpp"

using namespace darkhole;

namespace {
namespace two_dm_test {

constexpr double distance_m = 0.5, beam_m = 0.04;

/// The small SPHERE bench on a grid with room for what a DM 0.5 m out of the pupil spreads.
sphere::Bench bench() {
    return sphere::bench({.pupil_pixels = 96, .detector_pixels = 64,
                          .pupil_grid_pixels = sphere::pupil_grid_for_second_dm(96, distance_m, beam_m, sphere::wavelength_m)});
}

/// A command with both DMs shaped (tens of nm), where a re-linearising loop would be.
Vector shaped(const OpticalModel<LyotCoronagraph>& model) {
    Vector c = model.flat_command();
    for (int k : model.active_actuators()) c(k) = 15e-9 * std::sin(0.37 * k) + 5e-9 * std::cos(0.11 * k);
    return c;
}

}  // namespace two_dm_test
}  // namespace

TEST_CASE("a DM in the pupil given as a list is today's model bit for bit, and a flat second DM there changes nothing") {
    const auto bench = test::small_sphere();
    const auto one = bench.aplc_model().with_aberrations(sphere::paper_aberrations(bench, 2));
    const LyotCoronagraph coronagraph(bench.pupil_grid, bench.detector, bench.fpm, bench.lyot_stop);
    const OpticalModel<LyotCoronagraph> listed(coronagraph, bench.pupil, bench.apodizer, {PlacedDm{DeformableMirror(bench.pupil_grid, bench.dm), 0.0}},
                                               0.0, sphere::wavelength_m, one.aberrations());
    DmGeometry clean = bench.dm;
    clean.dead.clear();
    const OpticalModel<LyotCoronagraph> two(coronagraph, bench.pupil * bench.apodizer, Image(),
                                            {PlacedDm{DeformableMirror(bench.pupil_grid, bench.dm), 0.0},
                                             PlacedDm{DeformableMirror(bench.pupil_grid, clean), 0.0}},
                                            0.0, sphere::wavelength_m, one.aberrations());
    Vector c = one.flat_command();
    for (int k : one.dm().active_actuators()) c(k) = 10e-9 * std::sin(0.3 * k);
    Vector c2 = two.flat_command();
    c2.head(c.size()) = c;
    CHECK((listed.detector_field(c) == one.detector_field(c)).all());
    CHECK((two.detector_field(c2) == one.detector_field(c)).all());

    // The listed model's Jacobian is today's to the last bit. With a second DM in the same plane the first DM's
    // columns are today's Jacobian, and the second DM's are the first's wherever both have a working actuator (the
    // same influence functions), to rounding: the Babinet products run over batches of columns that now mix DMs.
    const Region dh = test::small_half_dark_hole(bench.detector);
    const Jacobian j1 = jacobian(one, dh, c), j2 = jacobian(two, dh, c2);
    CHECK((jacobian(listed, dh, c).matrix.array() == j1.matrix.array()).all());
    REQUIRE(j2.dm_columns.size() == 2);
    const Eigen::Index n1 = j1.matrix.cols();
    CHECK(j2.dm_columns[1] == n1);
    CHECK(j2.actuator_count == 2 * one.dm().actuator_count());
    const auto same = [](const auto& a, const auto& b) { return (a - b).norm() <= 1e-12 * b.norm(); };
    CHECK(same(j2.matrix.leftCols(n1), j1.matrix));
    Eigen::Index matched = 0;
    for (Eigen::Index k = 0; k < n1; ++k) {
        const auto it = std::find(j2.actuators.begin() + n1, j2.actuators.end(), j1.actuators[static_cast<std::size_t>(k)] + one.dm().actuator_count());
        REQUIRE(it != j2.actuators.end());
        const auto col = static_cast<Eigen::Index>(it - j2.actuators.begin());
        matched += same(j2.matrix.col(col), j1.matrix.col(k));
    }
    CHECK(matched == n1);
}

TEST_CASE("two DMs: phase-only mirrors and the propagations between them keep the light's energy") {
    const auto bench = two_dm_test::bench();
    const LyotCoronagraph coronagraph(bench.pupil_grid, bench.detector, bench.fpm, bench.lyot_stop);
    // no apodizer after the DMs: what enters the coronagraph has the pupil's energy, whatever the DMs do
    DmGeometry second = bench.dm;
    second.dead.clear();
    const OpticalModel<LyotCoronagraph> model(coronagraph, bench.pupil, Image(),
                                              {PlacedDm{DeformableMirror(bench.pupil_grid, bench.dm), 0.0},
                                               PlacedDm{DeformableMirror(bench.pupil_grid, second), two_dm_test::distance_m}},
                                              two_dm_test::beam_m, sphere::wavelength_m);
    // (to what the grid loses: the discrete propagator's kernel reaches a little beyond the lateral walk the grid's
    // margin is sized for, so ~1e-5 of the light leaves the array)
    const Field e = model.entrance_field(two_dm_test::shaped(model));
    CHECK(e.abs2().sum() == doctest::Approx(bench.pupil.square().sum()).epsilon(1e-4).scale(0));
    // the DM out of the pupil does act: its phase comes back partly as amplitude (Talbot)
    const Vector only_second = model.command_for_dm(model.dm_command(two_dm_test::shaped(model), 1), 1);
    const Image amplitude = model.entrance_field(only_second).abs();
    CHECK((amplitude - bench.pupil).abs().maxCoeff() > 1e-3);
}

TEST_CASE("a sinusoid on a DM z from the pupil comes back as amplitude −φ₀·sin(πλzf²) and phase φ₀·cos(πλzf²)") {
    // Talbot: after the DM the field is 1 + iφ₀·cos(2πfx); carried the −z back to the pupil, the spatial frequency f
    // takes exp(iπλzf²) (this library's transfer function exp(−iπλz'f²) over z' = −z), so the pupil sees
    // 1 − φ₀·sin(πλzf²)·cos(2πfx) + iφ₀·cos(πλzf²)·cos(2πfx), with φ₀ = 4πh/λ of the surface's amplitude h.
    // The sign of the amplitude fixes the sign of the propagation, which energy and the box tests do not.
    const auto bench = two_dm_test::bench();
    const LyotCoronagraph coronagraph(bench.pupil_grid, bench.detector, bench.fpm, bench.lyot_stop);
    const Image pupil = circular_aperture(bench.pupil_grid);
    DmGeometry clean = bench.dm;
    clean.dead.clear();
    const int k = 12;  // cycles across the beam
    const double f = k / two_dm_test::beam_m, lambda = sphere::wavelength_m;
    const Image x = bench.pupil_grid.x(), r = (x.square() + bench.pupil_grid.y().square()).sqrt();
    const Image inside = (r < 0.35).cast<double>();  // far from the pupil's edge and its Fresnel ringing
    const Image c = (2 * pi * k * x).cos(), s = (2 * pi * k * x).sin();
    Eigen::Matrix2d normal;
    normal << (c * c * inside).sum(), (c * s * inside).sum(), (c * s * inside).sum(), (s * s * inside).sum();
    const auto cosine = [&](const Image& map) {  // the cos(2πkx) coefficient of `map` inside, by least squares
        return normal.ldlt().solve(Eigen::Vector2d((map * c * inside).sum(), (map * s * inside).sum()))(0);
    };
    for (const double z : {two_dm_test::distance_m, -two_dm_test::distance_m}) {
        const OpticalModel<LyotCoronagraph> model(coronagraph, pupil, Image(),
                                                  {PlacedDm{DeformableMirror(bench.pupil_grid, clean), 0.0},
                                                   PlacedDm{DeformableMirror(bench.pupil_grid, clean), z}},
                                                  two_dm_test::beam_m, lambda);
        Vector second(model.dm(1).actuator_count());
        for (int a = 0; a < second.size(); ++a) second(a) = 0.5e-9 * std::cos(2 * pi * k * model.dm(1).actuator_x(a));
        const Vector command = model.command_for_dm(second, 1);
        const double phi0 = 4 * pi / lambda * cosine(model.dm(1).surface(second));
        REQUIRE(phi0 > 0.5 * 4 * pi / lambda * 0.5e-9);
        const Field flat = model.entrance_field(model.flat_command());
        const Field ratio = (model.entrance_field(command) - flat) / (flat + (inside == 0).cast<Complex>());
        const double theta = pi * lambda * z * f * f;
        const double amplitude = cosine(ratio.real()), phase = cosine(ratio.imag());
        CAPTURE(z);
        MESSAGE("z = ", z, " m: amplitude ", amplitude, " (closed form ", -phi0 * std::sin(theta), "), phase ", phase, " (closed form ",
                phi0 * std::cos(theta), ")");
        CHECK(amplitude == doctest::Approx(-phi0 * std::sin(theta)).epsilon(0.005).scale(0));  // measured 3e-4 apart
        CHECK(phase == doctest::Approx(phi0 * std::cos(theta)).epsilon(0.005).scale(0));
    }
}

TEST_CASE("the light meets the DMs in the order of their planes, whatever the command's order") {
    const auto bench = two_dm_test::bench();
    const LyotCoronagraph coronagraph(bench.pupil_grid, bench.detector, bench.fpm, bench.lyot_stop);
    DmGeometry second = bench.dm;
    second.dead.clear();
    const auto model = [&](bool hodm_first) {
        std::vector<PlacedDm> dms{{DeformableMirror(bench.pupil_grid, bench.dm), 0.0}, {DeformableMirror(bench.pupil_grid, second), -two_dm_test::distance_m}};
        if (!hodm_first) std::swap(dms[0], dms[1]);
        return OpticalModel<LyotCoronagraph>(coronagraph, bench.pupil, bench.apodizer, dms, two_dm_test::beam_m, sphere::wavelength_m,
                                             sphere::paper_aberrations(bench, 4));
    };
    const auto a = model(true), b = model(false);
    CHECK(a.light_order() == std::vector<std::size_t>{1, 0});
    CHECK(b.light_order() == std::vector<std::size_t>{0, 1});
    const Vector c = two_dm_test::shaped(a);
    Vector swapped(c.size());
    const Eigen::Index n = a.dm(0).actuator_count();
    swapped << c.tail(n), c.head(n);
    const Field ea = a.detector_field(c), eb = b.detector_field(swapped);
    CHECK((ea - eb).abs().maxCoeff() <= 1e-12 * ea.abs().maxCoeff());
    // the side matters: the second DM as far after the pupil (met after the HODM) gives another field
    const auto after = OpticalModel<LyotCoronagraph>(coronagraph, bench.pupil, bench.apodizer,
                                                     {PlacedDm{DeformableMirror(bench.pupil_grid, bench.dm), 0.0},
                                                      PlacedDm{DeformableMirror(bench.pupil_grid, second), two_dm_test::distance_m}},
                                                     two_dm_test::beam_m, sphere::wavelength_m, sphere::paper_aberrations(bench, 4));
    CHECK((after.detector_field(c) - ea).abs().maxCoeff() > 1e-3 * ea.abs().maxCoeff());
}

TEST_CASE("two-DM Jacobian agrees with central finite differences of the non-linear model") {
    const auto bench = two_dm_test::bench();
    const Region dh = test::small_half_dark_hole(bench.detector);
    // the second DM after the pupil (the HODM's columns propagate to it and back) and before it (they do not)
    for (const double z : {two_dm_test::distance_m, -two_dm_test::distance_m}) {
        const auto model = bench.two_dm_model(z, two_dm_test::beam_m).with_aberrations(sphere::paper_aberrations(bench, 4));
        REQUIRE(model.dm_count() == 2);
        CHECK(model.light_order() == (z > 0 ? std::vector<std::size_t>{0, 1} : std::vector<std::size_t>{1, 0}));
        // (before the pupil, around shaped DMs only: around flat ones no column takes another path)
        const std::vector<Vector> states = z > 0 ? std::vector<Vector>{model.flat_command(), two_dm_test::shaped(model)}
                                                 : std::vector<Vector>{two_dm_test::shaped(model)};
        for (const Vector& around : states) {
            const Jacobian g = jacobian(model, dh, around);
            REQUIRE(g.matrix.cols() == static_cast<Eigen::Index>(model.active_actuators().size()));
            const test::FiniteDifferences differences = test::finite_differences(model, g, 61);
            const Eigen::MatrixXcd fast = test::differenced_columns(g, differences);
            const test::FiniteDifferenceErrors fd = test::column_errors(fast, differences, g);
            // Over the columns together: the columns of actuators at the pupil's edge are weak (1 % of a typical
            // column's norm), and there the boxes' wrap-around reaches 2 % of the column.
            MESSAGE("two DMs, z = ", z, " m: rms relative difference to central finite differences ", fd.joint, ", worst column ", fd.worst);
            CHECK(fd.on_later_dms > 5);
            CHECK(fd.joint < 1e-3);  // measured 2.5e-4 to 2.6e-4
            CHECK(fd.worst < 0.03);  // measured 0.009 to 0.021
            // What limits the fast columns is the box: the same columns propagated over the whole grid
            // (`actuator_field`, i·4π/λ times the coronagraph's field) are the derivative at the one-DM tolerance.
            const DmPlaneFields through = model.dm_plane_fields(around);
            Eigen::MatrixXcd whole_grid(fast.rows(), fast.cols());
            for (Eigen::Index j = 0; j < fast.cols(); ++j) {
                const int actuator = g.actuators[static_cast<std::size_t>(differences.columns[static_cast<std::size_t>(j)])];
                const Field column = model.coronagraph().detector_field(model.actuator_field(through, actuator)) *
                                     (Complex(0.0, 4 * pi / model.wavelength_m()) * model.field_scale());
                for (std::size_t p = 0; p < g.pixels.size(); ++p) whole_grid(static_cast<Eigen::Index>(p), j) = column(g.pixels[p]);
            }
            const test::FiniteDifferenceErrors whole = test::column_errors(whole_grid, differences, g);
            const double box = (fast - whole_grid).norm() / whole_grid.norm();
            MESSAGE("  whole-grid columns to finite differences: rms ", whole.joint, ", worst ", whole.worst, "; fast columns to whole-grid ones: rms ", box);
            CHECK(whole.worst < 1e-6);  // measured 4e-8
            CHECK(box == doctest::Approx(fd.joint).epsilon(0.05).scale(0));  // the fast columns' error is the box's
        }
    }
}

TEST_CASE("an out-of-pupil actuator's response propagated in its box equals the whole-grid propagation") {
    const auto bench = two_dm_test::bench();
    for (const double z : {two_dm_test::distance_m, -two_dm_test::distance_m}) {
        const auto model = bench.two_dm_model(z, two_dm_test::beam_m).with_aberrations(sphere::paper_aberrations(bench, 4));
        const DmPlaneFields through = model.dm_plane_fields(two_dm_test::shaped(model));
        CAPTURE(z);
        if (z > 0) {
            CHECK(model.box_size(1) < model.box_size(0));  // DM 2's light meets one propagation, DM 1's two
            CHECK(model.box_size(0) < model.pupil_grid().size());
        } else {
            CHECK(model.box_size(0) == 0);  // DM 2 comes first: the HODM's light meets no propagation
            CHECK(model.box_size(1) < model.pupil_grid().size());
        }
        for (int k : {model.active_actuators()[40], model.active_actuators()[600], model.active_actuators()[1500], model.active_actuators()[2600]}) {
            const Field full = model.actuator_field(through, k);
            const FieldPatch patch = model.actuator_patch(through, k);
            Field placed = Field::Zero(full.rows(), full.cols());
            placed.block(patch.row0, patch.col0, patch.values.rows(), patch.values.cols()) = patch.values;
            CAPTURE(k);
            CHECK(std::sqrt((placed - full).abs2().sum() / full.abs2().sum()) < 5e-3);
        }
    }
}

TEST_CASE("EFC with per-DM weights solves the weighted Tikhonov problem, and per-DM limits hold") {
    // two "DMs" of 6 and 4 columns on a random Jacobian; DM 2's weight 3
    std::srand(11);
    Jacobian g;
    g.matrix = Eigen::MatrixXcd::Random(30, 10);
    for (int k = 0; k < 10; ++k) g.actuators.push_back(k);
    g.actuator_count = 10;
    for (Eigen::Index p = 0; p < 30; ++p) g.pixels.push_back(p);
    g.command = Vector::Zero(10);
    g.dm_columns = {0, 6};
    const ComplexVector e = ComplexVector::Random(30);
    const FieldEstimate estimate{e, Eigen::Array<bool, Eigen::Dynamic, 1>::Constant(30, true), {}};
    const double alpha = 0.1, weight = 3.0;
    Efc<Tikhonov> efc(g, {alpha}, {.gain = 1.0, .dms = {{.weight = 1.0}, {.weight = weight}}});

    // independent: with W = diag(1…1, 3…3) and Gw = [Re; Im](G)·W, Δa = −W·(Gwᵀ·Gw + (α·s_max)²)⁻¹·Gwᵀ·x
    Eigen::MatrixXd gr(60, 10);
    gr << g.matrix.real(), g.matrix.imag();
    Vector w = Vector::Ones(10);
    w.tail(4).setConstant(weight);
    const Eigen::MatrixXd gw = gr * w.asDiagonal();
    const double s_max = Eigen::JacobiSVD<Eigen::MatrixXd>(gw).singularValues()(0);
    Vector x(60);
    x << e.real(), e.imag();
    const Eigen::MatrixXd normal = gw.transpose() * gw + std::pow(alpha * s_max, 2) * Eigen::MatrixXd::Identity(10, 10);
    const Vector expected = -(w.asDiagonal() * normal.ldlt().solve(gw.transpose() * x)).eval();
    const Vector step = efc.step(estimate);
    CHECK((step - expected).norm() < 1e-10 * expected.norm());

    // per-DM stroke limits clip each DM at its own limit; a per-DM step limit scales the whole step
    const double small = 0.2 * expected.tail(4).cwiseAbs().maxCoeff();
    Efc<Tikhonov> clipped(g, {alpha}, {.gain = 1.0, .dms = {{.weight = 1.0}, {.weight = weight, .stroke_limit_m = small}}});
    const Correction c = clipped.correct(estimate, Vector::Zero(10));
    CHECK(c.command.tail(4).cwiseAbs().maxCoeff() == doctest::Approx(small).scale(0));
    CHECK((c.command.head(6) - expected.head(6)).norm() < 1e-10 * expected.norm());
    Efc<Tikhonov> stepped(g, {alpha}, {.gain = 1.0, .dms = {{.weight = 1.0, .step_limit_m = small}, {.weight = weight}}});
    const Correction d = stepped.correct(estimate, Vector::Zero(10));
    CHECK(d.step_scale == doctest::Approx(small / expected.head(6).cwiseAbs().maxCoeff()).scale(0));
    CHECK((d.command - d.step_scale * expected).norm() < 1e-10 * expected.norm());

    CHECK_THROWS_WITH_AS(Efc<Tikhonov>(g, {alpha}, {.dms = {{.weight = 1.0}}}), doctest::Contains("EfcOptions dms"), Error);
    CHECK_THROWS_WITH_AS(Efc<Tikhonov>(g, {alpha}, {.dms = {{.weight = 0.0}, {}}}), doctest::Contains("DmControlOptions weight"), Error);
}

TEST_CASE("two DMs: bad input gets clear errors") {
    const auto bench = two_dm_test::bench();
    const LyotCoronagraph coronagraph(bench.pupil_grid, bench.detector, bench.fpm, bench.lyot_stop);
    const auto placed = [&](double z) { return std::vector<PlacedDm>{{DeformableMirror(bench.pupil_grid, bench.dm), 0.0}, {DeformableMirror(bench.pupil_grid, bench.dm), z}}; };
    CHECK_THROWS_WITH_AS(OpticalModel<LyotCoronagraph>(coronagraph, bench.pupil, bench.apodizer, placed(0.3), 0.0, sphere::wavelength_m),
                         doctest::Contains("OpticalModel beam_diameter_m"), Error);
    CHECK_THROWS_WITH_AS(OpticalModel<LyotCoronagraph>(coronagraph, bench.pupil, bench.apodizer, placed(NAN), 0.04, sphere::wavelength_m),
                         doctest::Contains("OpticalModel dm distance_m"), Error);
    CHECK_THROWS_WITH_AS(OpticalModel<LyotCoronagraph>(coronagraph, bench.pupil, bench.apodizer, {}, 0.04, sphere::wavelength_m),
                         doctest::Contains("OpticalModel dms"), Error);
    const auto model = bench.two_dm_model(0.3, 0.04);
    CHECK_THROWS_WITH_AS(model.dm_phase(model.flat_command()), doctest::Contains("OpticalModel::dm_phase"), Error);
    CHECK_THROWS_WITH_AS((void)model.dm(2), doctest::Contains("OpticalModel DM index"), Error);
    CHECK_THROWS_WITH_AS(model.entrance_field(Vector::Zero(41 * 41)), doctest::Contains("one per actuator of every DM"), Error);
    const std::vector<Field> one_factor{model.dm_plane_fields(model.flat_command()).phase_factor.front()};
    CHECK_THROWS_WITH_AS(model.through_dms(model.aberrated_field(), one_factor), doctest::Contains("OpticalModel::through_dms phase_factor"), Error);
    CHECK_THROWS_WITH_AS(model.through_dms_adjoint(model.aberrated_field(), one_factor),
                         doctest::Contains("OpticalModel::through_dms_adjoint phase_factor"), Error);
}
