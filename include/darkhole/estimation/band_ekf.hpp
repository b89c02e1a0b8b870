#pragma once
// Dark-hole maintenance over a band with a camera per sub-band: one extended Kalman filter per sub-band (its state
// the sub-band's field at each dark-hole pixel), all fed by the same exposures. The DM is one, so the dither is one:
// each exposure is taken at the controller's command plus one dither, and each sub-band's filter updates with its
// own camera's image, its own rows of the band's Jacobian and its camera's share of the photons.

#include <algorithm>
#include <cmath>
#include <vector>

#include "darkhole/estimation/band_pairwise.hpp"
#include "darkhole/estimation/ekf.hpp"
#include "darkhole/optics/polychromatic_model.hpp"

namespace darkhole {

/// The EKF over a band: the estimator concept's `estimate` takes one exposure (one image per sub-band camera) at the
/// command plus the next dither and returns every sub-band's field at the command, stacked as the band's estimators
/// stack it (sub-band by sub-band, each sub-band's values times √w_b), every pixel valid.
class BandEkfEstimator {
public:
    /// Its exposures are science frames (dithered).
    static constexpr bool images_are_science = true;

    /// `jacobian` is the band's stacked Jacobian (`band_jacobian` with `weights`, see `sub_band_weights`);
    /// `options.peak_photons` is the whole band's photons in the off-axis peak per exposure, of which each sub-band
    /// camera receives its sub-band's share of the light.
    BandEkfEstimator(const Jacobian& jacobian, const Band& band, const Region& dark_hole, EkfOptions options, std::vector<double> weights = {})
        : dark_hole_(dark_hole), band_(band), weights_(sub_band_weights(band, std::move(weights))) {
        const auto count = static_cast<Eigen::Index>(weights_.size()), n = dark_hole.count();
        detail::require(jacobian.matrix.rows() == count * n && static_cast<Eigen::Index>(jacobian.pixels.size()) == count * n,
                        "BandEkfEstimator jacobian",
                        "the band's stacked Jacobian, " + std::to_string(n) + " dark-hole rows for each of the " + std::to_string(count) + " sub-bands",
                        jacobian.matrix.rows());
        for (std::size_t b = 0; b < weights_.size(); ++b) {
            detail::require(weights_[b] > 0, "BandEkfEstimator weights", "a positive weight for every sub-band (a filter needs its rows)", weights_[b]);
            const Eigen::Index at = static_cast<Eigen::Index>(b) * n;
            Jacobian sub{.matrix = jacobian.matrix.middleRows(at, n) / std::sqrt(weights_[b]),
                         .actuators = jacobian.actuators,
                         .actuator_count = jacobian.actuator_count,
                         .pixels = {jacobian.pixels.begin() + at, jacobian.pixels.begin() + at + n},
                         .command = jacobian.command,
                         .dm_columns = jacobian.dm_columns};
            EkfOptions o = options;
            o.peak_photons = options.peak_photons * band.sub_bands()[b].weight();
            filters_.emplace_back(std::move(sub), dark_hole, o);
        }
    }

    /// The dark hole on the band's detector grid.
    [[nodiscard]] const Region& dark_hole() const { return dark_hole_; }
    /// Each sub-band's weight in the band's mean intensity.
    [[nodiscard]] const std::vector<double>& weights() const { return weights_; }
    /// The number of sub-band cameras (one filter each).
    [[nodiscard]] std::size_t sub_band_count() const { return filters_.size(); }
    /// The filter of sub-band `b`.
    [[nodiscard]] const EkfEstimator& sub_band(std::size_t b) const {
        detail::require(b < filters_.size(), "BandEkfEstimator sub-band", "an index below the number of sub-bands", b);
        return filters_[b];
    }
    /// Whether the filters have their first state.
    [[nodiscard]] bool started() const { return filters_.front().started(); }

    /// Starts every sub-band's filter from `estimate` (stacked as the band's estimators give it) at `command`; see
    /// `EkfEstimator::start`.
    void start(const FieldEstimate& estimate, const Vector& command, double relative_variance = 1.0) {
        for (std::size_t b = 0; b < filters_.size(); ++b) filters_[b].start(sub_band_estimate(estimate, b, weights_), command, relative_variance);
    }
    /// The filters' states as one: fields and covariances sub-band after sub-band (unweighted), the command and the step count.
    [[nodiscard]] EkfState state() const {
        const Eigen::Index n = dark_hole_.count();
        EkfState s;
        s.field.resize(static_cast<Eigen::Index>(filters_.size()) * n);
        s.covariance.resize(s.field.size(), 3);
        for (std::size_t b = 0; b < filters_.size(); ++b) {
            const EkfState& f = filters_[b].state();
            s.field.segment(static_cast<Eigen::Index>(b) * n, n) = f.field;
            s.covariance.middleRows(static_cast<Eigen::Index>(b) * n, n) = f.covariance;
        }
        s.command = filters_.front().state().command;
        s.steps = filters_.front().state().steps;
        return s;
    }
    /// Puts back a state `state()` returned.
    void restore(const EkfState& s) {
        const Eigen::Index n = dark_hole_.count();
        detail::require(s.field.size() == static_cast<Eigen::Index>(filters_.size()) * n && s.covariance.rows() == s.field.size(),
                        "BandEkfEstimator::restore state", "a field and covariance of every sub-band's dark-hole pixels", s.field.size());
        for (std::size_t b = 0; b < filters_.size(); ++b)
            filters_[b].restore({.field = s.field.segment(static_cast<Eigen::Index>(b) * n, n),
                                 .covariance = s.covariance.middleRows(static_cast<Eigen::Index>(b) * n, n),
                                 .command = s.command,
                                 .steps = s.steps});
    }

    /// Adds sub-band `b`'s process noise for a drift the actuators' walk does not describe (see
    /// `EkfEstimator::add_process_noise`; `aberration_process_noise` of the sub-band's model).
    void add_process_noise(std::size_t b, const Eigen::MatrixX3d& per_pixel) {
        detail::require(b < filters_.size(), "BandEkfEstimator::add_process_noise sub-band", "an index below the number of sub-bands", b);
        filters_[b].add_process_noise(per_pixel);
    }

    /// The dither rms of the next exposure: the largest any sub-band's filter asks for (the DM is one).
    [[nodiscard]] double dither_rms() const {
        double rms = 0;
        for (const EkfEstimator& f : filters_) rms = std::max(rms, f.dither_rms());
        return rms;
    }

    /// Takes the next exposure at `command` plus the next dither, updates every sub-band's filter with its camera's
    /// image, and returns the band's field at `command`.
    template <SubBandInstrument I>
    [[nodiscard]] FieldEstimate estimate(I& instrument, const Vector& command) {
        detail::require(started(), "BandEkfEstimator", "a started filter (start it from an estimate, or restore a state)");
        const Vector d = filters_.front().dither(filters_.front().state().steps + 1, dither_rms());
        const Vector applied = command + d;
        std::vector<Image> images = instrument.images(applied);
        detail::require_count(images.size(), filters_.size(), "BandEkfEstimator instrument", "images per exposure (one per sub-band camera)");
        const Eigen::Index n = dark_hole_.count();
        FieldEstimate e;
        e.field.resize(static_cast<Eigen::Index>(filters_.size()) * n);
        for (std::size_t b = 0; b < filters_.size(); ++b) {
            detail::require(images[b].rows() == dark_hole_.map().rows() && images[b].cols() == dark_hole_.map().cols(), "BandEkfEstimator instrument",
                            "sub-band images on the dark hole's grid");
            e.field.segment(static_cast<Eigen::Index>(b) * n, n) = std::sqrt(weights_[b]) * filters_[b].update(images[b], command, d);
        }
        e.valid = Eigen::Array<bool, Eigen::Dynamic, 1>::Constant(e.field.size(), true);
        e.images.push_back(weighted_by_sub_band(band_, images));
        e.commands.push_back(applied);
        e.sub_band_images.push_back(std::move(images));
        return e;
    }

private:
    Region dark_hole_;
    Band band_;
    std::vector<double> weights_;
    std::vector<EkfEstimator> filters_;
};

}  // namespace darkhole
