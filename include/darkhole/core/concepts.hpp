#pragma once
// Concepts and data shared by the estimation, control and loop rooms: the instrument the loop talks to and the
// field estimate an estimator hands to a controller.

#include <concepts>
#include <vector>

#include "darkhole/core/grid.hpp"

namespace darkhole {

/// An instrument: takes a DM command, returns an image.
///
/// Valid expressions, for `I inst` and a command `a` (surface heights in metres, one per actuator, row-major):
/// - `inst.image(a)`: an image in normalised intensity (off-axis PSF peak = 1) on `inst.focal_grid()`;
/// - `inst.focal_grid()`: the detector sampling the model uses.
/// Semantics: applying the command and exposing happen inside `image`; on a bench it drives the hardware.
template <class I>
concept Instrument = requires(I& inst, const Vector& command) {
    { inst.image(command) } -> std::convertible_to<Image>;
    { inst.focal_grid() } -> std::convertible_to<FocalGrid>;
};

/// An instrument that takes one image per sub-band of a band in each exposure (dual-band imaging, an IFS).
///
/// Valid expression: `inst.images(command)`, the sub-bands' normalised images in the order of the band's sub-bands.
template <class I>
concept SubBandInstrument = Instrument<I> && requires(I& inst, const Vector& command) {
    { inst.images(command) } -> std::convertible_to<std::vector<Image>>;
};

/// An instrument that also knows its true focal-plane field (a simulation).
template <class I>
concept FieldInstrument = Instrument<I> && requires(const I& inst, const Vector& command) {
    { inst.true_field(command) } -> std::convertible_to<Field>;
};

/// One image an instrument returned and the DM command it was taken with: what a model calibration learns from.
struct Exposure {
    /// The DM command the image was taken with (heights, m).
    Vector command;
    /// The image, in normalised intensity.
    Image image;
    /// With a camera per sub-band, each sub-band camera's image of the same exposure, in the band's order (`image`
    /// is then their light-weighted sum); empty with one camera.
    std::vector<Image> sub_band_images = {};
};

/// An estimate of the normalised focal-plane field over the pixels of a dark hole (`Region::indices()` order).
struct FieldEstimate {
    /// The complex field at each dark-hole pixel (normalised: intensity is |E|²).
    ComplexVector field;
    /// Pixels whose estimate can be used; the others are excluded from control and counted, never zero-filled.
    Eigen::Array<bool, Eigen::Dynamic, 1> valid;
    /// Images the estimate took, in the order they were taken (PW: +ψ₁, −ψ₁, +ψ₂, …).
    std::vector<Image> images = {};
    /// The DM command each image was taken with (same order; empty if the estimator does not say).
    std::vector<Vector> commands = {};
    /// With a camera per sub-band, each image's sub-band images (same order; empty otherwise).
    std::vector<std::vector<Image>> sub_band_images = {};
    /// Dark-hole pixels left out because an image was bad there (non-finite, saturated, or in the bad-pixel map).
    Eigen::Index bad_pixels = 0;

    /// How many pixels are usable.
    [[nodiscard]] Eigen::Index valid_count() const { return valid.count(); }
};

namespace detail {

/// The image count of a wrapped device, for wrappers that keep none of their own (a loop's checkpoint records
/// it, and a resumed loop restores it): present when the device has it.
template <class D>
class WrapsDevice {
public:
    [[nodiscard]] long images_taken() const
        requires requires(const D& d) { d.images_taken(); }
    {
        return device_->images_taken();
    }
    /// Continues the device's count (and numbering) after `images` images, for a resumed run.
    void resume_after(long images)
        requires requires(D& d) { d.resume_after(images); }
    {
        device_->resume_after(images);
    }

protected:
    explicit WrapsDevice(D& device) : device_(&device) {}
    D* device_;
};

}  // namespace detail

}  // namespace darkhole
