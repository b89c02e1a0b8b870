#pragma once
// The dark-hole loop: per iteration, probe images and an estimate, an EFC step, then the corrected image,
// composed from any instrument, estimator and controller (in the shape of Boost.Odeint's integrate functions).

#include <algorithm>
#include <chrono>
#include <cmath>
#include <functional>
#include <string>
#include <optional>
#include <utility>
#include <vector>

#include "darkhole/control/efc.hpp"
#include "darkhole/core/concepts.hpp"
#include "darkhole/estimation/model_calibration.hpp"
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
concept Controller = requires(K& k, const FieldEstimate& e, const Vector& command) {
    typename K::regularization_type;
    { k.correct(e, command) } -> std::convertible_to<Correction>;
    k.set_regularization(std::declval<typename K::regularization_type>());
};

/// A controller that keeps a Jacobian (`Efc`): the loop re-linearises it through `LoopOptions::jacobian`. One without
/// (`AdjointEfc`) linearises its model at every command it corrects, and the loop's re-linearisations leave it alone.
template <class K>
concept JacobianController = Controller<K> && requires(K& k, Jacobian j) { k.set_jacobian(std::move(j)); };

/// What happened in one iteration; iteration 0 is the image before any correction.
struct IterationRecord {
    /// The iteration's number (0: before any correction).
    int iteration = 0;
    /// Mean normalised intensity over the dark hole's finite pixels in the corrected image the instrument
    /// returned (a camera's NaN pixels are left out of the mean).
    double mean_normalized_intensity = 0.0;
    /// Dark-hole pixels whose estimate was usable.
    Eigen::Index valid_pixels = 0;
    /// Those pixels as a fraction of the dark hole.
    double valid_fraction = 0.0;
    /// Dark-hole pixels the estimator left out because an image was bad there (`FieldEstimate::bad_pixels`).
    Eigen::Index bad_pixels = 0;
    /// Actuators clipped at the stroke limit.
    Eigen::Index clipped_actuators = 0;
    /// The factor the controller scaled its step by to respect the per-iteration step limit (1: not limited).
    double step_scale = 1.0;
    /// The Jacobian (and a re-linearisable estimator) were linearised around this iteration's command on the
    /// `relinearize_every` schedule: here, or by the calibration that ended the previous iteration.
    bool relinearized = false;
    /// A model calibration ran after this iteration's image (the iterations after it use the calibrated model).
    bool calibrated = false;
    /// The calibration's cost per data point when it stopped (0 if none ran).
    double calibration_cost = 0.0;
    /// Its optimiser's iterations (0 if none ran).
    int calibration_iterations = 0;
    /// The factor the estimator's probes were scaled by (adaptive probes; 1 otherwise).
    double probe_scale = 1.0;
    /// The divergence guard fired (or the guarded loop's last iteration rose): the loop went back to the best
    /// command so far and lowered the gain; `command` and `image` are then the best command's.
    bool reverted = false;
    /// The command after this iteration's correction (heights, m), whose image `image` is.
    Vector command;
    /// The image at `command`, normalised intensity.
    Image image;
    /// The estimate of the field before this iteration's correction (empty for iteration 0). A checkpoint
    /// keeps its field and flags, not its probe images; the record keeps no sub-band images (a calibrating loop's
    /// exposures hold them).
    FieldEstimate estimate;
    /// Seconds spent linearising (the Jacobian, the probes).
    double seconds_linearization = 0.0;
    /// Seconds spent estimating (the probe images included).
    double seconds_estimation = 0.0;
    /// Seconds spent computing the correction.
    double seconds_control = 0.0;
    /// Seconds spent calibrating the model.
    double seconds_calibration = 0.0;
    /// Wall time of the iteration, seconds.
    double seconds = 0.0;
};

/// Everything the loop needs to go on after its last record as if it had never stopped: written after every
/// iteration through `LoopOptions::checkpoint`, read back by `resume_dark_hole_loop`.
struct LoopCheckpoint {
    /// Every iteration so far, 0 first.
    std::vector<IterationRecord> records;
    /// The command the next iteration starts from.
    Vector command;
    /// The best command so far (lowest mean).
    Vector best_command;
    /// The mean normalised intensity at `best_command`.
    double best_mean = 0.0;
    /// Iterations in a row that stayed above the best so far.
    int rising = 0;
    /// The controller's gain after the guard's back-offs (0: the controller has no gain to restore).
    double gain = 0.0;
    /// Where the loop last re-linearised the controller's Jacobian (empty: the Jacobian it was given).
    std::optional<Vector> jacobian_command;
    /// The estimator's linearisation point, if it has one (`linearization_command()`).
    std::optional<Vector> estimator_command;
    /// The instrument's image count, if it keeps one (`images_taken()`, restored by `resume_after`); −1: none.
    long images_taken = -1;
    /// A calibrating loop's exposures kept for its next calibrations (oldest first).
    std::vector<Exposure> exposures;
    /// The state of the last calibration (`CalibrationReport::coefficients`; empty: none yet).
    std::optional<Vector> calibration;

    /// The last completed iteration.
    [[nodiscard]] int iteration() const { return records.empty() ? -1 : records.back().iteration; }
};

/// Options of `run_dark_hole_loop` for a controller whose regularisation type is `R`.
template <class R>
struct LoopOptions {
    /// Iterations after the first image.
    int iterations = 10;
    /// Re-linearise the Jacobian (and the estimator, if it can) around the current command every this many
    /// iterations, unless the last one linearised (or the calibration after it) was around this command; 0 never.
    /// Needs `jacobian`.
    int relinearize_every = 0;
    /// The Jacobian at a command (the model's, calibrated if the loop calibrates): for re-linearisations.
    std::function<Jacobian(const Vector& command)> jacobian = {};
    /// Regularisation for an iteration (1-based); an empty optional keeps the current one. Must depend on the
    /// iteration only (a resumed loop replays it to find the current one).
    std::function<std::optional<R>(int iteration)> regularization = {};
    /// Steps through the model for each correction (`Efc::correct_through`): 1 is the linear EFC step; more follow
    /// the model's non-linear response where the strokes leave the linear regime. Needs `model_field` and a
    /// controller with `correct_through`.
    int model_steps = 1;
    /// The model's dark-hole field at a command, in the rows of the controller's Jacobian (e.g. `model_field`,
    /// `band_model_field`); with a calibration, of the calibrated model, as `jacobian`.
    std::function<ComplexVector(const Vector& command)> model_field = {};
    /// Corrections computed on the model between two images: after the first, each re-linearises the controller
    /// (through `jacobian`) at the command so far and corrects the field the model predicts there, the estimate
    /// plus the model's change, E + F(a) − F(a₀), while that prediction keeps falling. 1 is one correction per
    /// image. Needs `jacobian` and `model_field`.
    int model_iterations = 1;
    /// Divergence guard: after this many iterations in a row that leave the dark hole's mean intensity above
    /// the best so far, return to the best command and multiply the gain by `gain_backoff`; 0 = off. With
    /// either guard on, a last iteration above the best also returns to the best command.
    int max_rising_iterations = 0;
    /// Divergence guard: an iteration whose mean intensity exceeds this factor times the best so far returns
    /// to the best command at once (and lowers the gain); 0 = off.
    double max_rise_factor = 0.0;
    /// The factor the guard multiplies the gain by when it returns to the best command.
    double gain_backoff = 0.5;
    /// Called after every iteration (0 included) with the loop's whole state, e.g. to write it to a file.
    std::function<void(const LoopCheckpoint&)> checkpoint = {};
    /// Model calibration (none if empty; see `calibrate_with`): fits the believed model to the exposures the loop
    /// keeps (every image it takes, with its command and, from a camera per sub-band, its sub-band images: the latest
    /// `calibration_exposures` of them) and returns what
    /// it found. It runs after iteration `calibrate_after`, then every `calibrate_every` iterations (0: once), but not
    /// after the last; the loop then gives the calibrated aberrations to the estimator (`set_model_aberrations`),
    /// re-linearises the estimator and, through `jacobian` (which must read the calibrated model), the controller
    /// around the current command.
    std::function<CalibrationReport(const std::vector<Exposure>&)> calibrate = {};
    /// Puts back the calibration state a report held (`CalibrationReport::coefficients`) and returns its aberrations:
    /// how a resumed loop restores its calibration.
    std::function<Aberrations(const Vector& state)> restore_calibration = {};
    /// The first calibration runs after this iteration.
    int calibrate_after = 1;
    /// Then every this many iterations (0: once).
    int calibrate_every = 0;
    /// The latest exposures a calibration fits.
    std::size_t calibration_exposures = 64;
    /// After a calibration, re-linearise the controller on the calibrated model too (through `jacobian`), or only
    /// the estimator (false: a controller still on the Jacobian it started with keeps it; one the loop has
    /// re-linearised, by `relinearize_every` or `model_iterations`, follows the calibration as with true, so that
    /// its Jacobian is always the latest model's, which a checkpoint rebuilds). EFC tolerates a Jacobian's error
    /// far better than pair-wise probing tolerates its probe fields' (on the SPHERE half dark hole the loop ends as
    /// deep or deeper over 5 seeds), and the Jacobian and its decomposition cost about a second each time.
    bool calibration_relinearizes_controller = true;
    /// When set, a resumed loop first sends the checkpoint's command once and hands its image here, before it
    /// goes on: a bench the stopped run left with a probe on its DM gets the loop's command back. The image is
    /// neither a record nor an exposure for the calibration (and, on a simulation, it draws noise a run that never
    /// stopped did not).
    std::function<void(const Image&)> resent_command = {};
};

/// Lets `options` calibrate through `calibration` (its `calibrate` and `restore_calibration` hooks); the controller's
/// Jacobians must come from `calibration.model()` too, e.g. `options.jacobian = relinearization(calibration.model(),
/// dark_hole)`. `calibration` must outlive the loop.
template <class R, AdjointCoronagraph C>
void calibrate_with(LoopOptions<R>& options, ModelCalibration<C>& calibration) {
    options.calibrate = [&calibration](const std::vector<Exposure>& exposures) { return calibration.calibrate(exposures); };
    options.restore_calibration = [&calibration](const Vector& state) {
        calibration.set_coefficients(state);
        return calibration.model().aberrations();
    };
}

/// A Tikhonov schedule in the manner of FALCO's "beta bumping": α₀ on the first iteration, halved on each next
/// one down to `floor`·α₀, and bumped back to α₀ on every multiple of `bump_every`, the halving starting again from
/// α₀ on the iteration after it (so with `bump_every` 5: α₀, α₀/2, α₀/4, …, α₀ at 5, α₀ at 6, α₀/2 at 7), so weakly
/// sensed modes are reached without running away. Use as `LoopOptions<Tikhonov>::regularization`.
struct RelaxAndBump {
    /// α₀, relative to the largest singular value.
    double alpha0 = 1e-2;
    /// The lowest α, as a fraction of α₀.
    double floor = 0.25;
    /// α returns to α₀ on every multiple of this iteration.
    int bump_every = 5;

    /// The regularisation of `iteration` (1-based).
    std::optional<Tikhonov> operator()(int iteration) const {
        detail::require(std::isfinite(alpha0) && alpha0 > 0, "RelaxAndBump alpha0", "a positive Tikhonov parameter", alpha0);
        detail::require(floor > 0 && floor <= 1, "RelaxAndBump floor", "a fraction in (0, 1]", floor);
        detail::require(bump_every >= 1, "RelaxAndBump bump_every", "a period of at least 1 iteration", bump_every);
        if (iteration % bump_every == 0) return Tikhonov{alpha0};
        return Tikhonov{std::max(alpha0 * floor, alpha0 / std::pow(2.0, iteration % bump_every - 1))};
    }
};

/// The default observer: ignores every record (of the loop or of the maintenance).
struct NullObserver {
    template <class Record>
    /// Does nothing.
    void operator()(const Record&) const {}
};

namespace detail {

/// Re-linearises `controller` around `command` if it keeps a Jacobian.
template <class K, class R>
void relinearize_controller(K& controller, const LoopOptions<R>& options, const Vector& command) {
    if constexpr (JacobianController<K>) controller.set_jacobian(options.jacobian(command));
}

/// Checks `options`; `keeps_jacobian`: for a controller that keeps a Jacobian (the loop needs `jacobian` to
/// re-linearise it).
template <class R>
void require_loop_options(const LoopOptions<R>& options, bool keeps_jacobian) {
    require(options.iterations >= 0, "LoopOptions iterations", "a non-negative count", options.iterations);
    require(options.relinearize_every >= 0, "LoopOptions relinearize_every", "a non-negative period", options.relinearize_every);
    require(options.relinearize_every == 0 || !keeps_jacobian || static_cast<bool>(options.jacobian), "LoopOptions jacobian",
            "a Jacobian function when relinearize_every > 0");
    require(options.max_rising_iterations >= 0, "LoopOptions max_rising_iterations", "a non-negative count",
            options.max_rising_iterations);
    require(options.max_rise_factor == 0 || (std::isfinite(options.max_rise_factor) && options.max_rise_factor > 1),
            "LoopOptions max_rise_factor", "a factor above 1 (or 0: off)", options.max_rise_factor);
    require(options.gain_backoff > 0 && options.gain_backoff <= 1, "LoopOptions gain_backoff", "a factor in (0, 1]",
            options.gain_backoff);
    require(options.model_steps >= 1, "LoopOptions model_steps", "at least one step", options.model_steps);
    require(options.model_steps == 1 || static_cast<bool>(options.model_field), "LoopOptions model_field",
            "a model-field function when model_steps > 1");
    require(options.model_iterations >= 1, "LoopOptions model_iterations", "at least one correction per image",
            options.model_iterations);
    require(options.model_iterations == 1 || (static_cast<bool>(options.model_field) && (!keeps_jacobian || static_cast<bool>(options.jacobian))),
            "LoopOptions model_field", "a model-field function and a Jacobian function when model_iterations > 1");
    if (options.calibrate) {
        require(static_cast<bool>(options.jacobian) || !keeps_jacobian || !options.calibration_relinearizes_controller, "LoopOptions jacobian",
                "a Jacobian function (of the calibrated model) when calibrate is set and calibration_relinearizes_controller");
        require(options.calibrate_after >= 1, "LoopOptions calibrate_after", "an iteration of at least 1", options.calibrate_after);
        require(options.calibrate_every >= 0, "LoopOptions calibrate_every", "a non-negative period (0: once)", options.calibrate_every);
        require(options.calibration_exposures >= 1, "LoopOptions calibration_exposures", "at least one exposure kept");
    }
}

template <class R>
bool calibrates_after(const LoopOptions<R>& options, int iteration) {
    if (!options.calibrate || iteration >= options.iterations || iteration < options.calibrate_after) return false;
    if (iteration == options.calibrate_after) return true;
    return options.calibrate_every > 0 && (iteration - options.calibrate_after) % options.calibrate_every == 0;
}

/// Keeps an image and its command (and its sub-band images, if a camera per sub-band took it) for the loop's
/// calibrations, dropping the oldest beyond the limit.
template <class R>
void keep_exposure(LoopCheckpoint& state, const LoopOptions<R>& options, const Vector& command, const Image& image,
                   std::vector<Image> sub_band_images = {}) {
    if (!options.calibrate) return;
    state.exposures.push_back({command, image, std::move(sub_band_images)});
    if (state.exposures.size() > options.calibration_exposures)
        state.exposures.erase(state.exposures.begin(), state.exposures.end() - static_cast<std::ptrdiff_t>(options.calibration_exposures));
}

/// The sub-band images of the instrument's last image, if it has a camera per sub-band and says them
/// (`last_sub_band_images()`); empty otherwise.
template <class I>
std::vector<Image> last_sub_band_images(const I& instrument) {
    if constexpr (requires { { instrument.last_sub_band_images() } -> std::convertible_to<std::vector<Image>>; })
        return instrument.last_sub_band_images();
    else
        return {};
}

/// `keep_exposure` for an image the loop took itself, with the instrument's sub-band images of it.
template <class R, class I>
void keep_instrument_image(LoopCheckpoint& state, const LoopOptions<R>& options, const I& instrument, const Vector& command,
                           const Image& image) {
    if (options.calibrate) keep_exposure(state, options, command, image, last_sub_band_images(instrument));
}

/// Hands the loop's state to `options.checkpoint`, if set, with the state the estimator, controller and
/// instrument keep.
template <class R, class I, class E, class K>
void save_checkpoint(LoopCheckpoint& state, const LoopOptions<R>& options, const I& instrument, const E& estimator,
                     const K& controller) {
    if (!options.checkpoint) return;
    if constexpr (requires { controller.options().gain; }) state.gain = controller.options().gain;
    if constexpr (requires { estimator.linearization_command(); }) state.estimator_command = estimator.linearization_command();
    if constexpr (requires { instrument.images_taken(); }) state.images_taken = instrument.images_taken();
    options.checkpoint(state);
}

/// `LoopOptions::model_iterations`: from the first correction `c` of `estimate` at `command`, further corrections
/// of the field the model predicts, each with the controller re-linearised where the last one left the command,
/// kept while the predicted dark hole's intensity falls.
template <class K, class R, class Correct>
Correction iterate_on_model(K& controller, LoopCheckpoint& state, const LoopOptions<R>& options, const FieldEstimate& estimate,
                            const Vector& command, Correction c, Correct& correction) {
    const ComplexVector at_command = options.model_field(command);
    require_count(at_command.size(), estimate.field.size(), "LoopOptions model_field", "values (one per estimate value)");
    const auto predicted = [&](const Vector& a) {
        ComplexVector f = options.model_field(a);
        require(f.size() == at_command.size() && f.allFinite(), "LoopOptions model_field", "finite values, one per estimate value");
        return FieldEstimate{estimate.field + f - at_command, estimate.valid};
    };
    const auto intensity = [](const FieldEstimate& e) {
        double sum = 0;
        for (Eigen::Index p = 0; p < e.field.size(); ++p)
            if (e.valid(p)) sum += std::norm(e.field(p));
        return sum;
    };
    FieldEstimate now = predicted(c.command);
    double now_intensity = intensity(now);
    for (int k = 2; k <= options.model_iterations; ++k) {
        detail::relinearize_controller(controller, options, c.command);
        state.jacobian_command = c.command;
        Correction next = correction(now, c.command);
        FieldEstimate then = predicted(next.command);
        const double then_intensity = intensity(then);
        if (!(then_intensity < now_intensity)) break;
        c = std::move(next), now = std::move(then), now_intensity = then_intensity;
    }
    return c;
}

/// The loop from the state after iteration `state.iteration()` to `options.iterations`.
template <class I, class E, class K, class Observer>
std::vector<IterationRecord> continue_loop(I& instrument, E& estimator, K& controller, LoopCheckpoint state,
                                           const LoopOptions<typename K::regularization_type>& options, Observer& observer) {
    using clock = std::chrono::steady_clock;
    const auto seconds_since = [](clock::time_point t) { return std::chrono::duration<double>(clock::now() - t).count(); };
    const Region& dark_hole = estimator.dark_hole();
    constexpr bool through_model = requires { controller.correct_through(FieldEstimate{}, state.command, options.model_field, 1); };
    if constexpr (!through_model)
        require(options.model_steps == 1, "LoopOptions model_steps", "1 for a controller without correct_through", options.model_steps);
    for (int it = state.iteration() + 1; it <= options.iterations; ++it) {
        IterationRecord r;
        r.iteration = it;
        Vector& command = state.command;
        const auto start = clock::now();
        if (options.relinearize_every > 0 && it > 1 && (it - 1) % options.relinearize_every == 0) {
            // a calibration that ended the last iteration has linearised both around this command already (the
            // model iterations re-linearise the controller only)
            bool estimator_there = true;
            if constexpr (requires { estimator.linearization_command(); }) estimator_there = estimator.linearization_command() == command;
            if (!(state.jacobian_command && *state.jacobian_command == command && estimator_there)) {
                relinearize_controller(controller, options, command);
                if constexpr (requires { estimator.relinearize(command); }) estimator.relinearize(command);
                state.jacobian_command = command;
            }
            r.relinearized = true;
        }
        if (options.regularization)
            if (auto reg = options.regularization(it)) controller.set_regularization(std::move(*reg));
        if constexpr (requires { estimator.follow_intensity(0.0); }) estimator.follow_intensity(state.records.back().mean_normalized_intensity);
        if constexpr (requires { estimator.probe_scale(); }) r.probe_scale = estimator.probe_scale();
        r.seconds_linearization = seconds_since(start);

        const auto t_estimate = clock::now();
        r.estimate = estimator.estimate(instrument, command);
        r.seconds_estimation = seconds_since(t_estimate);
        if (r.estimate.commands.size() == r.estimate.images.size()) {
            const bool sub_bands = r.estimate.sub_band_images.size() == r.estimate.images.size();
            for (std::size_t i = 0; i < r.estimate.images.size(); ++i)
                keep_exposure(state, options, r.estimate.commands[i], r.estimate.images[i],
                              sub_bands ? std::move(r.estimate.sub_band_images[i]) : std::vector<Image>{});
        }
        r.estimate.sub_band_images.clear();

        const auto t_control = clock::now();
        const auto correction = [&](const FieldEstimate& estimate, const Vector& at) {
            if constexpr (through_model)
                if (options.model_steps > 1) return controller.correct_through(estimate, at, options.model_field, options.model_steps);
            return controller.correct(estimate, at);
        };
        Correction c = correction(r.estimate, command);
        if (options.model_iterations > 1) c = iterate_on_model(controller, state, options, r.estimate, command, std::move(c), correction);
        r.seconds_control = seconds_since(t_control);
        command = std::move(c.command);
        r.clipped_actuators = c.clipped;
        r.step_scale = c.step_scale;
        r.valid_pixels = r.estimate.valid_count();
        r.bad_pixels = r.estimate.bad_pixels;
        // over a band the estimate holds the dark hole once per sub-band
        r.valid_fraction = static_cast<double>(r.valid_pixels) /
                           static_cast<double>(r.estimate.valid.size() > 0 ? r.estimate.valid.size() : dark_hole.count());

        r.command = command;
        r.image = instrument.image(command);
        keep_instrument_image(state, options, instrument, command, r.image);
        r.mean_normalized_intensity = mean_normalized_intensity(r.image, dark_hole);
        const bool guarded = options.max_rising_iterations > 0 || options.max_rise_factor > 0;
        const bool jumped = options.max_rise_factor > 0 && !(r.mean_normalized_intensity <= options.max_rise_factor * state.best_mean);
        if (r.mean_normalized_intensity < state.best_mean) {
            state.best_mean = r.mean_normalized_intensity;
            state.best_command = command;
            state.rising = 0;
        } else if (jumped || (options.max_rising_iterations > 0 && ++state.rising >= options.max_rising_iterations) ||
                   (guarded && it == options.iterations)) {  // a guarded loop never ends above its best
            command = state.best_command;
            if constexpr (requires { controller.set_gain(controller.options().gain); })
                controller.set_gain(controller.options().gain * options.gain_backoff);
            r.reverted = true;
            r.command = command;
            r.image = instrument.image(command);
            keep_instrument_image(state, options, instrument, command, r.image);
            r.mean_normalized_intensity = mean_normalized_intensity(r.image, dark_hole);
            state.rising = 0;
        }
        if (calibrates_after(options, it)) {
            const auto t_calibration = clock::now();
            const CalibrationReport report = options.calibrate(state.exposures);
            if constexpr (requires { estimator.set_model_aberrations(report.aberrations); }) estimator.set_model_aberrations(report.aberrations);
            if constexpr (requires { estimator.relinearize(command); }) estimator.relinearize(command);
            if (options.calibration_relinearizes_controller || state.jacobian_command) {
                relinearize_controller(controller, options, command);
                state.jacobian_command = command;
            }
            state.calibration = report.coefficients;
            r.calibrated = true;
            r.calibration_cost = report.final_cost;
            r.calibration_iterations = report.iterations;
            r.seconds_calibration = seconds_since(t_calibration);
        }
        r.seconds = seconds_since(start);
        state.records.push_back(std::move(r));
        save_checkpoint(state, options, instrument, estimator, controller);
        observer(state.records.back());
    }
    return std::move(state.records);
}

}  // namespace detail

/// Runs the dark-hole loop from `command` and returns the records of iterations 0 … options.iterations; the
/// observer sees each record as soon as it is complete (after the checkpoint, if one is written).
template <class I, class E, Controller K, class Observer = NullObserver>
    requires Instrument<I> && EstimatorFor<E, I> && std::invocable<Observer&, const IterationRecord&>
std::vector<IterationRecord> run_dark_hole_loop(I& instrument, E& estimator, K& controller, Vector command,
                                                const LoopOptions<typename K::regularization_type>& options,
                                                Observer&& observer = {}) {
    detail::require_loop_options(options, JacobianController<K>);
    detail::require(command.allFinite(), "run_dark_hole_loop command", "finite heights");
    const auto t0 = std::chrono::steady_clock::now();
    LoopCheckpoint state;
    IterationRecord initial;
    if constexpr (requires { estimator.probe_scale(); }) initial.probe_scale = estimator.probe_scale();
    initial.command = command;
    initial.image = instrument.image(command);
    initial.mean_normalized_intensity = mean_normalized_intensity(initial.image, estimator.dark_hole());
    initial.valid_pixels = estimator.dark_hole().count();
    initial.valid_fraction = 1.0;
    initial.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    state.best_mean = initial.mean_normalized_intensity;
    state.best_command = command;
    detail::keep_instrument_image(state, options, instrument, command, initial.image);
    state.command = std::move(command);
    state.records.push_back(std::move(initial));
    detail::save_checkpoint(state, options, instrument, estimator, controller);
    observer(state.records.back());
    return detail::continue_loop(instrument, estimator, controller, std::move(state), options, observer);
}

/// Continues a loop from a checkpoint: restores the instrument's image count, the estimator's linearisation,
/// the controller's Jacobian (through `options.jacobian`), gain and regularisation, shows the observer the
/// checkpoint's records, and runs the remaining iterations. With the same configuration and seeds the records
/// and the final command equal those of a run that never stopped.
template <class I, class E, Controller K, class Observer = NullObserver>
    requires Instrument<I> && EstimatorFor<E, I> && std::invocable<Observer&, const IterationRecord&>
std::vector<IterationRecord> resume_dark_hole_loop(I& instrument, E& estimator, K& controller, LoopCheckpoint state,
                                                   const LoopOptions<typename K::regularization_type>& options,
                                                   Observer&& observer = {}) {
    detail::require_loop_options(options, JacobianController<K>);
    detail::require(!state.records.empty(), "LoopCheckpoint records", "at least the record of iteration 0");
    for (std::size_t i = 0; i < state.records.size(); ++i)
        detail::require(state.records[i].iteration == static_cast<int>(i), "LoopCheckpoint records",
                        "iterations 0, 1, 2, ... in order", "iteration ", state.records[i].iteration, " at position ", i);
    detail::require(state.iteration() <= options.iterations, "LoopCheckpoint records",
                    "no more iterations than LoopOptions iterations (" + std::to_string(options.iterations) + ")", state.iteration());
    const Eigen::Index n = state.records.front().command.size();
    detail::require(state.command.size() == n && state.best_command.size() == n && state.command.allFinite() &&
                        state.best_command.allFinite(),
                    "LoopCheckpoint command", "finite commands of " + std::to_string(n) + " heights");
    if (state.calibration) {  // before the Jacobian, which comes from the calibrated model
        detail::require(static_cast<bool>(options.restore_calibration), "LoopOptions restore_calibration",
                        "a hook that restores the checkpoint's calibration");
        Aberrations aberrations = options.restore_calibration(*state.calibration);
        if constexpr (requires { estimator.set_model_aberrations(aberrations); }) estimator.set_model_aberrations(std::move(aberrations));
    }
    if (state.jacobian_command && JacobianController<K>) {
        detail::require(static_cast<bool>(options.jacobian), "LoopOptions jacobian",
                        "a Jacobian function to rebuild the checkpoint's re-linearised Jacobian");
        detail::relinearize_controller(controller, options, *state.jacobian_command);
    }
    if constexpr (requires { estimator.relinearize(state.command); })
        if (state.estimator_command && *state.estimator_command != estimator.linearization_command())
            estimator.relinearize(*state.estimator_command);
    if constexpr (requires { controller.set_gain(state.gain); })
        if (state.gain > 0) controller.set_gain(state.gain);
    if constexpr (requires { instrument.resume_after(state.images_taken); })
        if (state.images_taken >= 0) instrument.resume_after(state.images_taken);
    if (options.resent_command) options.resent_command(instrument.image(state.command));
    if (options.regularization) {
        std::optional<typename K::regularization_type> current;
        for (int it = 1; it <= state.iteration(); ++it)
            if (auto reg = options.regularization(it)) current = std::move(reg);
        if (current) controller.set_regularization(std::move(*current));
    }
    for (const auto& r : state.records) observer(r);
    return detail::continue_loop(instrument, estimator, controller, std::move(state), options, observer);
}

}  // namespace darkhole
