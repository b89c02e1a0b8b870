#pragma once
// The optical model of a coronagraph bench: entrance field A·exp(α + iβ)·exp(iφ) through a coronagraph policy
// to the detector, normalised by the peak of the off-axis PSF.

#include <utility>

#include "darkhole/dm/deformable_mirror.hpp"
#include "darkhole/optics/aberrations.hpp"
#include "darkhole/optics/coronagraph.hpp"

namespace darkhole {

/// A coronagraph, its entrance amplitude A (pupil × apodizer), a DM and aberrations at one wavelength.
/// Detector fields are normalised so that |E|² is the normalised intensity: image / peak of the off-axis PSF
/// (same pupil, apodizer and Lyot stop, no focal-plane mask), the peak taken on the optical axis.
/// Immutable after construction, so it can be shared between threads for reading.
template <Coronagraph C>
class OpticalModel {
public:
    OpticalModel(C coronagraph, const Image& entrance_amplitude, DeformableMirror dm, double wavelength_m,
                 Aberrations aberrations = {})
        : coronagraph_(std::move(coronagraph)),
          amplitude_(transmission_map(entrance_amplitude, coronagraph_.pupil_grid(), "OpticalModel entrance_amplitude")),
          dm_(std::move(dm)), wavelength_m_(wavelength_m) {
        detail::require(std::isfinite(wavelength_m) && wavelength_m > 0, "OpticalModel wavelength_m",
                        "a positive wavelength in metres", wavelength_m);
        detail::require(dm_.grid() == coronagraph_.pupil_grid(), "OpticalModel dm",
                        "a DM on the coronagraph's pupil grid");
        set_aberrations(std::move(aberrations));
        // The off-axis PSF peaks on the axis for a real, centred amplitude; the MFT to the axis is a plain sum.
        const FocalGrid& focal = coronagraph_.focal_grid();
        const double scale = coronagraph_.pupil_grid().pixel_size() * focal.pixel_size();
        const double peak_field = scale * (amplitude_ * coronagraph_.lyot_stop()).sum();
        detail::require(peak_field > 0, "OpticalModel entrance_amplitude",
                        "an amplitude that passes the Lyot stop (zero off-axis peak)");
        field_scale_ = 1.0 / peak_field;
    }

    [[nodiscard]] const C& coronagraph() const { return coronagraph_; }
    [[nodiscard]] const DeformableMirror& dm() const { return dm_; }
    [[nodiscard]] const PupilGrid& pupil_grid() const { return coronagraph_.pupil_grid(); }
    [[nodiscard]] const FocalGrid& focal_grid() const { return coronagraph_.focal_grid(); }
    [[nodiscard]] const Image& entrance_amplitude() const { return amplitude_; }
    [[nodiscard]] const Aberrations& aberrations() const { return aberrations_; }
    [[nodiscard]] double wavelength_m() const { return wavelength_m_; }
    /// Multiplies a raw detector field into normalised units (1 / field at the off-axis peak).
    [[nodiscard]] double field_scale() const { return field_scale_; }
    /// A command of all zeros (the DM at rest).
    [[nodiscard]] Vector flat_command() const { return Vector::Zero(dm_.actuator_count()); }

    /// This model with other aberrations: the simulated "truth" shares everything else with the model.
    [[nodiscard]] OpticalModel with_aberrations(Aberrations aberrations) const {
        OpticalModel copy = *this;
        copy.set_aberrations(std::move(aberrations));
        return copy;
    }

    /// The same bench at `wavelength_m`: pupil, apodizer, stops, masks and DM are physical and stay; what is sampled
    /// in λ/D follows (see `ChromaticCoronagraph`); the aberration phase, an optical path, scales as this wavelength
    /// over the new one, and the log-amplitude stays. The normalisation is the new wavelength's own off-axis peak.
    [[nodiscard]] OpticalModel at_wavelength(double wavelength_m) const
        requires ChromaticCoronagraph<C>
    {
        detail::require(std::isfinite(wavelength_m) && wavelength_m > 0, "OpticalModel::at_wavelength wavelength_m",
                        "a positive wavelength in metres", wavelength_m);
        const double ratio = wavelength_m / wavelength_m_;
        return {coronagraph_.at_wavelength_ratio(ratio), amplitude_, dm_, wavelength_m,
                {.log_amplitude = aberrations_.log_amplitude, .phase = aberrations_.phase / ratio}};
    }

    /// DM phase φ = 4π/λ · surface (reflection doubles the surface).
    [[nodiscard]] Image dm_phase(const Vector& command) const {
        return dm_.surface(command) * (4.0 * pi / wavelength_m_);
    }
    /// The aberrated entrance field without the DM: A·exp(α + iβ).
    [[nodiscard]] const Field& aberrated_field() const { return aberrated_; }
    /// The entrance field with the DM: A·exp(α + iβ)·exp(iφ).
    [[nodiscard]] Field entrance_field(const Vector& command) const {
        const Image phi = dm_phase(command);
        return aberrated_ * (Complex(0.0, 1.0) * phi.cast<Complex>()).exp();
    }
    /// The normalised coronagraphic field on the detector for `command`.
    [[nodiscard]] Field detector_field(const Vector& command) const {
        return coronagraph_.detector_field(entrance_field(command)) * field_scale_;
    }
    /// Normalised coronagraphic intensity for `command`.
    [[nodiscard]] Image normalized_intensity(const Vector& command) const {
        return detector_field(command).abs2();
    }
    /// The normalised off-axis PSF (no focal-plane mask, no aberrations, DM at rest): 1 on the axis.
    [[nodiscard]] Image off_axis_psf() const {
        return (coronagraph_.off_axis_field(amplitude_.cast<Complex>()) * field_scale_).abs2();
    }
    /// Fraction of the entrance pupil's energy an off-axis source keeps through apodizer and Lyot stop.
    [[nodiscard]] double off_axis_throughput(const Image& pupil) const {
        transmission_map(pupil, pupil_grid(), "off_axis_throughput pupil");
        detail::require(pupil.sum() > 0, "off_axis_throughput pupil", "a pupil with some transmission");
        return (amplitude_ * coronagraph_.lyot_stop()).square().sum() / pupil.square().sum();
    }

private:
    void set_aberrations(Aberrations aberrations) {
        const int n = pupil_grid().size();
        for (Image* map : {&aberrations.log_amplitude, &aberrations.phase}) {
            if (map->size() == 0) *map = Image::Zero(n, n);
            detail::require_shape(*map, n, n, "Aberrations map");
            detail::require_finite(*map, "Aberrations map");
        }
        aberrations_ = std::move(aberrations);
        aberrated_ = amplitude_.cast<Complex>() *
                     (aberrations_.log_amplitude.cast<Complex>() + Complex(0.0, 1.0) * aberrations_.phase.cast<Complex>()).exp();
    }

    C coronagraph_;
    Image amplitude_;
    DeformableMirror dm_;
    double wavelength_m_;
    Aberrations aberrations_;
    Field aberrated_;
    double field_scale_ = 1.0;
};

}  // namespace darkhole
