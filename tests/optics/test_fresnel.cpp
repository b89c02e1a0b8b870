#include <doctest/doctest.h>

#include <random>

#include "darkhole/optics/fresnel.hpp"

using namespace darkhole;

namespace {
namespace fresnel_test {

/// A smooth field well inside the grid: Gaussians of random complex weights, so its spectrum is negligible at the
/// grid's Nyquist frequency and nothing reaches the edge.
Field smooth_field(const PupilGrid& grid, unsigned seed) {
    std::mt19937 engine(seed);
    std::uniform_real_distribution<double> position(-0.15, 0.15), weight(-1.0, 1.0);
    const Image x = grid.x(), y = grid.y();
    Field u = Field::Zero(grid.size(), grid.size());
    for (int k = 0; k < 12; ++k) {
        const double cx = position(engine), cy = position(engine), w = 0.04 + 0.03 * std::abs(weight(engine));
        const Complex a(weight(engine), weight(engine));
        u += a * (-((x - cx).square() + (y - cy).square()) / (w * w)).exp().cast<Complex>();
    }
    return u;
}

}  // namespace fresnel_test
}  // namespace

TEST_CASE("angular-spectrum propagation of a Gaussian beam matches the analytic Fresnel solution") {
    // u(0) = exp(−r²/w₀²) becomes exp(−r²/(w₀²·q))/q with q = 1 + i·z/z_R, z_R = π·w₀²/λ (paraxial optics)
    const PupilGrid grid(128, 1.0);
    const double beam = 10e-3, lambda = 1e-6, w0 = 0.5e-3, z_r = pi * w0 * w0 / lambda;
    const Image r2 = (grid.x().square() + grid.y().square()) * beam * beam;
    const Field u0 = (-r2 / (w0 * w0)).cast<Complex>().exp();
    for (double z : {0.2, 0.5, -0.5}) {
        const FresnelPropagator propagate(grid, beam, lambda, z);
        const Complex q(1.0, z / z_r);
        const Field expected = (-r2.cast<Complex>() / (w0 * w0 * q)).exp() / q;
        const Field u = propagate(u0);
        CAPTURE(z);
        CHECK((u - expected).abs().maxCoeff() < 1e-10);
        // the beam has widened as w(z) = w₀·√(1 + (z/z_R)²): ⟨r²⟩ of |u|² = exp(−2r²/w²)/|q|² is w²/2
        const Image intensity = u.abs2();
        const double w2 = 2 * (intensity * r2).sum() / intensity.sum();
        CHECK(w2 == doctest::Approx(w0 * w0 * (1 + z * z / (z_r * z_r))).epsilon(1e-8).scale(0));
    }
}

TEST_CASE("angular-spectrum propagation conserves energy and z then -z returns the field") {
    const PupilGrid grid(96, 1.0);
    const Field u = fresnel_test::smooth_field(grid, 7);
    const double energy = u.abs2().sum();
    for (double z : {0.05, 0.3, 1.0}) {
        const FresnelPropagator forward(grid, 0.04, 1.667e-6, z), backward(grid, 0.04, 1.667e-6, -z);
        const Field there = forward(u);
        CAPTURE(z);
        CHECK(there.abs2().sum() == doctest::Approx(energy).epsilon(1e-10).scale(0));
        CHECK((there - u).abs().maxCoeff() > 1e-3 * u.abs().maxCoeff());  // it did propagate
        CHECK((backward(there) - u).abs().maxCoeff() < 1e-10 * u.abs().maxCoeff());
    }
    // z = 0 is the identity
    const FresnelPropagator none(grid, 0.04, 1.667e-6, 0.0);
    CHECK(none.margin() == 0);
    CHECK((none(u) - u).abs().maxCoeff() < 1e-14 * u.abs().maxCoeff());
}

TEST_CASE("Fresnel propagation states its padding and refuses one that would alias") {
    const PupilGrid grid(128, 1.0);
    // dx = 40 mm / 128 = 0.3125 mm; λz/(2dx²) = 1.667e-6 · 0.3 / (2 · 0.3125e-3²) = 2.56 → 3 pixels each side
    const FresnelPropagator p(grid, 0.04, 1.667e-6, 0.3);
    CHECK(p.margin() == 3);
    CHECK(p.padded_size() >= 134);
    CHECK(p.pixel_m() == doctest::Approx(0.3125e-3).scale(0));
    CHECK(FresnelPropagator(grid, 0.04, 1.667e-6, 0.3, 134).padded_size() == 134);
    CHECK_THROWS_WITH_AS(FresnelPropagator(grid, 0.04, 1.667e-6, 0.3, 133), doctest::Contains("FresnelPropagator padded_size"), Error);
    CHECK_THROWS_WITH_AS(FresnelPropagator(grid, 0.04, 1.667e-6, 1e5), doctest::Contains("FresnelPropagator z_m"), Error);
    CHECK_THROWS_WITH_AS(FresnelPropagator(grid, 0.0, 1.667e-6, 0.3), doctest::Contains("FresnelPropagator beam_diameter_m"), Error);
    CHECK_THROWS_WITH_AS(FresnelPropagator(grid, 0.04, -1.0, 0.3), doctest::Contains("FresnelPropagator wavelength_m"), Error);
    CHECK_THROWS_WITH_AS(p(Field::Zero(64, 64)), doctest::Contains("FresnelPropagator field"), Error);
}

TEST_CASE("Fft2 agrees with the definition of the DFT") {
    const int n = 6;
    Field a(n, n);
    for (int i = 0; i < n * n; ++i) a.data()[i] = Complex(std::sin(1.3 * i), std::cos(0.7 * i * i));
    Field direct = Field::Zero(n, n);
    for (int k = 0; k < n; ++k)
        for (int l = 0; l < n; ++l)
            for (int r = 0; r < n; ++r)
                for (int c = 0; c < n; ++c) direct(k, l) += a(r, c) * std::polar(1.0, -2 * pi * (k * r + l * c) / n);
    const Fft2 fft(n);
    Field b = a;
    fft.forward(b);
    CHECK((b - direct).abs().maxCoeff() < 1e-12);
    fft.backward(b);
    CHECK((b / (n * n) - a).abs().maxCoeff() < 1e-13);
    CHECK(fast_fft_size(131) == 135);
    CHECK(fast_fft_size(128) == 128);
}
