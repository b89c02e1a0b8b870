#pragma once
// Free-space propagation between a pupil plane and a plane out of it (a DM at distance z): the angular spectrum
// with the Fresnel transfer function, on FFTW.

#include <cmath>
#include <memory>

#include "darkhole/core/fft.hpp"
#include "darkhole/core/grid.hpp"

namespace darkhole {

/// The smallest size ≥ n whose only prime factors are 2, 3, 5 and 7 (the sizes FFTW transforms fastest).
inline int fast_fft_size(int n) {
    for (int m = std::max(n, 1);; ++m) {
        int r = m;
        for (int p : {2, 3, 5, 7})
            while (r % p == 0) r /= p;
        if (r == 1) return m;
    }
}

/// The Fresnel transfer function H(f) = exp(−iπλz·|f|²) on the frequencies of an n × n DFT of pixels `pixel_m`
/// wide (index 0 = frequency 0, FFT order). The piston exp(2πiz/λ), common to every frequency, is left out.
inline Field fresnel_transfer_function(int n, double pixel_m, double wavelength_m, double z_m) {
    Field h(n, n);
    const double df = 1.0 / (n * pixel_m);
    const auto frequency = [&](int k) { return (k < (n + 1) / 2 ? k : k - n) * df; };
    for (int c = 0; c < n; ++c)
        for (int r = 0; r < n; ++r) {
            const double fx = frequency(c), fy = frequency(r);
            h(r, c) = std::polar(1.0, -pi * wavelength_m * z_m * (fx * fx + fy * fy));
        }
    return h;
}

/// Propagation of a field on a pupil grid over `z_m` metres (negative: backwards), U(z) = F⁻¹[H·F[U(0)]], the
/// pupil diameter D being `beam_diameter_m` in this plane.
///
/// Sampling: a pixel is dx = beam diameter / pixels across the pupil. The highest frequency the grid holds,
/// 1/(2dx), walks λ|z|/(2dx) sideways over z, so the field is zero-padded by `margin()` = ⌈λ|z|/(2dx²)⌉ pixels on
/// each side before the transform, so that light leaving the grid is not wrapped back onto it. The same padding
/// samples the transfer function's chirp finely enough: the phase step between neighbouring frequencies stays
/// below π at the highest one exactly when λ|z| ≤ N·dx², N the padded size (the transfer-function criterion of
/// Voelz & Roggemann 2009). A smaller `padded_size` is refused. What falls outside the pupil grid after the
/// propagation is cropped: keep the pupil `margin()` pixels inside the grid's edge to lose none of it.
class FresnelPropagator {
public:
    /// `padded_size` 0 picks the smallest fast FFT size that holds the grid and both margins.
    FresnelPropagator(const PupilGrid& grid, double beam_diameter_m, double wavelength_m, double z_m, int padded_size = 0)
        : size_(grid.size()), z_m_(z_m) {
        detail::require(std::isfinite(beam_diameter_m) && beam_diameter_m > 0, "FresnelPropagator beam_diameter_m",
                        "a positive beam diameter in metres", beam_diameter_m);
        detail::require(std::isfinite(wavelength_m) && wavelength_m > 0, "FresnelPropagator wavelength_m",
                        "a positive wavelength in metres", wavelength_m);
        detail::require(std::isfinite(z_m), "FresnelPropagator z_m", "a finite distance in metres", z_m);
        pixel_m_ = beam_diameter_m / grid.pixels_across();
        margin_ = margin_pixels(pixel_m_, wavelength_m, z_m);
        const long needed = static_cast<long>(size_) + 2L * margin_;
        detail::require(needed <= PupilGrid::max_pixels, "FresnelPropagator z_m",
                        "a distance whose padding fits in " + std::to_string(PupilGrid::max_pixels) +
                            " pixels (lateral walk λ|z|/(2dx) of " + std::to_string(margin_) + " pixels of " +
                            std::to_string(pixel_m_) + " m)",
                        z_m);
        detail::require(padded_size == 0 || padded_size >= needed, "FresnelPropagator padded_size",
                        "0 or at least the grid plus twice the lateral walk λ|z|/(2dx²) (" + std::to_string(needed) +
                            " pixels; fewer would alias)",
                        padded_size);
        padded_ = padded_size == 0 ? fast_fft_size(static_cast<int>(needed)) : padded_size;
        fft_ = std::make_shared<const Fft2>(padded_);
        transfer_ = std::make_shared<const Field>(fresnel_transfer_function(padded_, pixel_m_, wavelength_m, z_m));
    }

    /// ⌈λ|z|/(2dx²)⌉: how far (pixels of `pixel_m`) the grid's highest frequency walks over `z_m`.
    [[nodiscard]] static int margin_pixels(double pixel_m, double wavelength_m, double z_m) {
        const double walk = wavelength_m * std::abs(z_m) / (2.0 * pixel_m * pixel_m);
        return walk > PupilGrid::max_pixels ? PupilGrid::max_pixels + 1 : static_cast<int>(std::ceil(walk));
    }

    /// The propagation distance, m.
    [[nodiscard]] double z_m() const { return z_m_; }
    /// Pixel size in this plane (m).
    [[nodiscard]] double pixel_m() const { return pixel_m_; }
    /// Pixels of zero padding the propagation needs on each side.
    [[nodiscard]] int margin() const { return margin_; }
    /// The size of the padded transform.
    [[nodiscard]] int padded_size() const { return padded_; }

    /// The field `u` (on the pupil grid) after the propagation, cropped to the grid.
    [[nodiscard]] Field operator()(const Field& u) const { return apply(u, false, "FresnelPropagator field"); }
    /// The adjoint of the propagation: the same padding and crop with the conjugate transfer function (the
    /// propagation back over −z).
    [[nodiscard]] Field adjoint(const Field& u) const { return apply(u, true, "FresnelPropagator::adjoint field"); }

private:
    [[nodiscard]] Field apply(const Field& u, bool conjugate, const char* what) const {
        detail::require_shape(u, size_, size_, what);
        const int at = (padded_ - size_) / 2;
        Field padded = Field::Zero(padded_, padded_);
        padded.block(at, at, size_, size_) = u;
        fft_->forward(padded);
        if (conjugate) padded *= transfer_->conjugate();
        else padded *= *transfer_;
        fft_->backward(padded);
        return padded.block(at, at, size_, size_) / (static_cast<double>(padded_) * padded_);
    }

    int size_;
    double z_m_;
    double pixel_m_ = 0;
    int margin_ = 0;
    int padded_ = 0;
    std::shared_ptr<const Fft2> fft_;
    std::shared_ptr<const Field> transfer_;
};

}  // namespace darkhole
