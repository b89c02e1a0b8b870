#pragma once
// A simulated instrument: a second optical model holding the true aberrations, with photon, read and
// background noise, all seeded. It satisfies the `Instrument` concept the loop talks to.

#include <cstdint>
#include <random>

#include "darkhole/optics/optical_model.hpp"

namespace darkhole {

/// Detector noise of a simulated instrument; all zero = noiseless images.
struct NoiseOptions {
    /// Stellar flux at the peak of the off-axis PSF, photons per second in the peak pixel; 0 = no photon noise.
    double peak_photons_per_second = 0.0;
    double exposure_s = 0.83;
    /// Read noise, electrons rms per pixel per image.
    double read_noise_e = 0.0;
    /// Background, electrons per second per pixel (subtracted after the noise is drawn, as a measured dark is).
    double background_e_per_s = 0.0;
    std::uint64_t seed = 1;
};

/// Images of the true optical system in normalised intensity. `true_field` gives the simulation's truth, for
/// the perfect estimator and for error metrics.
template <Coronagraph C>
class SimulatedInstrument {
public:
    explicit SimulatedInstrument(OpticalModel<C> truth, NoiseOptions noise = {})
        : truth_(std::move(truth)), noise_(noise), engine_(noise.seed) {
        detail::require(std::isfinite(noise.peak_photons_per_second) && noise.peak_photons_per_second >= 0,
                        "NoiseOptions peak_photons_per_second", "a non-negative flux", noise.peak_photons_per_second);
        detail::require(std::isfinite(noise.exposure_s) && noise.exposure_s > 0, "NoiseOptions exposure_s",
                        "a positive exposure time in seconds", noise.exposure_s);
        detail::require(std::isfinite(noise.read_noise_e) && noise.read_noise_e >= 0, "NoiseOptions read_noise_e",
                        "a non-negative read noise", noise.read_noise_e);
        detail::require(std::isfinite(noise.background_e_per_s) && noise.background_e_per_s >= 0,
                        "NoiseOptions background_e_per_s", "a non-negative background", noise.background_e_per_s);
        detail::require(noise.peak_photons_per_second > 0 || (noise.read_noise_e == 0 && noise.background_e_per_s == 0),
                        "NoiseOptions peak_photons_per_second",
                        "a positive flux when read noise or background is set (images are normalised by it)");
    }

    [[nodiscard]] const FocalGrid& focal_grid() const { return truth_.focal_grid(); }
    [[nodiscard]] const OpticalModel<C>& truth() const { return truth_; }
    /// Images taken so far (each probe image counts).
    [[nodiscard]] long images_taken() const { return images_; }

    /// A normalised-intensity image for DM `command`, with noise if configured.
    [[nodiscard]] Image image(const Vector& command) {
        ++images_;
        Image intensity = truth_.normalized_intensity(command);
        if (noise_.peak_photons_per_second == 0) return intensity;
        const double scale = noise_.peak_photons_per_second * noise_.exposure_s;
        const double background = noise_.background_e_per_s * noise_.exposure_s;
        std::normal_distribution<double> read(0.0, 1.0);
        for (Eigen::Index i = 0; i < intensity.size(); ++i) {
            const double mean = intensity(i) * scale + background;
            double counts = mean > 0 ? static_cast<double>(std::poisson_distribution<long long>(mean)(engine_)) : 0.0;
            if (noise_.read_noise_e > 0) counts += noise_.read_noise_e * read(engine_);
            intensity(i) = (counts - background) / scale;
        }
        return intensity;
    }
    /// The true normalised detector field for `command` (simulation only).
    [[nodiscard]] Field true_field(const Vector& command) const { return truth_.detector_field(command); }

private:
    OpticalModel<C> truth_;
    NoiseOptions noise_;
    std::mt19937_64 engine_;
    long images_ = 0;
};

}  // namespace darkhole
