#include <doctest/doctest.h>

#include "darkhole/masks/masks.hpp"

using namespace darkhole;

TEST_CASE("circular aperture area equals π D²/4 and edges are grey") {
    const PupilGrid g(200, 8.0, 210);
    const Image disk = circular_aperture(g, 1.0);
    const double area = disk.sum() * g.pixel_size() * g.pixel_size();
    CHECK(area == doctest::Approx(pi / 4).epsilon(1e-4).scale(0));
    const Eigen::Index grey = (disk > 0.01 && disk < 0.99).count();
    CHECK(grey > 0);
    CHECK(grey < 4 * 200 * 2);  // about one pixel wide around a 628-pixel perimeter
}

TEST_CASE("annular aperture area is the difference of two disks") {
    const PupilGrid g(256, 8.0);
    const Image ring = annular_aperture(g, 1.0, 0.3);
    CHECK(ring.sum() * g.pixel_size() * g.pixel_size() == doctest::Approx(pi / 4 * (1 - 0.09)).epsilon(2e-4).scale(0));
}

TEST_CASE("VLT pupil area equals disk − obstruction − spiders within 0.5 %") {
    const PupilGrid g(512, 8.0);
    const Image pupil = vlt_pupil(g);
    const VltGeometry v;
    // Each spider's line lies spider_offset from the centre; its clear length runs between the radii of the
    // obstruction and of the pupil, measured along the line.
    const double d = v.spider_offset_m, r_in = 0.5 * v.obstruction_diameter_m, r_out = 0.5 * v.diameter_m;
    const double spider_length = std::sqrt(r_out * r_out - d * d) - std::sqrt(r_in * r_in - d * d);
    const double analytic = pi * (r_out * r_out - r_in * r_in) - 4 * v.spider_width_m * spider_length;
    const double measured = pupil.sum() * std::pow(v.diameter_m / g.pixels_across(), 2);
    MESSAGE("VLT pupil area ", measured, " m² (analytic ", analytic, " m²)");
    CHECK(std::abs(measured / analytic - 1) < 5e-3);
}

TEST_CASE("VLT spiders lie at the documented offset and open by 101°") {
    const auto s = detail::vlt_spiders(VltGeometry{});
    const auto direction = [](const detail::SpiderSegment& seg) { return std::atan2(seg.by - seg.ay, seg.bx - seg.ax); };
    const double opening = std::remainder(direction(s[0]) - direction(s[1]), 2 * pi);
    CHECK(std::abs(opening) * 180 / pi == doctest::Approx(101.0).epsilon(1e-4).scale(0));  // 101° to within 0.01°
    for (const auto& seg : s) {
        // distance from the origin to the line through a and b
        const double dx = seg.bx - seg.ax, dy = seg.by - seg.ay;
        const double dist = std::abs(seg.ax * dy - seg.ay * dx) / std::hypot(dx, dy);
        CHECK(dist * 8.0 == doctest::Approx(0.4045).epsilon(1e-4).scale(0));  // the documented 0.4045 m, to its 4 digits (0.404505)
    }
}

TEST_CASE("Lyot stop: undersized, obstruction and spiders enlarged, patches opaque") {
    const PupilGrid g(256, 8.0);
    LyotStopGeometry geometry;
    geometry.patches = {{0.3, 0.1, 0.05}};
    const Image stop = lyot_stop(g, geometry);
    const Image x = g.x(), y = g.y();
    const auto at = [&](double px, double py) {
        Eigen::Index row = 0, col = 0;
        ((x - px).square() + (y - py).square()).minCoeff(&row, &col);
        return stop(row, col);
    };
    CHECK(at(0.0, 0.0) == 0.0);      // obstruction
    CHECK(at(0.0, 0.09) == 0.0);     // inside the 20 % obstruction
    CHECK(at(0.0, 0.485) == 0.0);    // outside the 96 % edge
    CHECK(at(0.3, 0.1) == 0.0);      // patch
    CHECK(at(-0.3, 0.2) == 1.0);     // clear
    const Image pupil_like = lyot_stop(g, {.outer_diameter = 1.0, .obstruction_diameter = 0.1395, .spider_width = 0.005});
    CHECK(stop.sum() < pupil_like.sum());
}

TEST_CASE("opaque disk area grid is odd, centred, and holds π r² of area") {
    const OpaqueDisk fpm(2.15, 20.0);
    const FocalGrid g = fpm.area_grid();
    CHECK(g.rows() % 2 == 1);
    CHECK(std::abs(g.x()(g.rows() / 2, g.cols() / 2)) < 1e-15);  // the centre pixel sits on the axis
    CHECK(fpm.area().sum() * g.pixel_size() * g.pixel_size() == doctest::Approx(pi * 2.15 * 2.15).epsilon(1e-3).scale(0));
}

TEST_CASE("dark-hole regions select the pixels the paper describes") {
    const FocalGrid g(3.5, 128);
    const Region full = full_dark_hole(g);
    const Region half = half_dark_hole(g, Side::right);
    const Region left = half_dark_hole(g, Side::left);
    // 31 λ/D at 3.5 px/λD: 108 or 109 columns of pixel centres
    CHECK(std::abs(full.count() - 108 * 108) <= 2 * 109 + 1);
    CHECK((half & left).count() == 0);
    CHECK((half | left).count() == half.count() + left.count());
    // 13 × 31 λ/D at 3.5 px per λ/D: 45 or 46 columns of 108 or 109 rows
    CHECK(half.count() >= 45 * 108);
    CHECK(half.count() <= 46 * 109);
    CHECK((half & full).count() < half.count());  // the half dark hole reaches 15.85 λ/D, past the full one
    const Image x = g.x();
    for (Eigen::Index i : half.indices()) {
        CHECK(x(i) >= 2.85);
        CHECK(x(i) <= 15.85);
    }
    const Region ring = annulus(g, 3.0, 10.0);
    CHECK(ring.count() == doctest::Approx(pi * (100 - 9) * 3.5 * 3.5).epsilon(0.02).scale(0));
    const Region half_ring = half_annulus(g, 3.0, 10.0, Side::top);
    CHECK(half_ring.count() * 2 == ring.count());
    CHECK(ring.minus(half_ring).count() == ring.count() - half_ring.count());
    const Region top = half_dark_hole(g, Side::top);
    CHECK(top.count() == half.count());
}

TEST_CASE("APLC apodizer: the prolate converges and short iterations pass more light") {
    const PupilGrid g(128, 8.0);
    const Image pupil = circular_aperture(g);
    const OpaqueDisk fpm(2.15);
    const AplcApodizer prolate = aplc_apodizer(pupil, g, fpm);
    const AplcApodizer one = aplc_apodizer(pupil, g, fpm, {.iterations = 1});
    CHECK(prolate.converged);
    CHECK(prolate.transmission.maxCoeff() == doctest::Approx(1.0).scale(0));
    CHECK(prolate.eigenvalue > 0.5);
    CHECK(prolate.eigenvalue < 1.0);
    CHECK((one.transmission * pupil).square().sum() > (prolate.transmission * pupil).square().sum());
    MESSAGE("prolate: ", prolate.iterations, " iterations, eigenvalue ", prolate.eigenvalue);
}

TEST_CASE("mask generators reject bad input") {
    const PupilGrid g(64, 8.0);
    CHECK_THROWS_WITH_AS(circular_aperture(g, 1.5), doctest::Contains("circular_aperture diameter: expected a diameter that fits in the pupil array, got 1.5 (the array is 1 D wide)"), Error);
    CHECK_THROWS_WITH_AS(circular_aperture(g, -1.0), doctest::Contains("circular_aperture diameter"), Error);
    CHECK_THROWS_WITH_AS(circular_aperture(g, 1.0, std::nan("")), doctest::Contains("center"), Error);
    CHECK_THROWS_WITH_AS(annular_aperture(g, 1.0, 1.2), doctest::Contains("inner_diameter"), Error);
    CHECK_THROWS_WITH_AS(spider(g, 0, 0, 1, 1, 0.0), doctest::Contains("spider width"), Error);
    CHECK_THROWS_WITH_AS(vlt_pupil(g, {.obstruction_diameter_m = 9.0}), doctest::Contains("obstruction_diameter_m"), Error);
    CHECK_THROWS_WITH_AS(lyot_stop(g, {.outer_diameter = 0.0}), doctest::Contains("outer_diameter"), Error);
    CHECK_THROWS_WITH_AS(lyot_stop(g, {.obstruction_diameter = 0.99}), doctest::Contains("obstruction_diameter"), Error);
    CHECK_THROWS_WITH_AS(OpaqueDisk(-2.0), doctest::Contains("radius_lambda_d"), Error);
    CHECK_THROWS_WITH_AS(OpaqueDisk(2.0, 0.5), doctest::Contains("pixels_per_lambda_d"), Error);
    Image nan_map = Image::Ones(64, 64);
    nan_map(3, 3) = std::nan("");
    CHECK_THROWS_WITH_AS(transmission_map(nan_map, g), doctest::Contains("finite"), Error);
    CHECK_THROWS_WITH_AS(transmission_map(Image::Ones(64, 63), g), doctest::Contains("64x63"), Error);
    CHECK_THROWS_WITH_AS(transmission_map(Image::Constant(64, 64, 2.0), g), doctest::Contains("[0, 1]"), Error);
    CHECK_THROWS_WITH_AS(aplc_apodizer(Image::Zero(64, 64), g, OpaqueDisk(2.0)), doctest::Contains("pupil"), Error);
    CHECK_THROWS_WITH_AS(aplc_apodizer(circular_aperture(g), g, OpaqueDisk(2.0), {.iterations = -1}),
                         doctest::Contains("iterations"), Error);
    const FocalGrid f(2.0, 16);
    CHECK_THROWS_WITH_AS(rectangle(f, 100, 200, 0, 1), doctest::Contains("at least one pixel"), Error);
    CHECK_THROWS_WITH_AS(annulus(f, 5.0, 2.0), doctest::Contains("annulus radii"), Error);
    CHECK_THROWS_WITH_AS(full_dark_hole(FocalGrid(2.0, 32)) | full_dark_hole(f), doctest::Contains("same focal grid"), Error);
    CHECK_THROWS_WITH_AS(Region(f, BoolMap::Zero(3, 3)), doctest::Contains("Region map"), Error);
}
