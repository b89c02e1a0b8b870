#pragma once
// Pair-wise probing over a band: one estimator per sub-band, each with its sub-band's own model and probe fields,
// fed by the sub-band images of the same exposures; the estimates stacked by sub-band, weighted as the band's
// Jacobian is (see `stack_sub_bands`), for one EFC step over the band.

#include <cmath>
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
        : dark_hole_(dark_hole), weights_(sub_band_weights(model.band(), std::move(weights))), follow_dm_(options.follow_dm) {
        detail::require(dark_hole.grid() == model.focal_grid(), "BandPairwiseEstimator dark_hole", "a region on the band's detector grid");
        // one probe height for the whole band: each sub-band's own rule would give each its own probes
        detail::require(!options.adaptive.enabled, "BandPairwiseEstimator options", "fixed probe heights (adaptive probes are monochromatic)");
        for (std::size_t b = 0; b < model.sub_band_count(); ++b) {
            const OpticalModel<C>& m = model.sub_band_model(b);
            estimators_.emplace_back(m, dark_hole.on(m.focal_grid()), probes, options);
        }
    }

    [[nodiscard]] const Region& dark_hole() const { return dark_hole_; }
    [[nodiscard]] const std::vector<double>& weights() const { return weights_; }
    [[nodiscard]] std::size_t sub_band_count() const { return estimators_.size(); }
    [[nodiscard]] const PairwiseEstimator<C>& sub_band(std::size_t b) const {
        detail::require(b < estimators_.size(), "BandPairwiseEstimator sub-band", "an index below the number of sub-bands", b);
        return estimators_[b];
    }
    [[nodiscard]] const std::vector<Vector>& probes() const { return estimators_.front().probes(); }
    /// Pixels whose estimate can be used, sub-band by sub-band (the rows of the band's Jacobian).
    [[nodiscard]] Eigen::Array<bool, Eigen::Dynamic, 1> usable() const {
        Eigen::Array<bool, Eigen::Dynamic, 1> out(static_cast<Eigen::Index>(estimators_.size()) * dark_hole_.count());
        for (std::size_t b = 0; b < estimators_.size(); ++b) out.segment(static_cast<Eigen::Index>(b) * dark_hole_.count(), dark_hole_.count()) = estimators_[b].usable();
        return out;
    }
    [[nodiscard]] const Vector& linearization_command() const { return estimators_.front().linearization_command(); }
    /// Recomputes every sub-band's probe fields around `command`.
    void relinearize(const Vector& command) {
        for (PairwiseEstimator<C>& e : estimators_) e.relinearize(command);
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

    /// Takes the 2k probe exposures around `command` from `instrument` (one image per sub-band each) and estimates.
    template <SubBandInstrument I>
    [[nodiscard]] FieldEstimate estimate(I& instrument, const Vector& command) {
        if (follow_dm_ && command != linearization_command()) relinearize(command);
        std::vector<std::vector<Image>> exposures;
        for (const Vector& probe : probes())
            for (const double sign : {1.0, -1.0}) exposures.push_back(instrument.images(command + sign * probe));
        return estimate_from(exposures);
    }

private:
    Region dark_hole_;
    std::vector<double> weights_;
    bool follow_dm_;
    std::vector<PairwiseEstimator<C>> estimators_;
};

}  // namespace darkhole
