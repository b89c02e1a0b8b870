#include <doctest/doctest.h>

#include "darkhole/core/grid.hpp"

using namespace darkhole;

TEST_CASE("even axes put the origin between their two central samples") {
    const Axis a{8, 0.5, 0.0};
    CHECK(a.coordinate(3) == doctest::Approx(-0.25).scale(0));
    CHECK(a.coordinate(4) == doctest::Approx(0.25).scale(0));
    const Axis odd{7, 1.0, 2.0};
    CHECK(odd.coordinate(3) == doctest::Approx(2.0).scale(0));
}

TEST_CASE("pupil grid coordinates span the diameter in units of D") {
    const PupilGrid g(100, 8.0, 120);
    CHECK(g.pixel_size() == doctest::Approx(0.01).scale(0));
    const Image x = g.x();
    CHECK(x(0, 119) - x(0, 0) == doctest::Approx(1.19).scale(0));
    CHECK(x(5, 60) == doctest::Approx(0.005).scale(0));
    CHECK(g.y()(60, 5) == doctest::Approx(0.005).scale(0));
}

TEST_CASE("focal grid covering an extent is even and centred") {
    const FocalGrid g = FocalGrid::covering(3.5, 36.0);
    CHECK(g.rows() == 126);
    CHECK(g.rows() % 2 == 0);
    CHECK(g.x()(0, 62) == doctest::Approx(-0.5 / 3.5).scale(0));
    const FocalGrid shifted(2.0, 3, 5, 10.0, -4.0);
    CHECK(shifted.x()(1, 2) == doctest::Approx(10.0).scale(0));
    CHECK(shifted.y()(1, 2) == doctest::Approx(-4.0).scale(0));
}

TEST_CASE("angular scale: λ/D at 1667 nm on an 8 m pupil is 42.98 mas") {
    const AngularScale s(1667e-9, 8.0);
    // independent: λ/D in radians × (180/π) × 3600 × 1000
    CHECK(s.mas_per_lambda_d() == doctest::Approx(1667e-9 / 8.0 * 206264806.247).epsilon(1e-9).scale(0));
    CHECK(s.to_lambda_d(s.to_mas(2.5)) == doctest::Approx(2.5).scale(0));
    CHECK(s.pixels_per_lambda_d(12.25) == doctest::Approx(3.5087).epsilon(1e-4).scale(0));
}

TEST_CASE("grids reject bad sizes and samplings") {
    CHECK_THROWS_WITH_AS(PupilGrid(-4, 8.0), doctest::Contains("pixels_across"), Error);
    CHECK_THROWS_WITH_AS(PupilGrid(64, 8.0, 32), doctest::Contains("size"), Error);
    CHECK_THROWS_WITH_AS(PupilGrid(64, std::nan("")), doctest::Contains("diameter_m"), Error);
    CHECK_THROWS_WITH_AS(FocalGrid(0.0, 16), doctest::Contains("pixels_per_lambda_d"), Error);
    CHECK_THROWS_WITH_AS(FocalGrid(4.0, 0, 16), doctest::Contains("rows/cols"), Error);
    CHECK_THROWS_WITH_AS(FocalGrid::covering(4.0, -1.0), doctest::Contains("extent_lambda_d"), Error);
    CHECK_THROWS_WITH_AS(AngularScale(-1.0, 8.0), doctest::Contains("wavelength_m"), Error);
    CHECK_THROWS_WITH_AS((void)AngularScale(1e-6, 8.0).pixels_per_lambda_d(0.0), doctest::Contains("mas_per_pixel"), Error);
}
