#pragma once
// A simulated instrument: a second optical model holding the true aberrations, with photon, read and
// background noise, all seeded. It satisfies the `Instrument` concept the loop talks to.
//
// The noise of image n is drawn from a generator seeded by (seed, n), so a run resumed from a checkpoint (which
// keeps n) draws the same noise as one that never stopped; so does the actuators' drift (drift.hpp).

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <random>
#include <vector>

#include "darkhole/core/random.hpp"
#include "darkhole/optics/optical_model.hpp"
#include "darkhole/sim/drift.hpp"

namespace darkhole {

/// Detector noise of a simulated instrument; all zero = noiseless images.
struct NoiseOptions {
    /// Stellar flux at the peak of the off-axis PSF, photons per second in the peak pixel; 0 = no photon noise.
    double peak_photons_per_second = 0.0;
    /// Exposure, seconds (the flux times this gives the photons).
    double exposure_s = 0.83;
    /// Read noise, electrons rms per pixel per image.
    double read_noise_e = 0.0;
    /// Background, electrons per second per pixel (subtracted after the noise is drawn, as a measured dark is).
    double background_e_per_s = 0.0;
    /// Seed of the noise.
    std::uint64_t seed = 1;
};

namespace detail {

/// Refuses noise options whose counts would not be finite doubles, naming the option.
inline void require_noise_options(const NoiseOptions& noise) {
    require(std::isfinite(noise.peak_photons_per_second) && noise.peak_photons_per_second >= 0,
            "NoiseOptions peak_photons_per_second", "a non-negative flux", noise.peak_photons_per_second);
    require(std::isfinite(noise.exposure_s) && noise.exposure_s > 0, "NoiseOptions exposure_s",
            "a positive exposure time in seconds", noise.exposure_s);
    require(std::isfinite(noise.read_noise_e) && noise.read_noise_e >= 0, "NoiseOptions read_noise_e",
            "a non-negative read noise", noise.read_noise_e);
    require(std::isfinite(noise.background_e_per_s) && noise.background_e_per_s >= 0,
            "NoiseOptions background_e_per_s", "a non-negative background", noise.background_e_per_s);
    // bounds that keep every count, and every count divided by the peak's, a finite double
    const double peak = noise.peak_photons_per_second * noise.exposure_s;
    require(noise.peak_photons_per_second == 0 || (peak >= 1e-6 && peak <= 1e30), "NoiseOptions exposure_s",
            "an exposure giving 1e-6 to 1e30 photons in the PSF peak (flux × exposure)", noise.exposure_s);
    require(noise.read_noise_e <= 1e9, "NoiseOptions read_noise_e", "at most 1e9 electrons rms", noise.read_noise_e);
    require(noise.background_e_per_s * noise.exposure_s <= 1e30, "NoiseOptions background_e_per_s",
            "a background of at most 1e30 electrons per exposure", noise.background_e_per_s);
    require(noise.peak_photons_per_second > 0 || (noise.read_noise_e == 0 && noise.background_e_per_s == 0),
            "NoiseOptions peak_photons_per_second",
            "a positive flux when read noise or background is set (images are normalised by it)");
}

/// `intensity` (normalised) as a camera counts it: photons for `noise.peak_photons_per_second` at the off-axis peak,
/// background and read noise, drawn from a generator seeded by (seed, `image_index`, `channel`), then normalised
/// back, the background subtracted. `light` scales the peak's photons (a channel's share of the band).
inline Image noisy_image(Image intensity, const NoiseOptions& noise, long image_index, int channel = 0, double light = 1.0) {
    if (noise.peak_photons_per_second == 0) return intensity;
    const double scale = noise.peak_photons_per_second * noise.exposure_s * light;
    const double background = noise.background_e_per_s * noise.exposure_s;
    const auto index = static_cast<std::uint64_t>(image_index);
    // channel 0 draws what a one-camera image draws
    std::mt19937_64 engine = channel > 0 ? seeded_engine(noise.seed, index, {static_cast<std::uint32_t>(channel)}) : seeded_engine(noise.seed, index);
    std::normal_distribution<double> read(0.0, 1.0);
    for (Eigen::Index i = 0; i < intensity.size(); ++i) {
        const double mean = intensity(i) * scale + background;
        // Above 1e6 counts the Poisson law is Gaussian (its skewness 1/√mean is below 1e-3), and
        // std::poisson_distribution's sampler slows down without bound as the mean grows.
        double counts = 0.0;
        if (mean > 1e6) counts = std::max(0.0, mean + std::sqrt(mean) * read(engine));
        else if (mean > 0) counts = static_cast<double>(std::poisson_distribution<long long>(mean)(engine));
        if (noise.read_noise_e > 0) counts += noise.read_noise_e * read(engine);
        intensity(i) = (counts - background) / scale;
    }
    return intensity;
}

}  // namespace detail

/// Images of the true optical system in normalised intensity. `true_field` gives the simulation's truth, for
/// the perfect estimator and for error metrics. With a drift, the actuators and the entrance aberrations walk one
/// step before each image, and every image and true field is of the bench drifted so far.
template <Coronagraph C>
class SimulatedInstrument {
public:
    /// The instrument on `truth` (its aberrations are the bench's), with `noise` and `drift`.
    explicit SimulatedInstrument(OpticalModel<C> truth, NoiseOptions noise = {}, DriftOptions drift = {})
        : truth_(std::move(truth)), noise_(noise), drift_(drift, truth_) {
        detail::require_noise_options(noise);
    }

    /// The detector grid.
    [[nodiscard]] const FocalGrid& focal_grid() const { return truth_.focal_grid(); }
    /// The true model.
    [[nodiscard]] const OpticalModel<C>& truth() const { return truth_; }
    /// Images taken so far (each probe image counts).
    [[nodiscard]] long images_taken() const { return images_; }
    /// Continues as if `images` images had been taken (a resumed run): the next image draws the noise that
    /// image `images` + 1 of an uninterrupted run draws.
    void resume_after(long images) {
        detail::require(images >= 0, "SimulatedInstrument::resume_after images", "a non-negative count", images);
        images_ = images;
        step_drift();
    }
    /// The heights the actuators have drifted by so far (zero without a drift).
    [[nodiscard]] const Vector& drift() const { return drift_.heights(); }
    /// The phase (radians at the truth's wavelength) and log-amplitude the entrance aberrations have drifted by so far.
    [[nodiscard]] const Aberrations& aberration_drift() const { return drift_.maps(); }

    /// A normalised-intensity image for DM `command`, with noise if configured.
    [[nodiscard]] Image image(const Vector& command) {
        ++images_;
        step_drift();
        return detail::noisy_image(now().normalized_intensity(drifted(command)), noise_, images_);
    }
    /// The true normalised detector field for `command` (simulation only), with the drift so far.
    [[nodiscard]] Field true_field(const Vector& command) const { return now().detector_field(drifted(command)); }
    /// The noise-free image for `command` (simulation only), with the drift so far.
    [[nodiscard]] Image true_image(const Vector& command) const { return now().normalized_intensity(drifted(command)); }

private:
    [[nodiscard]] Vector drifted(const Vector& command) const { return drift_.drifted(command, "SimulatedInstrument command"); }
    [[nodiscard]] const OpticalModel<C>& now() const { return drift_.now(truth_); }
    void step_drift() {
        drift_.at(images_, truth_.aberrations(), [this](Aberrations a) { return truth_.with_aberrations(std::move(a)); });
    }

    OpticalModel<C> truth_;
    NoiseOptions noise_;
    BenchDrift<OpticalModel<C>> drift_;
    long images_ = 0;
};

}  // namespace darkhole
