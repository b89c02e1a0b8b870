#pragma once
// Keeping a dark hole: after the digging, a run of exposures in which the instrument drifts and the loop holds the
// dark hole with few or no images spent on anything but science. Each step estimates (when due), corrects and keeps
// a science image: an estimator whose images are themselves science frames (the dithered images of `EkfEstimator`)
// spends none on estimation; pair-wise probing spends 2k per estimate; the perfect estimator none. The run stops when
// the instrument has taken `images` images in all, so every estimator is judged over the same exposures and, on a
// simulation whose drift steps per image, the same drift.

#include <chrono>
#include <cmath>
#include <functional>
#include <limits>
#include <optional>
#include <vector>

#include "darkhole/estimation/band_pairwise.hpp"
#include "darkhole/estimation/ekf.hpp"
#include "darkhole/loop/dark_hole_loop.hpp"

namespace darkhole {

struct MaintenanceCheckpoint;

/// Options of `run_maintenance`.
struct MaintenanceOptions {
    /// Images the maintenance takes in all, science and estimation.
    long images = 500;
    /// Estimate and correct every this many steps (1: every step; 0: never, the open loop).
    int estimate_every = 1;
    /// Called after every step with the maintenance's whole state, e.g. to write it to a file.
    std::function<void(const MaintenanceCheckpoint&)> checkpoint = {};
};

/// One step of maintenance: its science image's mean over the dark hole and what the estimation cost.
struct MaintenanceRecord {
    /// The step's number, from 1.
    int step = 0;
    /// Images taken since the maintenance began, this step's included.
    long images = 0;
    /// Mean normalised intensity of this step's science image over the dark hole's finite pixels.
    double mean_normalized_intensity = 0.0;
    /// This step estimated (and corrected).
    bool estimated = false;
    /// The images the estimate took that were not science frames.
    long estimation_images = 0;
    /// The controller's command of the science image (empty if the step took none).
    Vector command;
    /// The command the DM had for the science image, an EKF's dither added (empty if none).
    Vector science_command;
    /// The field estimate (empty if none).
    FieldEstimate estimate;
    /// With a simulation: the estimate against the true field at the command it was made for, ‖x − E‖/‖E‖ over the valid
    /// pixels (`estimation_error`; NaN when unknown or not estimated).
    double estimate_relative_error = std::numeric_limits<double>::quiet_NaN();
    /// Wall time of the step, seconds.
    double seconds = 0.0;
};

/// Everything maintenance needs to go on after its last step as if it had never stopped (`resume_maintenance`).
struct MaintenanceCheckpoint {
    /// Every step so far.
    std::vector<MaintenanceRecord> records;
    /// The controller's command the next step starts from.
    Vector command;
    /// Images taken since maintenance began.
    long images = 0;
    /// How many images the last estimate took (with its science image).
    long last_estimate = 1;
    /// The instrument's image count (`images_taken()`, restored by `resume_after`, which on a simulation rebuilds its
    /// drift and noise draws); −1: none.
    long images_taken = -1;
    /// The estimator's state, if it keeps one from image to image (the EKF's field, covariance and step count).
    std::optional<EkfState> filter;

    /// The last step's number (0 before the first).
    [[nodiscard]] int step() const { return records.empty() ? 0 : records.back().step; }
};

namespace detail {

template <class E>
constexpr bool images_are_science = requires { requires E::images_are_science; };

/// A band's estimate (stacked, each sub-band times √w_b) against the simulation's true sub-band fields stacked the
/// same way: ‖x − E‖/‖E‖ over the valid values.
template <class I>
double band_estimation_error(const FieldEstimate& estimate, I& instrument, const Vector& command, const Region& dark_hole,
                             const std::vector<double>& weights) {
    const FieldEstimate truth = BandPerfectEstimator(dark_hole, weights).estimate(instrument, command);
    require_count(estimate.field.size(), truth.field.size(), "maintenance estimate", "values (one per pixel of every sub-band)");
    double error = 0, norm = 0;
    for (Eigen::Index i = 0; i < truth.field.size(); ++i)
        if (estimate.valid(i)) error += std::norm(estimate.field(i) - truth.field(i)), norm += std::norm(truth.field(i));
    return norm > 0 ? std::sqrt(error / norm) : std::numeric_limits<double>::quiet_NaN();
}

inline void require_maintenance_options(const MaintenanceOptions& options) {
    require(options.images >= 1, "MaintenanceOptions images", "at least one image", options.images);
    require(options.estimate_every >= 0, "MaintenanceOptions estimate_every", "a non-negative period (0: never)", options.estimate_every);
}

/// Maintenance from the state after step `state.step()` until `options.images` images are taken.
template <class I, class E, class K, class Observer>
std::vector<MaintenanceRecord> continue_maintenance(I& instrument, E& estimator, K& controller, MaintenanceCheckpoint state,
                                                    const MaintenanceOptions& options, Observer& observer) {
    constexpr bool science_estimates = images_are_science<E>;
    const Region& dark_hole = estimator.dark_hole();
    Vector& command = state.command;
    long& taken = state.images;
    for (int step = state.step() + 1; taken < options.images; ++step) {
        const auto start = std::chrono::steady_clock::now();
        MaintenanceRecord r;
        r.step = step;
        Image science;
        // an estimate that would not fit in the images left (as many as the last one took) is not started
        if (options.estimate_every > 0 && (step - 1) % options.estimate_every == 0 && taken + state.last_estimate <= options.images) {
            r.estimate = estimator.estimate(instrument, command);
            r.estimated = true;
            const auto images = static_cast<long>(r.estimate.images.size());
            state.last_estimate = images + (science_estimates && images > 0 ? 0 : 1);
            taken += images;
            if constexpr (FieldInstrument<I>)
                r.estimate_relative_error = estimation_error(r.estimate, instrument.true_field(command), dark_hole).relative;
            else if constexpr (requires { estimator.weights(); instrument.true_field(command, std::size_t{0}); })
                r.estimate_relative_error = band_estimation_error(r.estimate, instrument, command, dark_hole, estimator.weights());
            if (science_estimates && images > 0) {
                science = r.estimate.images.back();
                r.command = command;
                r.science_command = r.estimate.commands.empty() ? command : r.estimate.commands.back();
                r.estimation_images = images - 1;
            } else {
                r.estimation_images = images;
            }
            command = controller.correct(r.estimate, command).command;
            r.estimate.images.clear();
            r.estimate.sub_band_images.clear();
        }
        if (science.size() == 0 && taken < options.images) {
            science = instrument.image(command);
            r.command = r.science_command = command;
            ++taken;
        }
        r.images = taken;
        r.mean_normalized_intensity = science.size() > 0 ? mean_normalized_intensity(science, dark_hole) : std::numeric_limits<double>::quiet_NaN();
        r.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
        state.records.push_back(std::move(r));
        if (options.checkpoint) {
            if constexpr (requires { instrument.images_taken(); }) state.images_taken = instrument.images_taken();
            if constexpr (requires { estimator.state(); }) state.filter = estimator.state();
            options.checkpoint(state);
        }
        observer(state.records.back());
    }
    return std::move(state.records);
}

}  // namespace detail

/// Holds the dark hole from `command` for `options.images` images: each step estimates (every `estimate_every` steps),
/// corrects, and keeps a science image, which is the estimator's own image if it says its images are science
/// frames (`images_are_science`), else one taken at the corrected command. An estimate is skipped when the images it
/// would take (as many as the last one, plus the science image) no longer fit. Returns one record per step.
template <class I, class E, Controller K, class Observer = NullObserver>
    requires Instrument<I> && EstimatorFor<E, I> && std::invocable<Observer&, const MaintenanceRecord&>
std::vector<MaintenanceRecord> run_maintenance(I& instrument, E& estimator, K& controller, Vector command, const MaintenanceOptions& options,
                                               Observer&& observer = {}) {
    detail::require_maintenance_options(options);
    detail::require(command.allFinite(), "run_maintenance command", "finite heights");
    MaintenanceCheckpoint state;
    state.command = std::move(command);
    state.last_estimate = detail::images_are_science<E> ? 0 : 1;
    return detail::continue_maintenance(instrument, estimator, controller, std::move(state), options, observer);
}

/// Continues maintenance from a checkpoint: restores the instrument's image count (and with it a simulation's drift),
/// the filter's state, shows the observer the checkpoint's records and takes the remaining images. With the same
/// configuration and seeds the records equal those of a run that never stopped.
template <class I, class E, Controller K, class Observer = NullObserver>
    requires Instrument<I> && EstimatorFor<E, I> && std::invocable<Observer&, const MaintenanceRecord&>
std::vector<MaintenanceRecord> resume_maintenance(I& instrument, E& estimator, K& controller, MaintenanceCheckpoint state,
                                                  const MaintenanceOptions& options, Observer&& observer = {}) {
    detail::require_maintenance_options(options);
    detail::require(state.command.allFinite() && state.command.size() > 0, "MaintenanceCheckpoint command", "finite heights");
    detail::require(state.images >= 0 && state.images <= options.images, "MaintenanceCheckpoint images",
                    "at most MaintenanceOptions images (" + std::to_string(options.images) + ")", state.images);
    for (std::size_t i = 0; i < state.records.size(); ++i)
        detail::require(state.records[i].step == static_cast<int>(i) + 1, "MaintenanceCheckpoint records", "steps 1, 2, 3, ... in order");
    if constexpr (requires { estimator.restore(*state.filter); }) {
        detail::require(state.filter.has_value(), "MaintenanceCheckpoint filter", "the filter's state (the estimator keeps one)");
        estimator.restore(*state.filter);
    }
    if constexpr (requires { instrument.resume_after(state.images_taken); })
        if (state.images_taken >= 0) instrument.resume_after(state.images_taken);
    for (const auto& r : state.records) observer(r);
    return detail::continue_maintenance(instrument, estimator, controller, std::move(state), options, observer);
}

}  // namespace darkhole
