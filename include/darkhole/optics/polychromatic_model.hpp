#pragma once
// The optical model over a band: one monochromatic `OpticalModel` per wavelength, all derived from one reference
// model (the same physical bench), grouped by the sub-bands the controller works in.

#include <cstddef>
#include <vector>

#include "darkhole/optics/band.hpp"
#include "darkhole/optics/optical_model.hpp"
#include "darkhole/optics/registration.hpp"

namespace darkhole {

/// The band's image from one image per sub-band (in the band's order): each weighted by its sub-band's light.
inline Image weighted_by_sub_band(const Band& band, const std::vector<Image>& per_sub_band) {
    detail::require_count(per_sub_band.size(), band.sub_bands().size(), "weighted_by_sub_band images", "images (one per sub-band)");
    Image sum = Image::Zero(per_sub_band.front().rows(), per_sub_band.front().cols());
    for (std::size_t b = 0; b < per_sub_band.size(); ++b) {
        detail::require_shape(per_sub_band[b], sum.rows(), sum.cols(), "weighted_by_sub_band image");
        sum += band.sub_bands()[b].weight() * per_sub_band[b];
    }
    return sum;
}

/// A bench seen over a band. Every wavelength's model comes from the reference by `OpticalModel::at_wavelength`;
/// images are normalised per wavelength by its own off-axis peak and summed with the spectrum's weights. Each
/// sub-band also has one model at its centre wavelength: what a controller or an estimator linearises.
/// A one-wavelength band at the reference's wavelength is exactly the reference model. Only `set_aberrations`
/// changes it, in place.
template <ChromaticCoronagraph C>
class PolychromaticModel {
public:
    /// `reference` (optics, DM and aberrations given at its own wavelength) over `band`.
    PolychromaticModel(const OpticalModel<C>& reference, Band band) : reference_(reference), band_(std::move(band)) {
        for (const SubBand& sub : band_.sub_bands()) {
            centres_.push_back(model_at(sub.center_m));
            std::vector<OpticalModel<C>> models;
            for (const SpectralSample& s : sub.samples) models.push_back(model_at(s.wavelength_m));
            samples_.push_back(std::move(models));
        }
    }

    /// The band.
    [[nodiscard]] const Band& band() const { return band_; }
    /// The model at the band's centre wavelength.
    [[nodiscard]] const OpticalModel<C>& reference() const { return reference_; }
    /// The number of sub-bands.
    [[nodiscard]] std::size_t sub_band_count() const { return centres_.size(); }
    /// The detector's pixels, sampled as at the reference wavelength (the same pixels at every wavelength).
    [[nodiscard]] const FocalGrid& focal_grid() const { return reference_.focal_grid(); }
    /// The DM.
    [[nodiscard]] const DeformableMirror& dm() const { return reference_.dm(); }
    /// A flat command (zeros).
    [[nodiscard]] Vector flat_command() const { return reference_.flat_command(); }

    /// The model of sub-band `b` at its centre wavelength.
    [[nodiscard]] const OpticalModel<C>& sub_band_model(std::size_t b) const { return centres_.at(checked(b)); }
    /// The models of every wavelength of sub-band `b`, in the order of its samples.
    [[nodiscard]] const std::vector<OpticalModel<C>>& sample_models(std::size_t b) const { return samples_.at(checked(b)); }

    /// The normalised image of sub-band `b`: its wavelengths' images weighted by the spectrum within it.
    [[nodiscard]] Image sub_band_intensity(const Vector& command, std::size_t b) const {
        const SubBand& sub = band_.sub_bands()[checked(b)];
        const double total = sub.weight();
        Image sum = Image::Zero(focal_grid().rows(), focal_grid().cols());
        for (std::size_t s = 0; s < sub.samples.size(); ++s)
            sum += (sub.samples[s].weight / total) * samples_[b][s].normalized_intensity(command);
        return sum;
    }
    /// Every sub-band's normalised image, in order.
    [[nodiscard]] std::vector<Image> sub_band_intensities(const Vector& command) const {
        std::vector<Image> out;
        for (std::size_t b = 0; b < sub_band_count(); ++b) out.push_back(sub_band_intensity(command, b));
        return out;
    }
    /// The broadband normalised image: every wavelength's image weighted by the spectrum.
    [[nodiscard]] Image normalized_intensity(const Vector& command) const {
        return weighted_by_sub_band(band_, sub_band_intensities(command));
    }

    /// The same bench over the same band with other aberrations, given at the reference wavelength.
    [[nodiscard]] PolychromaticModel with_aberrations(Aberrations aberrations) const {
        return {reference_.with_aberrations(std::move(aberrations)), band_};
    }
    /// The same band with other aberrations (given at the reference wavelength), every wavelength's optics kept: each
    /// model's phase is scaled to its wavelength as `at_wavelength` scales it, without its coronagraph built again (a
    /// bench whose aberrations drift from image to image).
    [[nodiscard]] PolychromaticModel with_aberrations_kept_optics(const Aberrations& aberrations) const {
        const auto at = [&](const OpticalModel<C>& m) {
            const double ratio = m.wavelength_m() / reference_.wavelength_m();
            return m.with_aberrations({.log_amplitude = aberrations.log_amplitude, .phase = aberrations.phase / ratio});
        };
        PolychromaticModel copy = *this;
        copy.reference_ = reference_.with_aberrations(aberrations);
        for (OpticalModel<C>& m : copy.centres_) m = at(m);
        for (std::vector<OpticalModel<C>>& models : copy.samples_)
            for (OpticalModel<C>& m : models) m = at(m);
        return copy;
    }
    /// Gives every wavelength's model other aberrations (given at the reference wavelength) in place: each model
    /// keeps its address, so what holds `sub_band_model(b)` (a Jacobian hook, a calibration's believed band) sees them.
    void set_aberrations(const Aberrations& aberrations) {
        reference_ = reference_.with_aberrations(aberrations);
        for (std::size_t b = 0; b < centres_.size(); ++b) {
            centres_[b] = model_at(centres_[b].wavelength_m());
            for (auto& m : samples_[b]) m = model_at(m.wavelength_m());
        }
    }

private:
    [[nodiscard]] OpticalModel<C> model_at(double wavelength_m) const {
        // the reference's own wavelength is the reference itself, to the last bit
        return wavelength_m == reference_.wavelength_m() ? reference_ : reference_.at_wavelength(wavelength_m);
    }
    [[nodiscard]] std::size_t checked(std::size_t b) const {
        detail::require(b < centres_.size(), "PolychromaticModel sub-band", "an index below the band's " + std::to_string(centres_.size()) + " sub-bands", b);
        return b;
    }

    OpticalModel<C> reference_;
    Band band_;
    std::vector<OpticalModel<C>> centres_;
    std::vector<std::vector<OpticalModel<C>>> samples_;
};

namespace detail {

/// Checks that `registrations` are the sub-band models' of `model`, one each in the band's order.
template <ChromaticCoronagraph C>
void require_sub_band_registrations(const PolychromaticModel<C>& model, const std::vector<Registration>& registrations, const char* argument) {
    require_count(registrations.size(), model.sub_band_count(), argument, "registrations (one per sub-band, sub_band_registrations)");
    for (std::size_t b = 0; b < registrations.size(); ++b)
        require(registrations[b].model_region().grid() == model.sub_band_model(b).focal_grid(), argument,
                "each sub-band model's registration, in the band's order (sub_band_registrations)");
}

}  // namespace detail

/// Each sub-band model's registration on one detector placed by `placement` (given at the band's reference
/// wavelength), `dark_hole` on its detector grid: see `Registration::over_band`.
template <ChromaticCoronagraph C>
std::vector<Registration> sub_band_registrations(const PolychromaticModel<C>& band, const DetectorPlacement& placement, const Region& dark_hole,
                                                 int taps = Registration::default_taps) {
    std::vector<double> ratios;
    for (std::size_t b = 0; b < band.sub_band_count(); ++b) ratios.push_back(band.sub_band_model(b).wavelength_m() / band.reference().wavelength_m());
    return Registration::over_band(band.focal_grid(), detail::detector_band_limit(band.reference()), placement, dark_hole, ratios, taps);
}

}  // namespace darkhole
