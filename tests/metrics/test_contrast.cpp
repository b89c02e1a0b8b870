#include <doctest/doctest.h>

#include "darkhole/metrics/contrast.hpp"

#include <cmath>

using namespace darkhole;

TEST_CASE("contrast curve: azimuthal mean and standard deviation per annulus") {
    const FocalGrid grid(4.0, 80);
    const Region region = half_annulus(grid, 2.0, 9.0, Side::right);
    const Image r = grid.radius(), x = grid.x();
    // intensity 10^-(r) times a ±30 % pattern alternating with the column, so that the spread per ring is not only
    // the radial slope
    Image image(grid.rows(), grid.cols());
    for (Eigen::Index i = 0; i < image.size(); ++i) {
        const double sign = (i / image.rows()) % 2 == 0 ? 1.0 : -1.0;  // column-major: i / rows is the column
        image(i) = std::pow(10.0, -r(i)) * (1.0 + 0.3 * sign);
    }
    const ContrastCurve curve = contrast_curve(image, region, 1.0);
    REQUIRE(!curve.sigma.empty());
    const auto pixels = region.indices();
    for (std::size_t b = 0; b < curve.sigma.size(); ++b) {
        // independent two-pass computation over the same pixels
        std::vector<double> v;
        for (Eigen::Index i : pixels)
            if (std::floor(r(i)) + 0.5 == curve.separation_lambda_d[b]) v.push_back(image(i));
        REQUIRE(static_cast<Eigen::Index>(v.size()) == curve.pixels[b]);
        double m = 0;
        for (double t : v) m += t;
        m /= static_cast<double>(v.size());
        double s = 0;
        for (double t : v) s += (t - m) * (t - m);
        s = std::sqrt(s / static_cast<double>(v.size() - 1));
        CHECK(curve.mean[b] == doctest::Approx(m).epsilon(1e-9).scale(0));
        CHECK(curve.sigma[b] == doctest::Approx(s).epsilon(1e-6).scale(0));
    }
    CHECK(curve.separation_lambda_d.front() == doctest::Approx(2.5).scale(0));
    CHECK(curve.separation_mas(43.0).front() == doctest::Approx(2.5 * 43.0).scale(0));
    const Image flat = Image::Constant(grid.rows(), grid.cols(), 3e-8);
    for (double s : contrast_curve(flat, region).sigma) CHECK(s < 1e-20);
    CHECK(mean_normalized_intensity(flat, region) == doctest::Approx(3e-8).scale(0));
}

TEST_CASE("metrics reject mismatched images") {
    const FocalGrid grid(4.0, 40);
    const Region region = annulus(grid, 1.0, 3.0);
    CHECK_THROWS_WITH_AS(mean_normalized_intensity(Image::Zero(3, 3), region), doctest::Contains("image"), Error);
    CHECK_THROWS_WITH_AS(contrast_curve(Image::Zero(40, 40), region, 0.0), doctest::Contains("width_lambda_d"), Error);
}

TEST_CASE("estimation error separates a global complex gain from the error in shape") {
    const FocalGrid grid(2.0, 16);
    const Region region = annulus(grid, 1.0, 3.0);
    const auto pixels = region.indices();
    Field truth = Field::Zero(16, 16);
    FieldEstimate estimate;
    estimate.field.resize(region.count());
    estimate.valid = Eigen::Array<bool, Eigen::Dynamic, 1>::Constant(region.count(), true);
    const Complex gain = std::polar(0.8, 0.4);
    for (std::size_t p = 0; p < pixels.size(); ++p) {
        truth(pixels[p]) = Complex(std::cos(0.3 * p), std::sin(0.7 * p));
        estimate.field(static_cast<Eigen::Index>(p)) = truth(pixels[p]) / gain;
    }
    const EstimationError e = estimation_error(estimate, truth, region);
    CHECK(e.relative == doctest::Approx(std::abs(1.0 / gain - 1.0)).epsilon(1e-12).scale(0));
    CHECK(std::abs(e.global_gain - gain) < 1e-12);
    CHECK(e.relative_after_global_gain < 1e-12);
    estimate.valid(0) = false;
    estimate.field(0) = Complex(1e9, 0);  // excluded pixels do not count
    CHECK(estimation_error(estimate, truth, region).relative_after_global_gain < 1e-12);
}
