#pragma once
// Pair-wise probing over a band, for one EFC step over it (estimates stacked by sub-band and weighted as the band's
// Jacobian is, see `stack_sub_bands`): per sub-band (one estimator per sub-band with its own model and probe fields,
// fed by the sub-band images of the same exposures), or broadband (one image per probe over the whole band, the
// probe model integrated over the band).

#include <cmath>
#include <string>
#include <vector>

#include "darkhole/estimation/pairwise.hpp"
#include "darkhole/optics/polychromatic_model.hpp"

namespace darkhole {

/// Pair-wise estimation in every sub-band of a band from one set of ± probe exposures of a `SubBandInstrument`.
/// The estimate's values run sub-band by sub-band over the dark hole's pixels, each sub-band's times √w_b.
template <ChromaticCoronagraph C>
class BandPairwiseEstimator {
public:
    /// `probes` are DM commands (the same for every sub-band); `weights` as in `sub_band_weights`.
    BandPairwiseEstimator(const PolychromaticModel<C>& model, const Region& dark_hole, std::vector<Vector> probes,
                          PairwiseOptions options = {}, std::vector<double> weights = {})
        : BandPairwiseEstimator(model, dark_hole, nullptr, std::move(probes), options, std::move(weights)) {
        detail::require(dark_hole.grid() == model.focal_grid(), "BandPairwiseEstimator dark_hole", "a region on the band's detector grid");
    }
    /// The same on a detector each sub-band's model is registered on (`sub_band_registrations`, in the band's
    /// order); images are the detector's, `dark_hole` the registrations' pixels on its grid at the reference wavelength.
    BandPairwiseEstimator(const PolychromaticModel<C>& model, const Region& dark_hole, const std::vector<Registration>& registrations,
                          std::vector<Vector> probes, PairwiseOptions options = {}, std::vector<double> weights = {})
        : BandPairwiseEstimator(model, dark_hole, &registrations, std::move(probes), options, std::move(weights)) {}

    /// The dark hole on the band's detector grid.
    [[nodiscard]] const Region& dark_hole() const { return dark_hole_; }
    /// Each sub-band's weight in the band's mean intensity.
    [[nodiscard]] const std::vector<double>& weights() const { return weights_; }
    /// The number of sub-bands (one estimator each).
    [[nodiscard]] std::size_t sub_band_count() const { return estimators_.size(); }
    /// The estimator of sub-band `b`.
    [[nodiscard]] const PairwiseEstimator<C>& sub_band(std::size_t b) const {
        detail::require(b < estimators_.size(), "BandPairwiseEstimator sub-band", "an index below the number of sub-bands", b);
        return estimators_[b];
    }
    /// The probe commands (heights, m), the same in every sub-band.
    [[nodiscard]] const std::vector<Vector>& probes() const { return estimators_.front().probes(); }
    /// The factor the given probes are scaled by (1 unless adaptive).
    [[nodiscard]] double probe_scale() const { return estimators_.front().probe_scale(); }
    /// Adaptive probes over the band: one scale for every sub-band (the probes are one set of DM commands), by the
    /// rule of `AdaptiveProbes` with the band's mean intensity and the sub-bands' nominal probe intensities weighted
    /// by their light; nothing if adaptive probes are off or the intensity is not a finite number.
    void follow_intensity(double mean_intensity) {
        if (!adaptive_.enabled || !std::isfinite(mean_intensity)) return;
        const std::vector<double> light = sub_band_weights(band_);
        double nominal = 0;
        for (std::size_t b = 0; b < estimators_.size(); ++b) nominal += light[b] * estimators_[b].nominal_probe_intensity();
        const double scale = adaptive_.scale_for(mean_intensity, nominal);
        for (PairwiseEstimator<C>& e : estimators_) e.set_probe_scale(scale);
    }
    /// Pixels whose estimate can be used, sub-band by sub-band (the rows of the band's Jacobian).
    [[nodiscard]] Eigen::Array<bool, Eigen::Dynamic, 1> usable() const {
        Eigen::Array<bool, Eigen::Dynamic, 1> out(static_cast<Eigen::Index>(estimators_.size()) * dark_hole_.count());
        for (std::size_t b = 0; b < estimators_.size(); ++b) out.segment(static_cast<Eigen::Index>(b) * dark_hole_.count(), dark_hole_.count()) = estimators_[b].usable();
        return out;
    }
    /// The command the probe fields were last computed around.
    [[nodiscard]] const Vector& linearization_command() const { return estimators_.front().linearization_command(); }
    /// Recomputes every sub-band's probe fields around `command`.
    void relinearize(const Vector& command) {
        for (PairwiseEstimator<C>& e : estimators_) e.relinearize(command);
    }
    /// Gives every sub-band's model other aberrations, given at the band's reference wavelength (a calibration's),
    /// each seen at its sub-band's centre as `OpticalModel::at_wavelength` sees them, and recomputes the probe fields.
    void set_model_aberrations(const Aberrations& aberrations) {
        for (std::size_t b = 0; b < estimators_.size(); ++b)
            estimators_[b].set_model_aberrations({.log_amplitude = aberrations.log_amplitude, .phase = aberrations.phase / wavelength_ratios_[b]});
    }

    /// Estimates every sub-band's field from sub-band images taken in the order +ψ₁, −ψ₁, +ψ₂, … (each element one
    /// exposure's images, one per sub-band).
    [[nodiscard]] FieldEstimate estimate_from(const std::vector<std::vector<Image>>& exposures) const {
        const auto n = dark_hole_.count();
        FieldEstimate out;
        out.field.resize(static_cast<Eigen::Index>(estimators_.size()) * n);
        out.valid.resize(out.field.size());
        for (std::size_t b = 0; b < estimators_.size(); ++b) {
            std::vector<Image> images;
            for (const std::vector<Image>& exposure : exposures) {
                detail::require_count(exposure.size(), estimators_.size(), "BandPairwiseEstimator exposure", "images (one per sub-band)");
                images.push_back(exposure[b]);
            }
            const FieldEstimate e = estimators_[b].estimate_from(std::move(images));
            const auto at = static_cast<Eigen::Index>(b) * n;
            out.field.segment(at, n) = std::sqrt(weights_[b]) * e.field;
            out.valid.segment(at, n) = e.valid;
            out.bad_pixels += e.bad_pixels;
        }
        return out;
    }

    /// Takes the 2k probe exposures around `command` from `instrument` (one image per sub-band each) and estimates;
    /// the estimate keeps the exposures (their commands, their sub-band images, and those weighted by the band's light).
    template <SubBandInstrument I>
    [[nodiscard]] FieldEstimate estimate(I& instrument, const Vector& command) {
        if (follow_dm_ && command != linearization_command()) relinearize(command);
        std::vector<std::vector<Image>> exposures;
        std::vector<Vector> commands;
        for (const Vector& probe : probes())
            for (const double sign : {1.0, -1.0}) {
                commands.push_back(command + sign * probe);
                exposures.push_back(instrument.images(commands.back()));
            }
        FieldEstimate out = estimate_from(exposures);
        for (const std::vector<Image>& exposure : exposures) out.images.push_back(weighted_by_sub_band(band_, exposure));
        out.commands = std::move(commands);
        out.sub_band_images = std::move(exposures);
        return out;
    }

private:
    BandPairwiseEstimator(const PolychromaticModel<C>& model, const Region& dark_hole, const std::vector<Registration>* registrations,
                          std::vector<Vector> probes, PairwiseOptions options, std::vector<double> weights)
        : dark_hole_(dark_hole), band_(model.band()), weights_(sub_band_weights(model.band(), std::move(weights))), follow_dm_(options.follow_dm),
          adaptive_(options.adaptive) {
        // one probe height for the whole band (`follow_intensity`): each sub-band's own rule would give each its own probes
        options.adaptive.enabled = false;
        if (registrations) detail::require_sub_band_registrations(model, *registrations, "BandPairwiseEstimator registrations");
        for (std::size_t b = 0; b < model.sub_band_count(); ++b) {
            const OpticalModel<C>& m = model.sub_band_model(b);
            if (registrations) {
                const Registration& r = (*registrations)[b];
                detail::require(r.dark_hole().map().rows() == dark_hole.map().rows() && r.dark_hole().map().cols() == dark_hole.map().cols() &&
                                    (r.dark_hole().map() == dark_hole.map()).all(),
                                "BandPairwiseEstimator registrations", "registrations of the estimator's dark hole (the same detector pixels)");
                estimators_.emplace_back(m, r, probes, options);
            } else {
                estimators_.emplace_back(m, dark_hole.on(m.focal_grid()), probes, options);
            }
            wavelength_ratios_.push_back(m.wavelength_m() / model.reference().wavelength_m());
        }
    }

    Region dark_hole_;
    Band band_;
    std::vector<double> weights_;
    bool follow_dm_;
    AdaptiveProbes adaptive_;
    std::vector<PairwiseEstimator<C>> estimators_;
    std::vector<double> wavelength_ratios_;  // each sub-band's centre over the reference wavelength
};

/// Broadband probing: one image per probe over the whole band (one camera), one field estimated with the probe
/// model summed over the sub-bands by their light (see the band constructor of `PairwiseEstimator`), and that field
/// given to every sub-band. The estimate's values run sub-band by sub-band, each sub-band's times √w_b.
template <ChromaticCoronagraph C>
class BroadbandPairwiseEstimator {
public:
    /// `probes` are DM commands; `weights` (control) as in `sub_band_weights`.
    BroadbandPairwiseEstimator(const PolychromaticModel<C>& model, const Region& dark_hole, std::vector<Vector> probes,
                               PairwiseOptions options = {}, std::vector<double> weights = {})
        : dark_hole_(dark_hole), weights_(sub_band_weights(model.band(), std::move(weights))),
          estimator_(centre_models(model), sub_band_weights(model.band()), dark_hole.on(model.sub_band_model(0).focal_grid()), std::move(probes),
                     checked(options)) {
        detail::require(dark_hole.grid() == model.focal_grid(), "BroadbandPairwiseEstimator dark_hole", "a region on the band's detector grid");
    }

    /// The dark hole on the band's detector grid.
    [[nodiscard]] const Region& dark_hole() const { return dark_hole_; }
    /// Each sub-band's weight in the band's mean intensity.
    [[nodiscard]] const std::vector<double>& weights() const { return weights_; }
    /// The number of sub-bands.
    [[nodiscard]] std::size_t sub_band_count() const { return weights_.size(); }
    /// The one estimator of the band's field, over the dark hole's pixels.
    [[nodiscard]] const PairwiseEstimator<C>& broadband() const { return estimator_; }
    /// The probe commands (heights, m).
    [[nodiscard]] const std::vector<Vector>& probes() const { return estimator_.probes(); }
    /// Pixels whose estimate can be used, repeated sub-band by sub-band (the rows of the band's Jacobian).
    [[nodiscard]] Eigen::Array<bool, Eigen::Dynamic, 1> usable() const { return repeated(estimator_.usable()); }
    /// The command the probe fields were last computed around.
    [[nodiscard]] const Vector& linearization_command() const { return estimator_.linearization_command(); }
    /// Recomputes the band's probe fields around `command`.
    void relinearize(const Vector& command) { estimator_.relinearize(command); }

    /// Estimates from whole-band images taken in the order +ψ₁, −ψ₁, +ψ₂, …
    [[nodiscard]] FieldEstimate estimate_from(std::vector<Image> images) const { return stacked(estimator_.estimate_from(std::move(images))); }
    /// Takes the 2k probe images around `command` from `instrument` (one whole-band image each) and estimates.
    template <Instrument I>
    [[nodiscard]] FieldEstimate estimate(I& instrument, const Vector& command) {
        return stacked(estimator_.estimate(instrument, command));
    }

private:
    static std::vector<OpticalModel<C>> centre_models(const PolychromaticModel<C>& model) {
        std::vector<OpticalModel<C>> out;
        for (std::size_t b = 0; b < model.sub_band_count(); ++b) out.push_back(model.sub_band_model(b));
        return out;
    }
    static PairwiseOptions checked(PairwiseOptions options) {
        detail::require(!options.adaptive.enabled, "BroadbandPairwiseEstimator options", "fixed probe heights (adaptive probes over a band take a camera per sub-band)");
        return options;
    }
    template <class A>
    [[nodiscard]] A repeated(const A& per_pixel) const {
        const Eigen::Index n = per_pixel.size();
        A out(static_cast<Eigen::Index>(weights_.size()) * n);
        for (std::size_t b = 0; b < weights_.size(); ++b) out.segment(static_cast<Eigen::Index>(b) * n, n) = per_pixel;
        return out;
    }
    [[nodiscard]] FieldEstimate stacked(FieldEstimate e) const {
        const Eigen::Index n = e.field.size();
        ComplexVector field(static_cast<Eigen::Index>(weights_.size()) * n);
        for (std::size_t b = 0; b < weights_.size(); ++b) field.segment(static_cast<Eigen::Index>(b) * n, n) = std::sqrt(weights_[b]) * e.field;
        e.field = std::move(field);
        e.valid = repeated(e.valid);
        return e;
    }

    Region dark_hole_;
    std::vector<double> weights_;
    PairwiseEstimator<C> estimator_;
};

/// The simulation's true field in every sub-band (at its centre wavelength) as the estimate, stacked and weighted as
/// the band's estimators' are: separates estimation error from control error over a band.
class BandPerfectEstimator {
public:
    /// `weights` as in `sub_band_weights` (one per sub-band of the instrument's band).
    BandPerfectEstimator(const Region& dark_hole, std::vector<double> weights)
        : dark_hole_(dark_hole), pixels_(dark_hole.indices()), weights_(std::move(weights)) {
        detail::require(!weights_.empty(), "BandPerfectEstimator weights", "one weight per sub-band");
    }
    /// The dark hole on the band's detector grid.
    [[nodiscard]] const Region& dark_hole() const { return dark_hole_; }

    /// Reads the true field of every sub-band from the simulation (`instrument.true_field(command, b)`).
    template <class I>
        requires requires(const I& inst, const Vector& a, std::size_t b) {
            { inst.true_field(a, b) } -> std::convertible_to<Field>;
        }
    [[nodiscard]] FieldEstimate estimate(I& instrument, const Vector& command) const {
        const auto n = static_cast<Eigen::Index>(pixels_.size());
        FieldEstimate e;
        e.field.resize(static_cast<Eigen::Index>(weights_.size()) * n);
        e.valid = Eigen::Array<bool, Eigen::Dynamic, 1>::Constant(e.field.size(), true);
        for (std::size_t b = 0; b < weights_.size(); ++b) {
            const Field field = instrument.true_field(command, b);
            detail::require_shape(field, dark_hole_.grid().rows(), dark_hole_.grid().cols(), "BandPerfectEstimator true field");
            for (Eigen::Index p = 0; p < n; ++p)
                e.field(static_cast<Eigen::Index>(b) * n + p) = std::sqrt(weights_[b]) * field(pixels_[static_cast<std::size_t>(p)]);
        }
        return e;
    }

private:
    Region dark_hole_;
    std::vector<Eigen::Index> pixels_;
    std::vector<double> weights_;
};

/// Sub-band `b`'s own field from an estimate stacked over `weights.size()` sub-bands (as the band's estimators give
/// it, each sub-band's values times √w_b): its segment divided by √w_b, with its valid flags.
inline FieldEstimate sub_band_estimate(const FieldEstimate& stacked, std::size_t b, const std::vector<double>& weights) {
    detail::require(b < weights.size(), "sub_band_estimate sub-band", "an index below the " + std::to_string(weights.size()) + " weights", b);
    detail::require(weights[b] > 0, "sub_band_estimate weights", "a positive weight for the sub-band asked for", weights[b]);
    const auto count = static_cast<Eigen::Index>(weights.size());
    detail::require(stacked.field.size() % count == 0 && stacked.valid.size() == stacked.field.size(), "sub_band_estimate stacked",
                    "an estimate of the same number of values for each of the " + std::to_string(weights.size()) + " sub-bands",
                    stacked.field.size());
    const Eigen::Index n = stacked.field.size() / count, at = static_cast<Eigen::Index>(b) * n;
    return {stacked.field.segment(at, n) / std::sqrt(weights[b]), stacked.valid.segment(at, n)};
}

}  // namespace darkhole
