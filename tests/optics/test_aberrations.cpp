#include <doctest/doctest.h>

#include "darkhole/darkhole.hpp"

using namespace darkhole;

TEST_CASE("phase screen has the requested rms over the pupil and is reproducible") {
    const PupilGrid grid(128, 8.0);
    const Image pupil = circular_aperture(grid);
    const Image beta = phase_aberration(grid, pupil, 70e-9, 1667e-9, {.seed = 7});
    const double w = pupil.sum();
    const double mean = (pupil * beta).sum() / w;
    const double rms_nm = std::sqrt((pupil * (beta - mean).square()).sum() / w) * 1667e-9 / (2 * pi) * 1e9;
    CHECK(std::abs(mean) < 1e-12);
    CHECK(rms_nm == doctest::Approx(70.0).epsilon(1e-9).scale(0));
    CHECK((phase_aberration(grid, pupil, 70e-9, 1667e-9, {.seed = 7}) - beta).abs().maxCoeff() == 0.0);
    CHECK((phase_aberration(grid, pupil, 70e-9, 1667e-9, {.seed = 8}) - beta).abs().maxCoeff() > 0.1);
}

TEST_CASE("a steeper power law puts more of the screen's variance at low frequencies") {
    // Variance left after subtracting a 3×3-pixel local mean probes the high frequencies.
    const PupilGrid grid(96, 8.0);
    const Image ones = Image::Ones(96, 96);
    const auto high_frequency_fraction = [&](double power_law) {
        double total = 0;
        for (std::uint64_t seed = 1; seed <= 6; ++seed) {
            const Image s = power_law_screen(grid, ones, 1.0, {.power_law = power_law, .seed = seed});
            const Eigen::Index n = s.rows() - 2;
            Image local = Image::Zero(n, n);
            for (int dr = 0; dr < 3; ++dr)
                for (int dc = 0; dc < 3; ++dc) local += s.block(dr, dc, n, n);
            total += (s.block(1, 1, n, n) - local / 9.0).square().mean();
        }
        return total / 6;
    };
    const double flat = high_frequency_fraction(0.0), steep = high_frequency_fraction(3.0);
    CHECK(flat > 10 * steep);
}

TEST_CASE("amplitude screens reject bad input") {
    const PupilGrid grid(32, 8.0);
    const Image pupil = circular_aperture(grid);
    CHECK_THROWS_WITH_AS(amplitude_aberration(grid, pupil, -0.1), doctest::Contains("rms"), Error);
    CHECK_THROWS_WITH_AS(power_law_screen(grid, pupil, 0.1, {.power_law = -1}), doctest::Contains("power_law"), Error);
    CHECK_THROWS_WITH_AS(phase_aberration(grid, pupil, 1e-8, 0.0), doctest::Contains("wavelength_m"), Error);
    CHECK_THROWS_WITH_AS(power_law_screen(grid, Image::Ones(8, 8), 0.1), doctest::Contains("pupil"), Error);
    CHECK(amplitude_aberration(grid, pupil, 0.0).abs().maxCoeff() == 0.0);
}
