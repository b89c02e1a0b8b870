#pragma once
// Static aberration screens: random phase and log-amplitude maps with a power-law spatial spectrum.

#include <cstdint>
#include <random>

#include "darkhole/core/mft.hpp"
#include "darkhole/masks/shapes.hpp"

namespace darkhole {

/// Phase and log-amplitude aberrations of the entrance field E = A·exp(α + iβ); empty maps mean none.
struct Aberrations {
    /// α, dimensionless (0.08 ≈ 8 % rms amplitude).
    Image log_amplitude;
    /// β, radians at the model's wavelength.
    Image phase;
};

/// Both maps of `a` on `grid` binned by `factor` (`binned`); an empty map stays empty.
inline Aberrations binned(const Aberrations& a, const PupilGrid& grid, int factor) {
    const auto map = [&](const Image& m) { return m.size() > 0 ? binned(m, grid, factor) : Image(); };
    return {.log_amplitude = map(a.log_amplitude), .phase = map(a.phase)};
}

/// How a power-law screen is drawn.
struct ScreenOptions {
    /// The power spectral density falls as |f|^(−power_law) (f in cycles per D).
    double power_law = 2.0;
    /// Seed of the random screen.
    std::uint64_t seed = 1;
    /// Frequencies above this are left out (cycles per D); 0 keeps all up to the grid's Nyquist frequency.
    double max_frequency = 0.0;
};

/// A real random screen on `grid` with PSD ∝ |f|^(−power_law), zero mean and standard deviation `rms`
/// over the pupil (weighted by `pupil`'s transmission). Reproducible from `options.seed`.
inline Image power_law_screen(const PupilGrid& grid, const Image& pupil, double rms, const ScreenOptions& options = {}) {
    transmission_map(pupil, grid, "power_law_screen pupil");
    detail::require(std::isfinite(rms) && rms >= 0, "power_law_screen rms", "a non-negative finite rms", rms);
    detail::require(std::isfinite(options.power_law) && options.power_law >= 0, "ScreenOptions power_law",
                    "a non-negative exponent", options.power_law);
    detail::require(std::isfinite(options.max_frequency) && options.max_frequency >= 0,
                    "ScreenOptions max_frequency", "a non-negative frequency", options.max_frequency);
    const double weight = pupil.sum();
    detail::require(weight > 0, "power_law_screen pupil", "a pupil with some transmission");
    if (rms == 0.0) return Image::Zero(grid.size(), grid.size());

    // An odd frequency grid with a sample at f = 0, spaced by half the inverse array width so the screen is
    // not periodic over the array; it spans ± the Nyquist frequency of the pupil sampling.
    const int n = 2 * grid.size() + 1;
    const double step = 1.0 / (2.0 * grid.size() * grid.pixel_size());
    const FocalGrid frequencies(1.0 / step, n);
    const double f_max = options.max_frequency > 0 ? options.max_frequency : 0.5 * grid.pixels_across();

    std::mt19937_64 engine(options.seed);
    std::normal_distribution<double> normal(0.0, 1.0);
    Field spectrum(n, n);
    const Image fx = frequencies.x(), fy = frequencies.y();
    for (Eigen::Index c = 0; c < n; ++c)
        for (Eigen::Index r = 0; r < n; ++r) {
            const double a = normal(engine), b = normal(engine);
            const double f = std::hypot(fx(r, c), fy(r, c));
            const double amplitude = (f == 0.0 || f > f_max) ? 0.0 : std::pow(f, -0.5 * options.power_law);
            spectrum(r, c) = Complex(a, b) * amplitude;
        }
    Image screen = Mft(grid, frequencies).inverse(spectrum).real();
    const double mean = (pupil * screen).sum() / weight;
    screen -= mean;
    const double current = std::sqrt((pupil * screen.square()).sum() / weight);
    detail::require(current > 0, "ScreenOptions max_frequency", "a band that contains some frequencies");
    return screen * (rms / current);
}

/// Phase aberration β (radians at `wavelength_m`) for a wavefront error of `rms_m` metres rms.
inline Image phase_aberration(const PupilGrid& grid, const Image& pupil, double rms_m, double wavelength_m,
                              const ScreenOptions& options = {}) {
    detail::require(std::isfinite(wavelength_m) && wavelength_m > 0, "phase_aberration wavelength_m",
                    "a positive wavelength in metres", wavelength_m);
    return power_law_screen(grid, pupil, rms_m, options) * (2.0 * pi / wavelength_m);
}

/// Log-amplitude aberration α with `rms_fraction` rms (0.08 for 8 %).
inline Image amplitude_aberration(const PupilGrid& grid, const Image& pupil, double rms_fraction,
                                  const ScreenOptions& options = {}) {
    return power_law_screen(grid, pupil, rms_fraction, options);
}

/// `phase` less its piston, tip and tilt over `pupil` (least squares, weighted by the pupil's transmission): what
/// a tip-tilt loop that keeps the star on the focal-plane mask leaves (SPHERE's differential tip-tilt sensor).
inline Image without_tip_tilt(const PupilGrid& grid, const Image& pupil, const Image& phase) {
    transmission_map(pupil, grid, "without_tip_tilt pupil");
    detail::require_shape(phase, grid.size(), grid.size(), "without_tip_tilt phase");
    detail::require_finite(phase, "without_tip_tilt phase");
    const Image x = grid.x(), y = grid.y(), one = Image::Ones(grid.size(), grid.size());
    const Image* modes[] = {&one, &x, &y};
    Eigen::Matrix3d normal;
    Eigen::Vector3d projection;
    for (int i = 0; i < 3; ++i) {
        projection(i) = (pupil * *modes[i] * phase).sum();
        for (int j = 0; j < 3; ++j) normal(i, j) = (pupil * *modes[i] * *modes[j]).sum();
    }
    detail::require(std::abs(normal.determinant()) > 0, "without_tip_tilt pupil", "a pupil wide enough to define tip and tilt");
    const Eigen::Vector3d c = normal.ldlt().solve(projection);
    return phase - c(0) * one - c(1) * x - c(2) * y;
}

}  // namespace darkhole
