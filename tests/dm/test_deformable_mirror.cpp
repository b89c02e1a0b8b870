#include <doctest/doctest.h>

#include <cmath>

#include "darkhole/dm/deformable_mirror.hpp"

using namespace darkhole;

TEST_CASE("SPHERE HODM: 1377 of the 41×41 actuators lie in the pupil") {
    const PupilGrid g(200, 8.0);
    const DeformableMirror dm(g, DmGeometry{});
    // Counted independently: lattice points (i, j) ∈ [−20, 20]² within 20 + 1.05 pitches of the centre.
    int expected = 0;
    for (int i = -20; i <= 20; ++i)
        for (int j = -20; j <= 20; ++j) expected += std::hypot(i, j) <= 21.05;
    CHECK(expected == 1377);
    CHECK(dm.actuators_in_pupil().size() == 1377);
    CHECK(dm.active_actuators().size() == 1377);
    CHECK(dm.actuator_count() == 41 * 41);
}

TEST_CASE("a poke: unit height on its actuator, the coupling value on its neighbour") {
    const PupilGrid g(160, 8.0, 161);  // odd array: the central actuator and its neighbours sit on pixel centres
    const DmGeometry geometry{.actuators_across = 11, .pitch = 0.1, .coupling = 0.2};
    const DeformableMirror dm(g, geometry);
    Vector command = Vector::Zero(dm.actuator_count());
    command(dm.index(5, 5)) = 1e-8;
    const Image s = dm.surface(command);
    CHECK(s(80, 80) == doctest::Approx(1e-8).epsilon(1e-12).scale(0));
    CHECK(s(80, 96) == doctest::Approx(0.2e-8).epsilon(1e-12).scale(0));  // one pitch = 16 pixels to the right
    CHECK(s(96, 80) == doctest::Approx(0.2e-8).epsilon(1e-12).scale(0));  // and up
    CHECK(s.maxCoeff() == doctest::Approx(1e-8).epsilon(1e-12).scale(0));
    // Gaussian h(r) = coupling^((r/pitch)²) inside the 3-pitch support, nothing beyond it.
    const Image x = g.x(), y = g.y();
    for (Eigen::Index i = 0; i < s.size(); ++i) {
        const double r2 = (x(i) * x(i) + y(i) * y(i)) / (0.1 * 0.1);
        if (std::abs(r2 - 9.0) < 1e-9) continue;  // on the support's edge, which side of the cut is rounding's
        if (r2 < 9.0)
            CHECK(s(i) == doctest::Approx(1e-8 * std::pow(0.2, r2)).epsilon(1e-12).scale(0));
        else
            CHECK(s(i) == 0.0);
    }
}

TEST_CASE("surface is linear in the command and dead actuators hold their height") {
    const PupilGrid g(64, 8.0);
    DmGeometry geometry{.actuators_across = 9, .pitch = 1.0 / 8};
    geometry.dead = {{40, 5e-9}};
    const DeformableMirror dm(g, geometry);
    CHECK(dm.is_dead(40));
    CHECK(std::find(dm.active_actuators().begin(), dm.active_actuators().end(), 40) == dm.active_actuators().end());
    Vector a = Vector::Random(dm.actuator_count()) * 1e-8, b = Vector::Random(dm.actuator_count()) * 1e-8;
    const Image rest = dm.surface(Vector::Zero(dm.actuator_count()));
    const Image sum = dm.surface(a + b) - rest;
    const Image parts = (dm.surface(a) - rest) + (dm.surface(b) - rest);
    CHECK((sum - parts).abs().maxCoeff() < 1e-22);
    Vector only_dead = Vector::Zero(dm.actuator_count());
    only_dead(40) = 1.0;  // ignored: the actuator is dead
    CHECK((dm.surface(only_dead) - rest).abs().maxCoeff() == 0.0);
    CHECK(rest.maxCoeff() == doctest::Approx(5e-9).epsilon(0.05).scale(0));
    const Vector active = dm.restrict(a);
    CHECK(dm.expand(active).size() == dm.actuator_count());
    CHECK(dm.restrict(dm.expand(active)) == active);
}

TEST_CASE("a sampled influence map reproduces the Gaussian it samples") {
    const PupilGrid g(80, 8.0);
    const DmGeometry geometry{.actuators_across = 9, .pitch = 1.0 / 8, .coupling = 0.3};
    const double sigma2 = -0.5 / std::log(0.3);
    SampledInfluence sampled{Image(121, 121), 20.0};
    for (int r = 0; r < 121; ++r)
        for (int c = 0; c < 121; ++c) {
            const double dx = (c - 60) / 20.0, dy = (r - 60) / 20.0;
            sampled.map(r, c) = std::exp(-(dx * dx + dy * dy) / (2 * sigma2));
        }
    const DeformableMirror gaussian(g, geometry), from_map(g, geometry, sampled);
    Vector command = Vector::Random(gaussian.actuator_count()) * 1e-8;
    const Image a = gaussian.surface(command), b = from_map.surface(command);
    CHECK((a - b).abs().maxCoeff() < 2e-3 * a.abs().maxCoeff());
}

TEST_CASE("DM rejects bad geometry and commands") {
    const PupilGrid g(64, 8.0);
    CHECK_THROWS_WITH_AS(DeformableMirror(g, {.actuators_across = 0}), doctest::Contains("actuators_across"), Error);
    CHECK_THROWS_WITH_AS(DeformableMirror(g, {.pitch = -0.1}), doctest::Contains("pitch"), Error);
    CHECK_THROWS_WITH_AS(DeformableMirror(g, {.coupling = 1.5}), doctest::Contains("coupling"), Error);
    CHECK_THROWS_WITH_AS(DeformableMirror(g, {.support_radius = 0}), doctest::Contains("support_radius"), Error);
    CHECK_THROWS_WITH_AS(DeformableMirror(g, {.dead = {{5000, 0.0}}}), doctest::Contains("dead index"), Error);
    CHECK_THROWS_WITH_AS(DeformableMirror(g, {}, SampledInfluence{Image::Ones(1, 1), 1.0}),
                         doctest::Contains("SampledInfluence map"), Error);
    const DeformableMirror dm(g, {.actuators_across = 9, .pitch = 1.0 / 8});
    CHECK_THROWS_WITH_AS(dm.surface(Vector::Zero(80)), doctest::Contains("surface command: expected 81 heights (one per actuator), got 80"), Error);
    Vector bad = Vector::Zero(81);
    bad(3) = std::nan("");
    CHECK_THROWS_WITH_AS(dm.surface(bad), doctest::Contains("finite"), Error);
    CHECK_THROWS_WITH_AS((void)dm.index(9, 0), doctest::Contains("row/column"), Error);
    CHECK_THROWS_WITH_AS(dm.expand(Vector::Zero(3)), doctest::Contains("active_command"), Error);
}
