#pragma once
// The dark-hole loop: per iteration, probe images and an estimate, an EFC step, then the corrected image,
// composed from any instrument, estimator and controller (in the shape of Boost.Odeint's integrate functions).

#include <algorithm>
#include <chrono>
#include <cmath>
#include <functional>
#include <optional>
#include <utility>
#include <vector>

#include "darkhole/control/efc.hpp"
#include "darkhole/core/concepts.hpp"
#include "darkhole/metrics/contrast.hpp"

namespace darkhole {

/// An estimator: estimates the dark-hole field at a DM command, taking the images it needs from an instrument.
template <class E, class I>
concept EstimatorFor = Instrument<I> && requires(E& e, I& inst, const Vector& command) {
    { e.estimate(inst, command) } -> std::convertible_to<FieldEstimate>;
    { e.dark_hole() } -> std::convertible_to<const Region&>;
};

/// A controller: from an estimate and the current command, the next command.
template <class K>
concept Controller = requires(K& k, const FieldEstimate& e, const Vector& command, Jacobian j) {
    typename K::regularization_type;
    { k.correct(e, command) } -> std::convertible_to<Correction>;
    k.set_jacobian(std::move(j));
    k.set_regularization(std::declval<typename K::regularization_type>());
};

/// What happened in one iteration; iteration 0 is the image before any correction.
struct IterationRecord {
    int iteration = 0;
    /// Mean normalised intensity over the dark hole in the corrected image the instrument returned.
    double mean_normalized_intensity = 0.0;
    Eigen::Index valid_pixels = 0;
    double valid_fraction = 0.0;
    /// Dark-hole pixels the estimator left out because an image was bad there (`FieldEstimate::bad_pixels`).
    Eigen::Index bad_pixels = 0;
    Eigen::Index clipped_actuators = 0;
    bool relinearized = false;
    /// The intensity rose `max_rising_iterations` times in a row: the loop went back to the best command so
    /// far and lowered the gain; `command` and `image` are then the best command's.
    bool reverted = false;
    Vector command;
    Image image;
    /// The estimate of the field before this iteration's correction (empty for iteration 0).
    FieldEstimate estimate;
    double seconds_linearization = 0.0;
    double seconds_estimation = 0.0;
    double seconds_control = 0.0;
    double seconds = 0.0;
};

/// Options of `run_dark_hole_loop` for a controller whose regularisation type is `R`.
template <class R>
struct LoopOptions {
    int iterations = 10;
    /// Re-linearise the Jacobian (and the estimator, if it can) around the current command every this many
    /// iterations; 0 never. Needs `jacobian`.
    int relinearize_every = 0;
    std::function<Jacobian(const Vector& command)> jacobian = {};
    /// Regularisation for an iteration (1-based); an empty optional keeps the current one.
    std::function<std::optional<R>(int iteration)> regularization = {};
    /// Divergence guard: after this many iterations in a row that raise the dark hole's mean intensity above
    /// the best so far, return to the best command and multiply the gain by `gain_backoff`; 0 = off.
    int max_rising_iterations = 0;
    double gain_backoff = 0.5;
};

/// A Tikhonov schedule in the manner of FALCO's "beta bumping": α₀ on the first iteration, halved on each next
/// one down to `floor`·α₀, and bumped back to α₀ every `bump_every` iterations, so weakly sensed modes are
/// reached without running away. Use as `LoopOptions<Tikhonov>::regularization`.
struct RelaxAndBump {
    double alpha0 = 1e-2;
    double floor = 0.25;
    int bump_every = 5;

    std::optional<Tikhonov> operator()(int iteration) const {
        detail::require(std::isfinite(alpha0) && alpha0 > 0, "RelaxAndBump alpha0", "a positive Tikhonov parameter", alpha0);
        detail::require(floor > 0 && floor <= 1, "RelaxAndBump floor", "a fraction in (0, 1]", floor);
        detail::require(bump_every >= 1, "RelaxAndBump bump_every", "a period of at least 1 iteration", bump_every);
        if (iteration % bump_every == 0) return Tikhonov{alpha0};
        return Tikhonov{std::max(alpha0 * floor, alpha0 / std::pow(2.0, iteration % bump_every - 1))};
    }
};

/// The default observer: ignores every record.
struct NullObserver {
    void operator()(const IterationRecord&) const {}
};

/// Runs the dark-hole loop from `command` and returns the records of iterations 0 … options.iterations; the
/// observer sees each record as soon as it is complete.
template <class I, class E, Controller K, class Observer = NullObserver>
    requires Instrument<I> && EstimatorFor<E, I> && std::invocable<Observer&, const IterationRecord&>
std::vector<IterationRecord> run_dark_hole_loop(I& instrument, E& estimator, K& controller, Vector command,
                                                const LoopOptions<typename K::regularization_type>& options,
                                                Observer&& observer = {}) {
    detail::require(options.iterations >= 0, "LoopOptions iterations", "a non-negative count", options.iterations);
    detail::require(options.relinearize_every >= 0, "LoopOptions relinearize_every", "a non-negative period",
                    options.relinearize_every);
    detail::require(options.relinearize_every == 0 || static_cast<bool>(options.jacobian), "LoopOptions jacobian",
                    "a Jacobian function when relinearize_every > 0");
    detail::require(command.allFinite(), "run_dark_hole_loop command", "finite heights");
    detail::require(options.max_rising_iterations >= 0, "LoopOptions max_rising_iterations", "a non-negative count",
                    options.max_rising_iterations);
    detail::require(options.gain_backoff > 0 && options.gain_backoff <= 1, "LoopOptions gain_backoff",
                    "a factor in (0, 1]", options.gain_backoff);
    using clock = std::chrono::steady_clock;
    const auto seconds_since = [](clock::time_point t) { return std::chrono::duration<double>(clock::now() - t).count(); };
    const Region& dark_hole = estimator.dark_hole();

    std::vector<IterationRecord> records;
    IterationRecord initial;
    const auto t0 = clock::now();
    initial.command = command;
    initial.image = instrument.image(command);
    initial.mean_normalized_intensity = mean_normalized_intensity(initial.image, dark_hole);
    initial.valid_pixels = dark_hole.count();
    initial.valid_fraction = 1.0;
    initial.seconds = seconds_since(t0);
    double best_mean = initial.mean_normalized_intensity;
    Vector best_command = command;
    int rising = 0;
    observer(initial);
    records.push_back(std::move(initial));

    for (int it = 1; it <= options.iterations; ++it) {
        IterationRecord r;
        r.iteration = it;
        const auto start = clock::now();
        if (options.relinearize_every > 0 && it > 1 && (it - 1) % options.relinearize_every == 0) {
            controller.set_jacobian(options.jacobian(command));
            if constexpr (requires { estimator.relinearize(command); }) estimator.relinearize(command);
            r.relinearized = true;
        }
        if (options.regularization)
            if (auto reg = options.regularization(it)) controller.set_regularization(std::move(*reg));
        r.seconds_linearization = seconds_since(start);

        const auto t_estimate = clock::now();
        r.estimate = estimator.estimate(instrument, command);
        r.seconds_estimation = seconds_since(t_estimate);

        const auto t_control = clock::now();
        Correction c = controller.correct(r.estimate, command);
        r.seconds_control = seconds_since(t_control);
        command = std::move(c.command);
        r.clipped_actuators = c.clipped;
        r.valid_pixels = r.estimate.valid_count();
        r.bad_pixels = r.estimate.bad_pixels;
        r.valid_fraction = static_cast<double>(r.valid_pixels) / static_cast<double>(dark_hole.count());

        r.command = command;
        r.image = instrument.image(command);
        r.mean_normalized_intensity = mean_normalized_intensity(r.image, dark_hole);
        if (r.mean_normalized_intensity < best_mean) {
            best_mean = r.mean_normalized_intensity;
            best_command = command;
            rising = 0;
        } else if (options.max_rising_iterations > 0 && ++rising >= options.max_rising_iterations) {
            command = best_command;
            if constexpr (requires { controller.set_gain(controller.options().gain); })
                controller.set_gain(controller.options().gain * options.gain_backoff);
            r.reverted = true;
            r.command = command;
            r.image = instrument.image(command);
            r.mean_normalized_intensity = mean_normalized_intensity(r.image, dark_hole);
            rising = 0;
        }
        r.seconds = seconds_since(start);
        observer(r);
        records.push_back(std::move(r));
    }
    return records;
}

}  // namespace darkhole
