#pragma once
// A simulated instrument over a band: one broadband camera, or one camera per sub-band (a filter wheel, dual-band
// imaging, an integral-field spectrograph's channels). Each camera's image integrates its wavelengths first and
// takes its noise once, as a detector does.

#include <vector>

#include "darkhole/optics/polychromatic_model.hpp"
#include "darkhole/sim/simulated_instrument.hpp"

namespace darkhole {

/// What the cameras of a `BroadbandInstrument` see.
enum class BandCamera {
    broadband,     ///< one camera over the whole band
    per_sub_band,  ///< one camera per sub-band, taken together (dual-band imaging, an IFS cube)
};

/// Images of the true bench over a band, in normalised intensity. `images` gives one image per camera; `image` the
/// whole band's light (the one camera's image, or the sub-band cameras' images weighted by their light), so it is
/// an `Instrument` for a monochromatic loop as well.
template <ChromaticCoronagraph C>
class BroadbandInstrument {
public:
    /// `noise.peak_photons_per_second` is the whole band's flux at the off-axis peak; a sub-band camera receives its
    /// sub-band's share of it.
    BroadbandInstrument(PolychromaticModel<C> truth, BandCamera camera, NoiseOptions noise = {}, DriftOptions drift = {})
        : truth_(std::move(truth)), camera_(camera), noise_(noise), drift_(drift, truth_.reference()) {
        detail::require_noise_options(noise);
    }

    /// The band's true model.
    [[nodiscard]] const PolychromaticModel<C>& truth() const { return truth_; }
    /// One camera over the band, or one per sub-band.
    [[nodiscard]] BandCamera camera() const { return camera_; }
    /// The detector grid.
    [[nodiscard]] const FocalGrid& focal_grid() const { return truth_.focal_grid(); }
    /// Exposures taken so far (a set of simultaneous sub-band images counts once).
    [[nodiscard]] long images_taken() const { return images_; }
    /// Continues as if `images` exposures had been taken (a resumed run draws the noise an uninterrupted one would).
    void resume_after(long images) {
        detail::require(images >= 0, "BroadbandInstrument::resume_after images", "a non-negative count", images);
        images_ = images;
        step_drift();
    }
    /// The heights the actuators have drifted by so far (zero without a drift; stepped once per exposure).
    [[nodiscard]] const Vector& drift() const { return drift_.heights(); }
    /// The phase (radians at the reference wavelength) and log-amplitude the entrance aberrations have drifted by so far.
    [[nodiscard]] const Aberrations& aberration_drift() const { return drift_.maps(); }

    /// One exposure for DM `command`: one image per camera (one, or one per sub-band), each with its own noise.
    [[nodiscard]] std::vector<Image> images(const Vector& given) {
        ++images_;
        step_drift();
        const Vector command = drifted(given);
        std::vector<Image> out;
        if (camera_ == BandCamera::broadband) {
            out.push_back(detail::noisy_image(now().normalized_intensity(command), noise_, images_));
            return out;
        }
        for (std::size_t b = 0; b < truth_.sub_band_count(); ++b)
            out.push_back(detail::noisy_image(now().sub_band_intensity(command, b), noise_, images_, static_cast<int>(b),
                                              truth_.band().sub_bands()[b].weight()));
        return out;
    }
    /// One exposure's image of the whole band's light.
    [[nodiscard]] Image image(const Vector& command) {
        std::vector<Image> per_camera = images(command);
        if (camera_ == BandCamera::broadband) return std::move(per_camera.front());
        Image band = weighted_by_sub_band(truth_.band(), per_camera);
        last_sub_band_images_ = std::move(per_camera);
        return band;
    }
    /// With a camera per sub-band, the sub-band images `image` last summed (what a model calibration fits); empty
    /// with one camera or before the first image.
    [[nodiscard]] const std::vector<Image>& last_sub_band_images() const { return last_sub_band_images_; }
    /// The noise-free image of the whole band's light for `command` (simulation only), with the drift so far.
    [[nodiscard]] Image true_image(const Vector& command) const { return now().normalized_intensity(drifted(command)); }
    /// The true normalised field of sub-band `b` at its centre wavelength (simulation only), with the drift so far.
    [[nodiscard]] Field true_field(const Vector& command, std::size_t b) const {
        return now().sub_band_model(b).detector_field(drifted(command));
    }

private:
    [[nodiscard]] Vector drifted(const Vector& command) const { return drift_.drifted(command, "BroadbandInstrument command"); }
    [[nodiscard]] const PolychromaticModel<C>& now() const { return drift_.now(truth_); }
    void step_drift() {
        drift_.at(images_, truth_.reference().aberrations(), [this](const Aberrations& a) { return truth_.with_aberrations_kept_optics(a); });
    }

    PolychromaticModel<C> truth_;
    BandCamera camera_;
    NoiseOptions noise_;
    BenchDrift<PolychromaticModel<C>> drift_;
    long images_ = 0;
    std::vector<Image> last_sub_band_images_;
};

}  // namespace darkhole
