#pragma once
// Calibration frames: from raw detector counts to the normalised intensity the loop works in. The background
// rate is subtracted, the flat divided out, bad pixels become NaN (the estimator and the metrics leave
// non-finite pixels out), and the result is divided by the rate in the peak of the off-axis PSF, measured
// through a neutral density of known transmission with its own exposure time (the paper's normalisation).

#include <cmath>
#include <limits>
#include <utility>

#include "darkhole/core/concepts.hpp"
#include "darkhole/core/types.hpp"

namespace darkhole {

/// The off-axis PSF's peak rate: counts per second in its peak, as seen without the neutral density.
struct OffAxisPeak {
    /// Counts per second in the PSF's peak, without the neutral density.
    double counts_per_second = 0.0;
};

/// The frames of one detector setting, and the normalisation.
class DetectorCalibration {
public:
    /// `background_rate`: counts per second with the source off; `flat`: relative response (empty: uniform);
    /// `bad_pixels`: non-zero marks a bad pixel (empty: none).
    DetectorCalibration(Image background_rate, Image flat, Image bad_pixels, OffAxisPeak peak)
        : background_(std::move(background_rate)), flat_(std::move(flat)), bad_(std::move(bad_pixels)), peak_(peak) {
        detail::require(background_.size() > 0, "DetectorCalibration background_rate", "a background frame (counts per second)");
        detail::require_finite(background_, "DetectorCalibration background_rate");
        if (flat_.size() == 0) flat_ = Image::Ones(background_.rows(), background_.cols());
        if (bad_.size() == 0) bad_ = Image::Zero(background_.rows(), background_.cols());
        detail::require_shape(flat_, background_.rows(), background_.cols(), "DetectorCalibration flat");
        detail::require_shape(bad_, background_.rows(), background_.cols(), "DetectorCalibration bad_pixels");
        detail::require_finite(bad_, "DetectorCalibration bad_pixels");
        // A flat that is zero, negative or non-finite on a good pixel cannot be divided out.
        for (Eigen::Index i = 0; i < flat_.size(); ++i)
            detail::require(bad_(i) != 0 || (std::isfinite(flat_(i)) && flat_(i) > 0), "DetectorCalibration flat",
                            "a positive response on every good pixel", flat_(i));
        detail::require(std::isfinite(peak_.counts_per_second) && peak_.counts_per_second > 0, "DetectorCalibration peak",
                        "a positive off-axis peak rate (counts per second)", peak_.counts_per_second);
    }

    /// The off-axis peak rate from a PSF frame taken through a neutral density of `transmission` (0 < t ≤ 1) for
    /// `exposure_s`: the brightest good pixel after background and flat, divided by `peak_fraction` (see
    /// `OffAxisPeak`), by the exposure and by the transmission.
    static OffAxisPeak measure_peak(const Image& frame, double exposure_s, double transmission, double peak_fraction,
                                    const Image& background_rate, const Image& flat = {}, const Image& bad_pixels = {}) {
        detail::require(std::isfinite(exposure_s) && exposure_s > 0, "measure_peak exposure_s", "a positive exposure in seconds", exposure_s);
        detail::require(std::isfinite(transmission) && transmission > 0 && transmission <= 1, "measure_peak transmission",
                        "a neutral-density transmission in (0, 1]", transmission);
        detail::require(std::isfinite(peak_fraction) && peak_fraction > 0 && peak_fraction <= 1, "measure_peak peak_fraction",
                        "the model's brightest-pixel fraction of the peak, in (0, 1]", peak_fraction);
        detail::require_shape(frame, background_rate.rows(), background_rate.cols(), "measure_peak frame");
        const DetectorCalibration unit(background_rate, flat, bad_pixels, {1.0});
        const Image rate = unit.normalize(frame, exposure_s);
        double brightest = -1;
        for (Eigen::Index i = 0; i < rate.size(); ++i)
            if (std::isfinite(rate(i))) brightest = std::max(brightest, rate(i));
        detail::require(brightest > 0, "measure_peak frame", "a PSF frame with a positive peak above the background", brightest);
        return {brightest / (peak_fraction * transmission)};
    }

    /// Normalised intensity from `raw` counts taken over `exposure_s`; bad pixels and non-finite raw pixels are NaN.
    [[nodiscard]] Image normalize(const Image& raw, double exposure_s) const {
        detail::require_shape(raw, background_.rows(), background_.cols(), "DetectorCalibration::normalize raw");
        detail::require(std::isfinite(exposure_s) && exposure_s > 0, "DetectorCalibration::normalize exposure_s",
                        "a positive exposure in seconds", exposure_s);
        Image out = ((raw / exposure_s - background_) / flat_) / peak_.counts_per_second;
        for (Eigen::Index i = 0; i < out.size(); ++i)
            if (bad_(i) != 0 || !std::isfinite(out(i))) out(i) = std::numeric_limits<double>::quiet_NaN();
        return out;
    }

    /// Background rate, counts per second per pixel.
    [[nodiscard]] const Image& background_rate() const { return background_; }
    /// Flat field (relative gain per pixel).
    [[nodiscard]] const Image& flat() const { return flat_; }
    /// Bad-pixel map (non-zero: bad).
    [[nodiscard]] const Image& bad_pixels() const { return bad_; }
    /// The normalisation: the off-axis PSF's peak rate.
    [[nodiscard]] OffAxisPeak peak() const { return peak_; }

private:
    Image background_, flat_, bad_;
    OffAxisPeak peak_;
};

/// A camera that returns raw counts for a command, with its exposure time.
template <class D>
concept RawCamera = requires(D& device, const Vector& command) {
    { device.raw_image(command) } -> std::convertible_to<Image>;
    { device.exposure_s() } -> std::convertible_to<double>;
    { device.focal_grid() } -> std::convertible_to<FocalGrid>;
};

/// An `Instrument` over a raw camera: every frame goes through the calibration.
template <RawCamera D>
class CalibratedInstrument : public detail::WrapsDevice<D> {
public:
    /// The instrument over `device` (not owned: it must outlive this), calibrating each frame with `calibration`.
    CalibratedInstrument(D& device, DetectorCalibration calibration) : detail::WrapsDevice<D>(device), calibration_(std::move(calibration)) {}
    /// The frame at `command`, in normalised intensity: (raw / exposure − background) / flat / peak rate, bad pixels
    /// NaN.
    [[nodiscard]] Image image(const Vector& command) {
        return calibration_.normalize(this->device_->raw_image(command), this->device_->exposure_s());
    }
    /// The device's detector grid.
    [[nodiscard]] FocalGrid focal_grid() const { return this->device_->focal_grid(); }
    /// The frames and the normalisation in use.
    [[nodiscard]] const DetectorCalibration& calibration() const { return calibration_; }

private:
    DetectorCalibration calibration_;
};

/// An `Instrument` whose images are raw counts over `exposure_s` (a bench behind files that sends its frames as they
/// come off the detector), seen as a `RawCamera` to put behind a `CalibratedInstrument`.
template <Instrument I>
class CountingCamera : public detail::WrapsDevice<I> {
public:
    /// `device`'s images seen as raw counts over `exposure_s` seconds (the device is not owned).
    CountingCamera(I& device, double exposure_s) : detail::WrapsDevice<I>(device), exposure_s_(exposure_s) {
        detail::require(std::isfinite(exposure_s) && exposure_s > 0, "CountingCamera exposure_s", "a positive exposure in seconds", exposure_s);
    }
    /// The device's image at `command`, as counts.
    [[nodiscard]] Image raw_image(const Vector& command) { return this->device_->image(command); }
    /// The exposure, seconds.
    [[nodiscard]] double exposure_s() const { return exposure_s_; }
    /// The device's detector grid.
    [[nodiscard]] FocalGrid focal_grid() const { return this->device_->focal_grid(); }

private:
    double exposure_s_;
};

}  // namespace darkhole
