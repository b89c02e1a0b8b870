#include "darkhole/core/mft.hpp"
#include "test_support.hpp"

using namespace darkhole;

TEST_CASE("MFT conserves energy when the focal grid spans the whole field (Parseval)") {
    const PupilGrid pupil(32, 8.0);
    const FocalGrid focal(2.0, 64);  // 64 px × (1/2 λ/D) × (1/32 D) = 1: the full field
    const Field e = test::random_field(32, 32, 1);
    const Field f = Mft(pupil, focal).forward(e);
    CHECK(std::abs(f.abs2().sum() / e.abs2().sum() - 1.0) < 1e-10);
}

TEST_CASE("MFT equals a zero-padded FFT on matching grids") {
    const int n = 32, k = 64;
    const PupilGrid pupil(n, 1.0);
    const FocalGrid focal(static_cast<double>(k) / n, k);
    const Field e = test::random_field(n, n, 2);
    // The MFT's centred coordinates, x_i = (i − c1)/n and u_j = (j − c2)·n/k, turn the kernel into
    // exp(−2πi(i − c1)(j − c2)/k): a DFT after a phase ramp on the input and one on the output.
    const double c1 = 0.5 * (n - 1), c2 = 0.5 * (k - 1);
    Field ramped = e;
    for (int r = 0; r < n; ++r)
        for (int c = 0; c < n; ++c) ramped(r, c) *= std::polar(1.0, 2 * pi * (r + c) * c2 / k);
    Field expected = test::fft2(ramped, k);
    for (int r = 0; r < k; ++r)
        for (int c = 0; c < k; ++c)
            expected(r, c) *= std::polar(1.0 / k, 2 * pi * c1 * ((r - c2) + (c - c2)) / k);
    CHECK(test::relative_max_difference(Mft(pupil, focal).forward(e), expected) < 1e-10);
}

TEST_CASE("MFT on a rectangular offset grid equals the direct Fourier sum") {
    const PupilGrid pupil(12, 1.0, 14);
    const FocalGrid focal(3.0, 5, 7, 4.0, -2.5);
    const Field e = test::random_field(14, 14, 3);
    const Field f = Mft(pupil, focal).forward(e);
    const Image x = pupil.x(), y = pupil.y(), u = focal.x(), v = focal.y();
    const double scale = pupil.pixel_size() * focal.pixel_size();
    Field direct = Field::Zero(5, 7);
    for (int r = 0; r < 5; ++r)
        for (int c = 0; c < 7; ++c)
            for (Eigen::Index i = 0; i < e.size(); ++i)
                direct(r, c) += scale * e(i) * std::polar(1.0, -2 * pi * (x(i) * u(r, c) + y(i) * v(r, c)));
    CHECK(test::relative_max_difference(f, direct) < 1e-12);
}

TEST_CASE("forward then inverse MFT returns a band-limited field") {
    // A field made of the focal grid's own frequencies (spacing = 1 / array width) is exactly represented.
    const PupilGrid pupil(32, 1.0);
    const FocalGrid focal(1.0, 20);
    const Mft mft(pupil, focal);
    const Field coefficients = test::random_field(20, 20, 4);
    const Field e = mft.inverse(coefficients);
    CHECK(test::relative_max_difference(mft.inverse(mft.forward(e)), e) < 1e-10);
    CHECK(test::relative_max_difference(mft.forward(e), coefficients) < 1e-10);
}

TEST_CASE("MFT rejects fields that do not match its grids") {
    const Mft mft(PupilGrid(16, 1.0), FocalGrid(2.0, 8));
    CHECK_THROWS_WITH_AS(mft.forward(Field::Zero(15, 16)), doctest::Contains("Mft::forward"), Error);
    CHECK_THROWS_WITH_AS(mft.inverse(Field::Zero(8, 9)), doctest::Contains("Mft::inverse"), Error);
}
