#pragma once
// Room `experiment`: an `ExperimentSpec` built and run. Building turns the spec into the typed objects (the model,
// the truth, the instrument, the estimator, the controller, the calibration and the model hooks) for the coronagraph
// policy its fpm names; running owns the loop, the recorder, the checkpoint, the Jacobian cache and the standard
// outputs (outputs.hpp). Every front-end calls the functions at the end of this file: `run_experiment`,
// `write_experiment_jacobian`, `write_experiment_probes`, `centre_experiment` and `simulate_bench`.
//
// The templates behind them are instantiated for the shipped policies in src/experiment/ (one file per policy); a
// front-end that defines DARKHOLE_EXPERIMENT_COMPILED (target darkhole::experiment_compiled) compiles none of them.
// Without the macro the header is self-contained, as the rest of the library.

#include <nlohmann/json.hpp>
#include <sys/resource.h>

#include <array>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <functional>
#include <limits>
#include <memory>
#include <optional>
#include <random>
#include <sstream>
#include <string>
#include <string_view>
#include <thread>
#include <type_traits>
#include <variant>
#include <vector>

#include "darkhole/experiment/outputs.hpp"
#include "darkhole/experiment/spec.hpp"
#include "darkhole/instrument/function_instrument.hpp"
#include "darkhole/io/io.hpp"

namespace darkhole {

/// A misbehaviour `simulate_bench` plays on request, once, to show what the loop does with it: an image of the
/// wrong size; NaN pixels in the dark hole; saturated pixels there; the last image again (made for the command
/// before); an image numbered as the command before; an image after the loop's timeout.
enum class BenchFault { none, wrong_size, nan_pixels, saturated, stale, old_sequence, late };
/// Their names on the command line, in the enum's order.
inline constexpr std::array<std::string_view, 7> bench_fault_names{"none", "wrong_size", "nan_pixels", "saturated", "stale", "old_sequence", "late"};

/// How a run is carried out, besides what the spec says: where its files go, whether it resumes, the Jacobian
/// cache, and where progress is reported.
struct RunOptions {
    /// The output folder (created if need be).
    std::filesystem::path out = "out/experiment";
    /// Continue from the output folder's checkpoint.fits (of the same configuration); without one, start afresh.
    bool resume = false;
    /// Write checkpoint.fits after every iteration.
    bool checkpoint = true;
    /// The Jacobian cache's folder (none: neither read nor write a cache).
    std::optional<std::filesystem::path> cache_dir = {};
    /// Also write one JSON object per iteration to this file.
    std::optional<std::filesystem::path> log_json = {};
    /// Progress lines (none: silent).
    std::function<void(const std::string& line)> report = {};
    /// Progress of a long computation (the Jacobian): what, done of total, seconds so far.
    std::function<void(const char* what, Eigen::Index done, Eigen::Index total, double seconds)> progress = {};
    /// `simulate_bench` only: the folder it reads commands from.
    std::filesystem::path outbox = {};
    /// `simulate_bench` only: the folder it writes images to.
    std::filesystem::path inbox = {};
    /// `simulate_bench` only: how long it waits for each command, seconds.
    double bench_timeout_s = 600.0;
    /// `simulate_bench` only: where it first writes the calibration frames of a bench in counts (none: no frames).
    std::optional<std::filesystem::path> frames = {};
    /// `simulate_bench` only: a misbehaviour it plays once, at image `fault_at` (none: a bench that behaves).
    BenchFault fault = BenchFault::none;
    /// `simulate_bench` only: the image (counted from 1) the fault is played at.
    long fault_at = 1;
};

/// What a run produced: summary.json's content and the loop's records.
struct ExperimentResult {
    /// summary.json's content.
    nlohmann::json summary;
    /// The loop's records, iteration 0 first.
    std::vector<IterationRecord> records;
};

namespace detail::experiment {

using clock_type = std::chrono::steady_clock;
inline double seconds_since(clock_type::time_point t) { return std::chrono::duration<double>(clock_type::now() - t).count(); }

/// Peak resident memory of this process so far, MiB (Linux reports ru_maxrss in KiB).
inline double peak_memory_mib() {
    rusage usage{};
    ::getrusage(RUSAGE_SELF, &usage);
    return static_cast<double>(usage.ru_maxrss) / 1024.0;
}

/// "file: key", as a configuration's errors name a key.
inline std::string where(const ExperimentSpec& x, const std::string& key) { return x.config_file.string() + ": " + key; }

/// One run's progress lines and bar (through `RunOptions`), and the records it produced.
class Session {
public:
    explicit Session(const RunOptions& o) : o_(o) {}
    template <class... A>
    void line(const char* format, A... a) const {
        if (!o_.report) return;
        const int n = std::snprintf(nullptr, 0, format, a...);
        std::string text(static_cast<std::size_t>(std::max(n, 0)), '\0');
        std::snprintf(text.data(), text.size() + 1, format, a...);
        o_.report(text);
    }
    void bar(const char* what, Eigen::Index done, Eigen::Index total, clock_type::time_point start) const {
        if (o_.progress) o_.progress(what, done, total, seconds_since(start));
    }
    std::vector<IterationRecord> records;

private:
    const RunOptions& o_;
};

using json = nlohmann::json;
namespace fs = std::filesystem;

/// The model's Jacobian around the flat DM: from the cache if a file with its key is there, else computed
/// (with a progress bar) and stored.
template <class C>
Jacobian obtain_jacobian(const ExperimentSpec& x, const OpticalModel<C>& model, const RunOptions& o, Session& report,
                         double& seconds, bool& reused) {
    const fs::path cached = o.cache_dir.value_or(fs::path()) / ("jacobian-" + x.jacobian_key() + ".fits");
    const Band band = x.band();
    const std::vector<double> weights = sub_band_weights(band);
    // over a band the sub-bands' Jacobians are stacked (see band_jacobian): the dark hole's rows once per sub-band
    Jacobian j = detail::empty_jacobian(model, x.dark_hole, model.flat_command());
    if (weights.size() > 1) {
        const std::vector<Eigen::Index> pixels = j.pixels;
        for (std::size_t b = 1; b < weights.size(); ++b) j.pixels.insert(j.pixels.end(), pixels.begin(), pixels.end());
        j.matrix.resize(static_cast<Eigen::Index>(j.pixels.size()), j.matrix.cols());
    }
    std::error_code ec;
    const auto t0 = clock_type::now();
    if (o.cache_dir && fs::is_regular_file(cached, ec)) {
        const FitsData data = read_fits(cached);
        if (data.planes.size() == 2 && data.planes[0].rows() == j.matrix.rows() && data.planes[0].cols() == j.matrix.cols() &&
            data.text("JACKEY") == x.jacobian_key()) {
            j.matrix.real() = data.planes[0].matrix();
            j.matrix.imag() = data.planes[1].matrix();
            seconds = seconds_since(t0);
            reused = true;
            report.line("Jacobian: reused the cached %ld x %ld Jacobian %s (same model, key %s)", static_cast<long>(j.matrix.rows()),
                        static_cast<long>(j.matrix.cols()), cached.c_str(), x.jacobian_key().c_str());
            return j;
        }
        report.line("Jacobian: cached file %s does not match this model; recomputing", cached.c_str());
    }
    if (x.broadband() && !x.sub_band_registrations.empty())  // each sub-band's model resampled on the placed detector
        j = band_jacobian(PolychromaticModel<C>(model, band), x.sub_band_registrations, model.flat_command(), weights);
    else if (x.broadband())
        j = band_jacobian(PolychromaticModel<C>(model, band), x.dark_hole, model.flat_command(), weights);
    else if (x.registration)  // over the model pixels the detector's dark hole reads, resampled onto it
        j = jacobian(model, *x.registration, model.flat_command(),
                     [&](Eigen::Index done, Eigen::Index total) { report.bar("Jacobian", done, total, t0); });
    else
        j = jacobian(model, x.dark_hole, model.flat_command(),
                     [&](Eigen::Index done, Eigen::Index total) { report.bar("Jacobian", done, total, t0); });
    seconds = seconds_since(t0);
    reused = false;
    report.line("Jacobian: %ld dark-hole pixels%s x %ld actuators computed in %.2f s", static_cast<long>(j.matrix.rows()),
                x.broadband() ? (" (" + std::to_string(weights.size()) + " sub-bands)").c_str() : "", static_cast<long>(j.matrix.cols()), seconds);
    if (o.cache_dir) {
        fs::create_directories(cached.parent_path(), ec);
        try {
            write_jacobian(cached, j, x);
            report.line("Jacobian: cached as %s", cached.c_str());
        } catch (const FileError& e) {
            report.line("Jacobian: not cached (%s)", e.what());
        }
    }
    return j;
}


/// The loop, its pictures and its summary; `truth` is the simulation's bench (an `OpticalModel`, or a
/// `PolychromaticModel` over a band; null for a bench behind files, judged by the images it returns), `relinearize`
/// the controller's Jacobian at a DM command and `field` its model's dark-hole field there (for `[control] model_steps` and
/// `model_iterations`).
template <class C, class Estimator, class K, class Truth, class I>
json run_loop(const ExperimentSpec& x, const RunOptions& o, Session& report, const OpticalModel<C>& model, const Truth* truth,
              I& instrument, Estimator& estimator, K& controller, ModelCalibration<C>* calibration, const fs::path& out,
              std::function<Jacobian(const Vector&)> relinearize, std::function<ComplexVector(const Vector&)> field) {
    using R = typename K::regularization_type;
    constexpr bool over_band = std::is_same_v<Truth, PolychromaticModel<C>>;
    LoopOptions<R> options{.iterations = x.control.iterations, .relinearize_every = x.control.relinearize_every,
                           .max_rising_iterations = x.control.max_rising, .max_rise_factor = x.control.max_rise_factor};
    const fs::path checkpoint_file = out / "checkpoint.fits";
    if (!!o.checkpoint)
        options.checkpoint = [&](const LoopCheckpoint& state) {
            write_checkpoint(checkpoint_file, state, {{"CFGHASH", x.config_hash, "FNV-1a of the configuration"}});
        };
    std::optional<LoopCheckpoint> resume_from;
    if (o.resume) {
        std::error_code ec;
        if (fs::is_regular_file(checkpoint_file, ec)) {
            CheckpointFile file = read_checkpoint(checkpoint_file);
            const auto hash = file.keywords.find("CFGHASH");
            if (hash == file.keywords.end() || hash->second != x.config_hash)
                detail::fail(checkpoint_file.string(), "a checkpoint of this configuration (CFGHASH " + x.config_hash + ")",
                             hash == file.keywords.end() ? std::string("none") : hash->second);
            report.line("resuming from %s after iteration %d", checkpoint_file.c_str(), file.state.iteration());
            resume_from = std::move(file.state);
            if (!truth) {  // a bench: its DM may hold whatever the stopped run sent last
                const double then = resume_from->records.back().mean_normalized_intensity;
                const int at = resume_from->iteration();
                options.resent_command = [&report, &x, then, at](const Image& image) {
                    report.line("resumed: the checkpoint's command sent to the bench again; mean normalised intensity %.3e now, %.3e at "
                                "iteration %d", mean_normalized_intensity(image, x.dark_hole), then, at);
                };
            }
        } else {
            report.line("no checkpoint in %s: starting from the beginning", out.c_str());
        }
    }
    options.jacobian = std::move(relinearize);
    options.model_steps = x.control.model_steps;
    options.model_iterations = x.control.model_iterations;
    options.model_field = std::move(field);
    if (calibration) {
        calibrate_with(options, *calibration);
        options.calibrate_after = x.control.calibration.after;
        options.calibrate_every = x.control.calibration.every;
        options.calibration_exposures = x.control.calibration.exposures;
        options.calibration_relinearizes_controller = x.control.calibration.relinearize_controller;
    }
    if constexpr (std::is_same_v<R, Tikhonov>)
        if (x.control.relax_and_bump) options.regularization = RelaxAndBump{.alpha0 = std::get<Tikhonov>(x.control.regularization).alpha};

    std::unique_ptr<detail::AtomicFile> log;
    std::ofstream log_stream;
    if (o.log_json) {
        log = std::make_unique<detail::AtomicFile>(*o.log_json);
        log_stream.open(log->temporary());
    }
    json iterations = json::array();
    std::vector<Image> images, estimated, last_sub_bands;
    std::vector<std::vector<Image>> surfaces_nm;  // per DM, per iteration
    std::vector<ContrastCurve> curves;
    Vector previous = model.flat_command();
    double previous_mean = 0;
    const Band band = x.band();
    const std::vector<double> weights = sub_band_weights(band);
    const auto observer = [&](const IterationRecord& r) {
        Image true_image = r.image;  // a bench's own image, or below the simulation's noiseless one
        json sub_band_means = json::array();
        if constexpr (over_band) {
            if (truth) {
                last_sub_bands = truth->sub_band_intensities(r.command);
                true_image = weighted_by_sub_band(truth->band(), last_sub_bands);
            } else {  // a bench's sub-band cameras' images of this command (none from one camera)
                last_sub_bands = detail::last_sub_band_images(instrument);
            }
            for (const Image& sub : last_sub_bands) sub_band_means.push_back(mean_normalized_intensity(sub, x.dark_hole));
        } else if (truth) {
            true_image = truth->normalized_intensity(r.command);
        }
        const double mean = mean_normalized_intensity(true_image, x.dark_hole);
        json it = {{"iteration", r.iteration}, {"mean_normalized_intensity", mean},
                   {"measured_mean_normalized_intensity", r.mean_normalized_intensity}, {"valid_pixel_fraction", r.valid_fraction},
                   {"clipped_actuators", r.clipped_actuators}, {"step_scale", r.step_scale}, {"bad_pixels", r.bad_pixels},
                   {"relinearized", r.relinearized}, {"reverted", r.reverted}, {"calibrated", r.calibrated},
                   {"seconds_calibration", r.seconds_calibration}, {"probe_scale", r.probe_scale}, {"seconds", r.seconds}};
        if (r.calibrated) it.update({{"calibration_cost", r.calibration_cost}, {"calibration_iterations", r.calibration_iterations}});
        if constexpr (requires { controller.last_solve(); })
            if (r.iteration > 0) {
                const AdjointSolve& solve = controller.last_solve();
                it["adjoint"] = {{"largest_singular_value", solve.largest_singular_value}, {"lanczos_steps", solve.lanczos_steps},
                                 {"iterations", solve.iterations}, {"bounded_evaluations", solve.bounded_evaluations},
                                 {"products", solve.products}, {"relative_residual", solve.relative_residual}};
            }
        if constexpr (over_band) it["sub_band_mean_normalized_intensity"] = sub_band_means;
        char calibration_text[64] = "";
        if (r.calibrated) std::snprintf(calibration_text, sizeof calibration_text, "  [model calibrated: %.1f s]", r.seconds_calibration);
        char error_text[64] = "";
        if (r.iteration > 0 && !truth) {
            report.line("iteration %2d  mean normalised intensity %.3e  (%+5.0f %% from the last, measured)  valid %5.1f %%  %.2f s%s%s", r.iteration,
                        mean, 100 * (mean / previous_mean - 1), 100 * r.valid_fraction, r.seconds,
                        r.reverted ? "  [rose: back to the best command, gain lowered]" : "", calibration_text);
        } else if (r.iteration > 0) {
            // each sub-band's estimate (unweighted) against its true field at its centre; one sub-band in one wavelength
            json errors = json::array();
            double worst = 0;
            for (std::size_t b = 0; b < weights.size(); ++b) {
                const FieldEstimate sub = sub_band_estimate(r.estimate, b, weights);
                Field true_field;
                if constexpr (over_band) true_field = truth->sub_band_model(b).detector_field(previous);
                else true_field = truth->detector_field(previous);
                const EstimationError error = estimation_error(sub, true_field, x.dark_hole);
                if (b == 0) it["estimation_relative_error_after_global_gain"] = error.relative_after_global_gain;
                errors.push_back(error.relative);
                worst = std::max(worst, error.relative);
                const auto [re, im] = on_detector(sub, x.dark_hole);
                estimated.push_back(re);
                estimated.push_back(im);
            }
            it["estimation_relative_error"] = worst;
            if constexpr (over_band) it["sub_band_estimation_relative_error"] = errors;
            std::snprintf(error_text, sizeof error_text, "  estimate error %5.1f %%%s", 100 * worst, over_band ? " (worst sub-band)" : "");
            report.line("iteration %2d  mean normalised intensity %.3e  (%+5.0f %% from the last)  valid %5.1f %%%s  %.2f s%s%s", r.iteration,
                        mean, 100 * (mean / previous_mean - 1), 100 * r.valid_fraction, error_text, r.seconds,
                        r.reverted ? "  [rose: back to the best command, gain lowered]" : "", calibration_text);
        } else {
            report.line("iteration  0  mean normalised intensity %.3e  (before correction)%s", mean, calibration_text);
        }
        if (log) log_stream << it.dump() << '\n' << std::flush;
        previous = r.command;
        previous_mean = mean;
        images.push_back(true_image);
        surfaces_nm.resize(model.dm_count());
        for (std::size_t d = 0; d < model.dm_count(); ++d) surfaces_nm[d].push_back(model.dm(d).surface(model.dm_command(r.command, d)) * 1e9);
        curves.push_back(contrast_curve(true_image, x.dark_hole));
        iterations.push_back(std::move(it));
    };
    report.records = resume_from ? resume_dark_hole_loop(instrument, estimator, controller, std::move(*resume_from), options, observer)
                                 : run_dark_hole_loop(instrument, estimator, controller, model.flat_command(), options, observer);
    const auto& records = report.records;
    if (log) {
        log_stream.close();
        log->commit();
    }

    const FitsHeader focal = focal_header(x);
    write_fits(out / "initial_image.fits", images.front(), focal);
    write_fits(out / "final_image.fits", images.back(), focal);
    write_fits(out / "images.fits", images, with(focal, {{"CUBEAXIS", std::string("iteration (0 = before correction)"), ""}}));
    const ImagePlot initial_plot = focal_plot(x, "Before correction");
    const ImagePlot final_plot = focal_plot(x, "After " + std::to_string(records.size() - 1) + " iterations of PW+EFC");
    plot_image(out / "initial_image.png", images.front(), initial_plot);
    plot_image(out / "final_image.png", images.back(), final_plot);
    const FitsHeader dm_header = {{"BUNIT", std::string("nm"), "DM surface height"}, {"WAVELEN", x.wavelength_m, "wavelength [m]"},
                                  {"PIXSCLD", x.pupil_grid.pixel_size(), "pupil sampling [D per pixel]"},
                                  {"CFGHASH", x.config_hash, "FNV-1a of the configuration"}};
    for (std::size_t d = 0; d < surfaces_nm.size(); ++d) {
        // DM 1's files keep their one-DM names; DM 2's are dm2_surfaces.fits and dm2_surface.png
        const std::string tag = d == 0 ? "dm" : "dm" + std::to_string(d + 1);
        write_fits(out / (tag + "_surfaces.fits"), surfaces_nm[d],
                   with(dm_header, {{"CUBEAXIS", std::string("iteration (0 = flat)"), ""}, {"DMDIST", model.dm_distance_m(d), "distance from the pupil [m]"}}));
        const std::string title = surfaces_nm.size() == 1 ? "DM surface after correction"
                                                          : "DM " + std::to_string(d + 1) + " surface after correction (" +
                                                                std::to_string(std::lround(model.dm_distance_m(d) * 1e3)) + " mm from the pupil)";
        plot_image(out / (tag + "_surface.png"), surfaces_nm[d].back(),
                   {.title = title, .colorbar_label = "surface [nm]", .log_scale = false, .axes = PlotAxes::of(x.pupil_grid)});
    }
    if (!estimated.empty())
        write_fits(out / "estimated_fields.fits", estimated,
                   with(focal, {{"BUNIT", std::string("normalized field"), "sqrt of normalised intensity"},
                                {"CUBEAXIS", std::string(over_band ? "real, imaginary of each sub-band of iteration 1, then 2, ..."
                                                                   : "real, imaginary of iteration 1, then 2, ..."), "NaN: not estimated"}}));

    // Contrast curves: rows are the separation in λ/D, in mas, then the 1σ contrast of each iteration.
    const double mas = x.angular_scale().mas_per_lambda_d();
    const auto& separation = curves.front().separation_lambda_d;
    Image table(static_cast<Eigen::Index>(curves.size() + 2), static_cast<Eigen::Index>(separation.size()));
    std::ostringstream csv;
    csv << "iteration,separation_lambda_d,separation_mas,sigma,mean,pixels\n";
    for (std::size_t b = 0; b < separation.size(); ++b) {
        table(0, static_cast<Eigen::Index>(b)) = separation[b];
        table(1, static_cast<Eigen::Index>(b)) = separation[b] * mas;
    }
    for (std::size_t i = 0; i < curves.size(); ++i)
        for (std::size_t b = 0; b < separation.size(); ++b) {
            table(static_cast<Eigen::Index>(i + 2), static_cast<Eigen::Index>(b)) = curves[i].sigma[b];
            csv << i << ',' << separation[b] << ',' << separation[b] * mas << ',' << curves[i].sigma[b] << ',' << curves[i].mean[b]
                << ',' << curves[i].pixels[b] << '\n';
        }
    write_fits(out / "contrast_curves.fits", table,
               with(focal, {{"ROW0", std::string("separation [lambda/D]"), ""}, {"ROW1", std::string("separation [mas]"), ""},
                            {"ROWS", std::string("row 2 + n: 1-sigma contrast after iteration n"), "n = 0: before correction"}}));
    write_text_file(out / "contrast_curves.csv", csv.str());
    CurvePlot plot{.title = "1σ contrast in the dark hole", .x_label = "separation [λ/D]", .y_label = "1σ normalised intensity"};
    for (std::size_t i = 0; i < curves.size(); ++i)
        plot.curves.push_back({i == 0 ? "before correction" : "iteration " + std::to_string(i), separation, curves[i].sigma, i == 0});
    plot_curves(out / "contrast_curves.png", plot);
    plot_panels(out / "summary.png", "darkhole: " + x.description["configuration_file"].get<std::string>(),
                {ImagePanel{images.front(), initial_plot}, ImagePanel{images.back(), final_plot}, plot}, 2100, 640);

    json result;
    if constexpr (over_band)
        if (!last_sub_bands.empty()) {
            // the last iteration in each sub-band: a FITS cube, an image each, their contrast curves next to the band's
            write_fits(out / "final_image_subbands.fits", last_sub_bands, with(focal, {{"CUBEAXIS", std::string("sub-band, shortest first"), ""}}));
            CurvePlot per_sub_band{.title = "1σ contrast per sub-band after the last iteration", .x_label = "separation [λ/D at the centre wavelength]",
                                   .y_label = "1σ normalised intensity"};
            for (std::size_t b = 0; b < last_sub_bands.size(); ++b) {
                char label[64];
                std::snprintf(label, sizeof label, "sub-band %zu (%.0f nm)", b + 1, band.sub_bands()[b].center_m * 1e9);
                plot_image(out / ("final_image_subband_" + std::to_string(b + 1) + ".png"), last_sub_bands[b],
                           focal_plot(x, std::string("After correction, ") + label));
                const ContrastCurve curve = contrast_curve(last_sub_bands[b], x.dark_hole);
                per_sub_band.curves.push_back({label, curve.separation_lambda_d, curve.sigma, false});
            }
            per_sub_band.curves.push_back({"whole band", separation, curves.back().sigma, true});
            plot_curves(out / "contrast_curves_subbands.png", per_sub_band);
        }
    if (calibration) {
        const Aberrations& calibrated = calibration->model().aberrations();
        write_calibrated_maps(out, calibrated, x);
        result["calibration"] = {{"files", {"calibrated_phase_nm.fits", "calibrated_log_amplitude.fits"}},
                                 {"basis_functions", calibration->basis().size()}};
        if (truth) result["calibration"]["against_truth"] = calibration_against_truth(calibrated, x);
    }
    result["intensities_from"] = truth ? "the simulation's noiseless images" : "the images the bench returned";
    result["iterations"] = iterations;
    if constexpr (requires { controller.decompositions(); }) result["decompositions"] = controller.decompositions();
    else result["decompositions"] = 0;  // the adjoint controller decomposes nothing
    result["control_method"] = x.control.method;
    if constexpr (requires { instrument.images_taken(); }) result["images_taken"] = instrument.images_taken();  // if it counts them
    result["initial_mean_normalized_intensity"] = iterations.front()["mean_normalized_intensity"];
    result["final_mean_normalized_intensity"] = iterations.back()["mean_normalized_intensity"];
    return result;
}


/// Makes the output folder and records the configuration as run in it. When resuming, first removes the
/// temporary files a killed run left (atomic writes not yet renamed: `.NAME.tmp-PID-N`).
inline fs::path open_output(const RunOptions& o, const ExperimentSpec& x) {
    const fs::path out = o.out;
    fs::create_directories(out);
    if (o.resume)
        for (const auto& entry : fs::directory_iterator(out)) {
            const std::string name = entry.path().filename().string();
            if (name.starts_with('.') && name.find(".tmp-") != std::string::npos) fs::remove(entry.path());
        }
    write_text_file(out / "config.toml", "# " + x.config_file.string() + " as run (overrides applied)\n" + x.config_text + "\n");
    return out;
}

/// With [calibration] search_pupil_pixels below the model's (`coarse_binning` above 1), `calibration` searches first
/// on `model` with its pupil planes binned that much: `make(coarse model, basis on its grid, options)` builds the
/// coarse calibration as `calibration` was built, in single precision where [calibration] search_precision says so.
template <class C, class Make>
void search_coarsely(const ExperimentSpec& x, const OpticalModel<C>& model, ModelCalibration<C>& calibration, Make make) {
    const int factor = x.control.calibration.coarse_binning;
    if (factor <= 1) return;
    const ExperimentSpec coarse = x.binned_pupil(factor);
    OpticalModel<C> m = coarse.template model<C>().with_aberrations(binned(model.aberrations(), x.pupil_grid, factor));
    CalibrationOptions options = x.control.calibration.options;
    options.single_precision = x.control.calibration.coarse_single_precision;
    calibration.search_first_on(make(m, calibration.basis().on_grid(m.pupil_grid()), options));
}

/// Says when and on what the loop calibrates its model.
template <class C>
void report_calibration(Session& report, const ExperimentSpec& x, const ModelCalibration<C>& calibration) {
    const CalibrationSettings& c = x.control.calibration;
    const std::string coarse = c.coarse_binning > 1 ? "; searched at " + std::to_string(x.pupil_grid.pixels_across() / c.coarse_binning) +
                                                          " pupil pixels, then at most " + std::to_string(c.options.refine_iterations) + " iterations at " +
                                                          std::to_string(x.pupil_grid.pixels_across())
                                                    : std::string();
    report.line("model calibration: after iteration %d%s, on %ld functions per map (%s basis), from the latest %zu images%s%s", c.after,
                c.every > 0 ? (" then every " + std::to_string(c.every)).c_str() : "", static_cast<long>(calibration.basis().size()),
                c.basis.c_str(), c.exposures, calibration.camera_count() > 1 ? " of every sub-band camera" : "", coarse.c_str());
}

/// A placement as placement.json holds it: the star's pixel (column, row from the first pixel's centre), the
/// sampling, the rotation, each with its standard error from the spots' scatter.
inline json placement_json(const SpotMeasurement& m, const ExperimentSpec& x) {
    const FocalGrid& g = x.detector;
    json spots = json::array();
    for (const PixelPosition& p : m.spots) spots.push_back({p.x, p.y});
    json patterns = json::array();
    for (const CosinePattern& p : x.centring.patterns) patterns.push_back({{"cycles", p.cycles}, {"amplitude_nm", p.amplitude_m * 1e9}, {"angle_deg", p.angle_rad * 180 / pi}});
    return {{"star_px", {m.centre.x, m.centre.y}},
            {"star_px_uncertainty", {m.centre_uncertainty.x, m.centre_uncertainty.y}},
            {"star_offset_from_array_centre_px", {m.centre.x - 0.5 * (g.cols() - 1), m.centre.y - 0.5 * (g.rows() - 1)}},
            {"pixels_per_lambda_d", m.pixels_per_lambda_d},
            {"pixels_per_lambda_d_uncertainty", m.pixels_per_lambda_d_uncertainty},
            {"model_pixels_per_lambda_d", g.pixels_per_lambda_d()},
            {"rotation_deg", m.rotation_rad * 180 / pi},
            {"rotation_deg_uncertainty", m.rotation_uncertainty_rad * 180 / pi},
            {"detector_pixels", {g.rows(), g.cols()}},
            {"pixel_convention", "star_px is (column, row) from the centre of pixel (0, 0); rotation counter-clockwise, detector against DM"},
            {"uncertainties", "standard errors of the mean over the patterns, from their scatter"},
            {"patterns", patterns},
            {"spots_px", spots}};
}

/// The placement in a placement.json, checked against the configuration's detector.
inline DetectorPlacement read_placement(const fs::path& path, const ExperimentSpec& x) {
    std::ifstream in(path);
    if (!in) detail::fail<FileError>(path.string(), "a readable placement.json (darkhole centre writes one)");
    json j;
    try {
        j = json::parse(in);
    } catch (const json::exception& e) {
        detail::fail<FileError>(path.string(), "a JSON placement (darkhole centre writes one)", e.what());
    }
    const auto number = [&](const json& v, const std::string& key) {
        if (!v.is_number() || !std::isfinite(v.get<double>())) detail::fail<FileError>(path.string() + ": " + key, "a finite number");
        return v.get<double>();
    };
    for (const char* key : {"star_px", "pixels_per_lambda_d", "rotation_deg", "detector_pixels"})
        if (!j.contains(key)) detail::fail<FileError>(path.string(), std::string("a key \"") + key + "\" (darkhole centre writes one)");
    if (!j["star_px"].is_array() || j["star_px"].size() != 2) detail::fail<FileError>(path.string() + ": star_px", "[column, row]");
    const json& size = j["detector_pixels"];
    if (!size.is_array() || size.size() != 2 || number(size[0], "detector_pixels") != static_cast<double>(x.detector.rows()) ||
        number(size[1], "detector_pixels") != static_cast<double>(x.detector.cols()))
        detail::fail<FileError>(path.string() + ": detector_pixels", "the [detector] size of this configuration, [" +
                                std::to_string(x.detector.rows()) + ", " + std::to_string(x.detector.cols()) + "]", size.dump());
    const DetectorPlacement p{{number(j["star_px"][0], "star_px"), number(j["star_px"][1], "star_px")},
                              number(j["pixels_per_lambda_d"], "pixels_per_lambda_d"), number(j["rotation_deg"], "rotation_deg") * pi / 180};
    p.validate();
    return p;
}

/// Satellite spots of [centring]'s patterns on the probing DM, around the flat command, through `instrument`: the
/// star's pixel, the sampling and the rotation. The spot image and placement.json go into `out`. Over a band with a
/// camera per sub-band each camera's spots are measured at its sub-band's sampling, and the placement is their mean
/// at the centre wavelength (each sub-band's pixels per λ/D over its wavelength ratio); placement.json then says each
/// sub-band's, and how far the sampling departs from scaling with λ.
template <class C, class I>
json centre_on_spots(const ExperimentSpec& x, const OpticalModel<C>& model, I& instrument, const fs::path& out, Session& report,
                     DetectorPlacement& placement) {
    const DeformableMirror& dm = model.dm(x.probe_dm);
    Vector heights = Vector::Zero(dm.actuator_count());
    for (const CosinePattern& p : x.centring.patterns) heights += cosine_command(dm, p);
    const Vector pattern = model.command_for_dm(heights, x.probe_dm);
    detail::require(model.focal_grid() == x.detector, "centring", "a model imaging on the [detector] grid");
    // the model's own spots, which the measured ones are fitted with (noiseless, on the model's detector)
    const auto model_spots = [&](const OpticalModel<C>& m) {
        SimulatedInstrument own(m);
        return satellite_spot_image(own, m.flat_command(), pattern);
    };
    std::vector<Image> spots;  // one per camera
    std::vector<SpotMeasurement> measured;
    std::vector<double> ratios;  // each camera's wavelength over the centre's
    if (x.broadband()) {
        if constexpr (SubBandInstrument<I>) {
            const Vector flat = model.flat_command();
            const std::vector<Image> plus = instrument.images(flat + pattern), minus = instrument.images(flat - pattern), zero = instrument.images(flat);
            const Band band = x.band();
            detail::require_count(zero.size(), band.sub_bands().size(), "centring images", "images (one per sub-band camera)");
            for (std::size_t b = 0; b < zero.size(); ++b) {
                const double ratio = band.sub_bands()[b].center_m / x.wavelength_m;
                const OpticalModel<C> at = model.at_wavelength(band.sub_bands()[b].center_m);
                const Image own = model_spots(at);
                spots.push_back(0.5 * (plus[b] + minus[b]) - zero[b]);
                measured.push_back(measure_satellite_spots(spots.back(), at.focal_grid(), x.centring.patterns, &own));
                ratios.push_back(ratio);
            }
        } else {
            detail::fail<ConfigError>(where(x, "centring"), "an instrument with a camera per sub-band to centre over a band", "one camera");
        }
    } else {
        const Image own = model_spots(model);
        spots.push_back(satellite_spot_image(instrument, model.flat_command(), pattern));
        measured.push_back(measure_satellite_spots(spots.back(), x.detector, x.centring.patterns, &own));
        ratios.push_back(1.0);
    }
    // the mean over the cameras, each one's sampling taken to the centre wavelength; its standard error from theirs
    SpotMeasurement m = measured[measured.size() / 2];
    const auto count = static_cast<double>(measured.size());
    if (measured.size() > 1) {
        m.centre = {0, 0}, m.pixels_per_lambda_d = 0, m.rotation_rad = 0;
        double ux = 0, uy = 0, us = 0, ur = 0;
        for (std::size_t b = 0; b < measured.size(); ++b) {
            const SpotMeasurement& k = measured[b];
            m.centre.x += k.centre.x / count, m.centre.y += k.centre.y / count;
            m.pixels_per_lambda_d += k.pixels_per_lambda_d / ratios[b] / count, m.rotation_rad += k.rotation_rad / count;
            ux += std::pow(k.centre_uncertainty.x, 2), uy += std::pow(k.centre_uncertainty.y, 2);
            us += std::pow(k.pixels_per_lambda_d_uncertainty / ratios[b], 2), ur += std::pow(k.rotation_uncertainty_rad, 2);
        }
        m.centre_uncertainty = {std::sqrt(ux) / count, std::sqrt(uy) / count};
        m.pixels_per_lambda_d_uncertainty = std::sqrt(us) / count, m.rotation_uncertainty_rad = std::sqrt(ur) / count;
    }
    const FitsHeader header = with(focal_header(x), {{"COMMENT", std::string("(I(+c) + I(-c))/2 - I(0), c the patterns"), ""}});
    if (spots.size() > 1) write_fits(out / "satellite_spots.fits", spots, with(header, {{"COMMENT", std::string("one plane per sub-band camera, bluest first"), ""}}));
    else write_fits(out / "satellite_spots.fits", spots.front(), header);
    plot_image(out / "satellite_spots.png", spots.size() > 1 ? weighted_by_sub_band(x.band(), spots) : spots.front(),
               {.title = spots.size() > 1 ? "Satellite spots over the band: (I(+c) + I(-c))/2 - I(0)" : "Satellite spots: (I(+c) + I(-c))/2 - I(0)",
                .colorbar_label = "normalised intensity", .min = 1e-7, .max = 1e-3, .axes = PlotAxes::of(x.detector)});
    json j = placement_json(m, x);
    if (measured.size() > 1) {
        // the λ-scaling check: each sub-band's sampling over its wavelength ratio is the centre's, for a detector whose
        // pixels are fixed on the sky
        json sub_bands = json::array();
        double worst = 0;
        for (std::size_t b = 0; b < measured.size(); ++b) {
            const SpotMeasurement& k = measured[b];
            const double at_centre = k.pixels_per_lambda_d / ratios[b];
            worst = std::max(worst, std::abs(at_centre / m.pixels_per_lambda_d - 1));
            sub_bands.push_back({{"wavelength_nm", ratios[b] * x.wavelength_m * 1e9},
                                 {"star_px", {k.centre.x, k.centre.y}},
                                 {"star_px_uncertainty", {k.centre_uncertainty.x, k.centre_uncertainty.y}},
                                 {"pixels_per_lambda_d", k.pixels_per_lambda_d},
                                 {"pixels_per_lambda_d_uncertainty", k.pixels_per_lambda_d_uncertainty},
                                 {"pixels_per_lambda_d_at_centre_wavelength", at_centre},
                                 {"rotation_deg", k.rotation_rad * 180 / pi},
                                 {"rotation_deg_uncertainty", k.rotation_uncertainty_rad * 180 / pi}});
        }
        j["sub_bands"] = sub_bands;
        j["lambda_scaling_largest_departure"] = worst;
        j["combined"] = "star_px, pixels_per_lambda_d (at the centre wavelength) and rotation_deg: the sub-band cameras' means";
    }
    write_text_file(out / "placement.json", j.dump(2) + "\n");
    char cameras[160] = "";
    if (measured.size() > 1)
        std::snprintf(cameras, sizeof cameras, " (the mean of %zu sub-band cameras, each one's sampling within %.4f %% of scaling with λ)",
                      measured.size(), 100 * j["lambda_scaling_largest_departure"].get<double>());
    report.line("centring: star at (%+.3f ± %.3f, %+.3f ± %.3f) px from the array centre, %.4f ± %.4f px per λ/D (model %.4f), rotation "
                "%+.3f ± %.3f°%s; placement.json in %s", j["star_offset_from_array_centre_px"][0].get<double>(), m.centre_uncertainty.x,
                j["star_offset_from_array_centre_px"][1].get<double>(), m.centre_uncertainty.y, m.pixels_per_lambda_d,
                m.pixels_per_lambda_d_uncertainty, x.detector.pixels_per_lambda_d(), m.rotation_rad * 180 / pi,
                m.rotation_uncertainty_rad * 180 / pi, cameras, out.c_str());
    placement = m.placement();
    return j;
}

/// The placement the run registers on: [centring] placement_file (registered on in `prepare`), the output folder's
/// placement.json when resuming (the centring of the run that was stopped), or satellite spots now. Returns it as
/// placement.json holds it.
template <class C, class I>
json place_detector(ExperimentSpec& x, const OpticalModel<C>& model, I& instrument, const RunOptions& o, Session& report) {
    const fs::path kept = o.out / "placement.json";
    std::error_code ec;
    const bool resumed = !x.centring.placement_file && o.resume && fs::is_regular_file(kept, ec);
    if (resumed) x.place_detector(read_placement(kept, x), model);
    if (x.placement) {
        const fs::path from = x.centring.placement_file ? *x.centring.placement_file : kept;
        std::ifstream in(from);
        json j = json::parse(in);
        j["read_from"] = from.string();
        const DetectorPlacement& p = *x.placement;
        report.line("placement from %s: star at (%.3f, %.3f) px, %.4f px per λ/D, rotation %+.3f°", from.c_str(), p.star.x, p.star.y,
                    p.pixels_per_lambda_d, p.rotation_rad * 180 / pi);
        return j;
    }
    DetectorPlacement placement;
    json j = centre_on_spots(x, model, instrument, open_output(o, x), report, placement);
    x.place_detector(placement, model);
    return j;
}

/// The off-axis PSF's brightest detector pixel as a fraction of its peak, for the model's optics on a detector placed
/// by `p`: the placed detector's exact transform, on the 4 x 4 pixels around the star only.
template <class C>
double brightest_pixel_fraction(const OpticalModel<C>& model, const DetectorPlacement& p) {
    const DetectorPlacement patch{{p.star.x - (std::floor(p.star.x) - 1), p.star.y - (std::floor(p.star.y) - 1)}, p.pixels_per_lambda_d, p.rotation_rad};
    return on_placed_detector(model, patch, 4, 4).off_axis_psf().maxCoeff();
}

/// One maintenance run's series and its means over the images after `average_from`.
struct MaintenanceSeries {
    std::string method;
    double photons_per_second = 0;
    std::vector<double> images = {}, dark_hole = {}, science = {}, error = {};
    double mean_dark_hole = 0, mean_science = 0, mean_error = 0;
    long science_images = 0, estimation_images = 0;
    double seconds = 0;
};

/// [maintenance]: from the loop's last `command`, the drifting simulated bench held by EFC on an EKF (started from a
/// pair-wise estimate there), next to the open loop under the same drift, the perfect estimator and pair-wise
/// re-probing, at the flux asked and at those of `flux_scan`; writes maintenance.csv, maintenance.png (and
/// maintenance_flux.csv, maintenance_flux.png) and returns the summary's "maintenance". `truth` is an `OpticalModel`,
/// or a `PolychromaticModel` over a band (a camera per sub-band, a filter per sub-band, the sub-bands' Jacobians
/// stacked); `linearized` is the controller's model of the same kind, `pairwise` the loop's estimator.
template <class Truth, class Pairwise>
json maintain(const ExperimentSpec& x, const Truth& linearized, const Truth& truth, const Vector& command, Pairwise& pairwise,
              const fs::path& out, Session& report) {
    constexpr bool over_band = requires { truth.band(); };
    const MaintenanceSettings& m = x.maintenance;
    const auto t_jacobian = clock_type::now();
    const Jacobian jacobian = [&] {
        if constexpr (over_band) return band_relinearization(linearized, x.dark_hole, sub_band_weights(truth.band()))(command);
        else return relinearization(linearized, x.dark_hole)(command);
    }();
    report.line("maintenance: Jacobian at the loop's last command in %.1f s; %ld images of %.3g s, drift %.3g nm per actuator, %.3g nm of "
                "wavefront and %.3g of log-amplitude rms per sqrt(image)%s", seconds_since(t_jacobian), m.images, m.exposure_s,
                m.drift.actuator_m_per_sqrt_image * 1e9, m.drift.wavefront_m_per_sqrt_image * 1e9, m.drift.log_amplitude_per_sqrt_image,
                over_band ? ", a camera and a filter per sub-band" : "");
    const auto instrument_at = [&](const NoiseOptions& noise, DriftOptions drift) {
        if constexpr (over_band) return BroadbandInstrument(truth, BandCamera::per_sub_band, noise, drift);
        else return SimulatedInstrument(truth, noise, drift);
    };
    const auto run = [&](const std::string& method, double flux, auto& estimator, int every) {
        const auto start = clock_type::now();
        const NoiseOptions noise{.peak_photons_per_second = flux, .exposure_s = m.exposure_s, .read_noise_e = m.read_noise_e, .seed = m.seed};
        auto instrument = instrument_at(noise, m.drift);
        Efc<Tikhonov> controller(jacobian, Tikhonov{m.tikhonov}, {.gain = m.gain});
        MaintenanceSeries s{.method = method, .photons_per_second = flux};
        int averaged = 0, estimated = 0;
        const auto observe = [&](const MaintenanceRecord& r) {
            s.estimation_images += r.estimation_images;
            if (r.command.size() == 0) return;  // the step's images all went to its estimate
            ++s.science_images;
            const double dark = mean_normalized_intensity(instrument.true_image(r.command), x.dark_hole);
            s.images.push_back(static_cast<double>(r.images));
            s.dark_hole.push_back(dark);
            s.science.push_back(r.mean_normalized_intensity);
            s.error.push_back(r.estimate_relative_error);
            if (r.images > m.average_from) {
                s.mean_dark_hole += dark, s.mean_science += r.mean_normalized_intensity, ++averaged;
                if (std::isfinite(r.estimate_relative_error)) s.mean_error += r.estimate_relative_error, ++estimated;
            }
        };
        (void)run_maintenance(instrument, estimator, controller, command, {.images = m.images, .estimate_every = every}, observe);
        s.mean_dark_hole /= std::max(averaged, 1);
        s.mean_science /= std::max(averaged, 1);
        s.mean_error = estimated > 0 ? s.mean_error / estimated : std::numeric_limits<double>::quiet_NaN();
        s.seconds = seconds_since(start);
        report.line("maintenance %-10s at %.0e photons/s: mean dark hole %.3e over images %ld-%ld (science images %.3e), %ld of %ld images on "
                    "estimation, %.1f s", method.c_str(), flux, s.mean_dark_hole, m.average_from + 1, m.images, s.mean_science, s.estimation_images,
                    m.images, s.seconds);
        return s;
    };
    auto perfect = [&] {
        if constexpr (over_band) return BandPerfectEstimator(x.dark_hole, sub_band_weights(truth.band()));
        else return PerfectEstimator(x.dark_hole);
    }();
    const auto ekf_at = [&](double flux) {
        EkfOptions options = m.ekf;
        options.drift_m_per_sqrt_image = m.drift.actuator_m_per_sqrt_image;
        options.peak_photons = flux * m.exposure_s;
        options.read_noise_e = m.read_noise_e;
        auto ekf = [&] {
            if constexpr (over_band) return BandEkfEstimator(jacobian, truth.band(), x.dark_hole, options);
            else return EkfEstimator(jacobian, x.dark_hole, options);
        }();
        // the aberrations' drift, which the actuators' walk does not describe, as the filter's own process noise
        if (m.drift.aberrations_drift()) {
            const auto noise_of = [&](const auto& model) {
                return aberration_process_noise(model, x.dark_hole.on(model.focal_grid()), command, m.drift.wavefront_m_per_sqrt_image,
                                                m.drift.log_amplitude_per_sqrt_image, m.drift.power_law);
            };
            if constexpr (over_band)
                for (std::size_t b = 0; b < truth.sub_band_count(); ++b) ekf.add_process_noise(b, noise_of(linearized.sub_band_model(b)));
            else
                ekf.add_process_noise(noise_of(linearized));
        }
        // the loop's last pair-wise estimate, with the images' noise at this flux and no drift yet
        auto before = instrument_at({.peak_photons_per_second = flux, .exposure_s = m.exposure_s, .read_noise_e = m.read_noise_e, .seed = m.seed + 1000}, {});
        ekf.start(pairwise.estimate(before, command), command, m.start_relative_variance);
        return run("ekf", flux, ekf, 1);
    };
    std::vector<MaintenanceSeries> series;
    series.push_back(ekf_at(m.photons_per_second));
    if (m.references) {
        series.push_back(run("open_loop", m.photons_per_second, perfect, 0));
        series.push_back(run("perfect", m.photons_per_second, perfect, 1));
        series.push_back(run("pairwise", m.photons_per_second, pairwise, m.reprobe_every));
    }
    std::vector<MaintenanceSeries> scan;
    for (double flux : m.flux_scan) {
        scan.push_back(ekf_at(flux));
        scan.push_back(run("pairwise", flux, pairwise, m.reprobe_every));
        scan.push_back(run("perfect", flux, perfect, 1));
    }

    std::ostringstream csv;
    csv << "method,photons_per_second,images,dark_hole_mean_normalized_intensity,science_mean_normalized_intensity,estimate_relative_error\n";
    for (const auto* set : {&series, &scan})
        for (const MaintenanceSeries& s : *set)
            for (std::size_t i = 0; i < s.images.size(); ++i)
                csv << s.method << ',' << s.photons_per_second << ',' << s.images[i] << ',' << s.dark_hole[i] << ',' << s.science[i] << ','
                    << s.error[i] << '\n';
    write_text_file(out / "maintenance.csv", csv.str());
    char title[160];
    std::snprintf(title, sizeof title, "Maintenance: drift %.2g nm/√image, %.0e photons/s", m.drift.actuator_m_per_sqrt_image * 1e9,
                  m.photons_per_second);
    char x_label[64];
    std::snprintf(x_label, sizeof x_label, "images (%.3g s each)", m.exposure_s);
    CurvePlot plot{.title = title, .x_label = x_label, .y_label = "mean normalised intensity in the dark hole", .width_px = 1000};
    const auto label = [&m](const std::string& method) -> std::string {
        if (method == "ekf") return "EKF";
        if (method == "open_loop") return "open loop";
        if (method == "pairwise") return "pair-wise every " + std::to_string(m.reprobe_every);
        return method;
    };
    for (const MaintenanceSeries& s : series) {
        plot.curves.push_back({label(s.method), s.images, s.dark_hole, s.method == "open_loop"});
        if (s.method == "ekf") plot.curves.push_back({"EKF's images (dither in)", s.images, s.science, true});
    }
    plot_curves(out / "maintenance.png", plot);

    const auto summary = [](const MaintenanceSeries& s) {
        return json{{"method", s.method}, {"photons_per_second", s.photons_per_second}, {"mean_dark_hole", s.mean_dark_hole},
                    {"mean_science", s.mean_science}, {"mean_estimate_relative_error", std::isfinite(s.mean_error) ? json(s.mean_error) : json(nullptr)},
                    {"science_images", s.science_images}, {"estimation_images", s.estimation_images}, {"seconds", s.seconds}};
    };
    json result = x.description["maintenance"];
    result["files"] = {"maintenance.csv", "maintenance.png"};
    result["jacobian_at"] = "the loop's last command, of the controller's model";
    result["means_over_images"] = {m.average_from + 1, m.images};
    result["runs"] = json::array();
    for (const MaintenanceSeries& s : series) result["runs"].push_back(summary(s));
    if (!scan.empty()) {
        std::ostringstream flux_csv;
        flux_csv << "method,photons_per_second,mean_dark_hole,mean_science,estimation_images\n";
        CurvePlot levels{.title = "Maintained dark hole against the flux", .x_label = "photons per second in the PSF peak",
                         .y_label = "mean normalised intensity in the dark hole", .width_px = 1000};
        for (const std::string method : {"ekf", "pairwise", "perfect"}) {
            Curve c{label(method), {}, {}, method == "perfect"};
            for (const MaintenanceSeries& s : scan)
                if (s.method == method) {
                    c.x.push_back(std::log10(s.photons_per_second));
                    c.y.push_back(s.mean_dark_hole);
                    flux_csv << s.method << ',' << s.photons_per_second << ',' << s.mean_dark_hole << ',' << s.mean_science << ','
                             << s.estimation_images << '\n';
                }
            levels.curves.push_back(std::move(c));
        }
        Curve science{"EKF's images (dither in)", {}, {}, true};
        for (const MaintenanceSeries& s : scan)
            if (s.method == "ekf") science.x.push_back(std::log10(s.photons_per_second)), science.y.push_back(s.mean_science);
        levels.curves.push_back(std::move(science));
        levels.x_label = "log10 photons per second in the PSF peak";
        write_text_file(out / "maintenance_flux.csv", flux_csv.str());
        plot_curves(out / "maintenance_flux.png", levels);
        result["files"] = {"maintenance.csv", "maintenance.png", "maintenance_flux.csv", "maintenance_flux.png"};
        result["flux_scan"] = json::array();
        for (const MaintenanceSeries& s : scan) result["flux_scan"].push_back(summary(s));
    }
    return result;
}

/// Builds the instrument (in counts behind [calibration_frames]), centres on it if [centring] says so, then the
/// Jacobian, the controller and the estimator (which check their settings against the Jacobian, the model and the
/// folders), and only then opens the output folder (a centring opened it already) and runs the loop: on the
/// simulation in process, or on a bench behind the folders of [instrument] (told to stop once the loop is done).
template <class R, class C, class I>
json run_on(const ExperimentSpec& nominal, const RunOptions& o, Session& report, const OpticalModel<C>& model, I& bench,
            const std::type_identity_t<OpticalModel<C>>* bench_truth, double& jacobian_seconds, bool& reused) {
    // the loop on `instrument`, once the detector is placed (`x`, `centring`)
    const auto loop_on = [&](auto& instrument, const OpticalModel<C>* truth, ExperimentSpec& x, const json& centring) {
        // with [control] jacobian_model = "truth" the controller's Jacobian knows the simulation's aberrations (a diagnostic)
        const OpticalModel<C>& linear = truth && x.control.jacobian_model == "truth" ? *truth : model;
        EfcOptions efc = x.control.efc;
        if (!x.control.spatial_weights.empty()) efc.pixel_weights = radial_weights(x.dark_hole, x.control.spatial_weights);
        std::optional<ModelCalibration<C>> calibration;
        if (x.control.calibration.enabled) {
            const auto make = [&](const OpticalModel<C>& m, CalibrationBasis basis, const CalibrationOptions& options) {
                if (x.registration)  // every detector pixel the model's grid reaches
                    return ModelCalibration<C>(m, std::move(basis),
                                               Registration::of(m, *x.placement, Registration::coverable_region(m.focal_grid(), *x.placement, x.image_grid())),
                                               options);
                return ModelCalibration<C>(m, std::move(basis), options);
            };
            calibration.emplace(make(model, x.calibration_basis(model), x.control.calibration.options));
            search_coarsely(x, model, *calibration, make);
            report_calibration(report, x, *calibration);
        }
        ModelCalibration<C>* calibrating = calibration ? &*calibration : nullptr;
        // one plan for every re-linearisation, of the calibrated model when there is one
        const OpticalModel<C>& linearized = calibration ? calibration->model() : linear;
        auto relinearize = x.registration ? relinearization(linearized, *x.registration) : relinearization(linearized, x.dark_hole);
        auto field = x.registration ? model_field(linearized, *x.registration) : model_field(linearized, x.dark_hole);
        const auto with_controller = [&](auto& controller) -> json {
            if constexpr (FieldInstrument<std::decay_t<decltype(instrument)>>)
                if (x.control.estimator == "perfect") {
                    PerfectEstimator estimator(x.dark_hole);
                    return run_loop(x, o, report, model, truth, instrument, estimator, controller, calibrating, open_output(o, x), std::move(relinearize),
                                    std::move(field));
                }
            PairwiseEstimator estimator = x.registration ? PairwiseEstimator(model, *x.registration, x.probes, x.control.pairwise)
                                                         : PairwiseEstimator(model, x.dark_hole, x.probes, x.control.pairwise);
            controller.use_pixels(estimator.usable());
            report.line("pair-wise probing: %zu probes, %ld of %ld dark-hole pixels flagged as ill-conditioned", x.probes.size(),
                        static_cast<long>(estimator.flagged_count()), static_cast<long>(x.dark_hole.count()));
            const fs::path out = open_output(o, x);
            write_invertibility(out, estimator.inverse_smallest_singular_value(), x);
            json result = run_loop(x, o, report, model, truth, instrument, estimator, controller, calibrating, out, std::move(relinearize), std::move(field));
            result["flagged_pixels"] = estimator.flagged_count();
            if (x.maintenance.enabled) {
                if (!truth || x.registration)
                    detail::fail<ConfigError>(where(x, "[maintenance] enabled"), "a simulation on the model's own detector (no bench behind files, no centring)",
                                              "maintenance asked for here");
                result["maintenance"] = maintain(x, linearized, *truth, report.records.back().command, estimator, out, report);
            }
            if (!centring.is_null()) result["centring"] = centring;
            return result;
        };
        if constexpr (std::is_same_v<R, Tikhonov>)
            if (x.control.method == "adjoint") {
                // the model the Jacobian would be of (the calibrated one once calibrated), linearised at each command
                AdjointEfc<C> controller(x.registration ? ModelResponse<C>(linearized, *x.registration) : ModelResponse<C>(linearized, x.dark_hole),
                                         std::get<Tikhonov>(x.control.regularization), efc, x.control.adjoint);
                report.line("control: adjoint EFC, no Jacobian formed (%zu actuators, %ld rows)", controller.response().actuators().size(),
                            static_cast<long>(controller.response().rows()));
                return with_controller(controller);
            }
        Efc<R> controller(obtain_jacobian(x, linear, o, report, jacobian_seconds, reused), std::get<R>(x.control.regularization), efc);
        return with_controller(controller);
    };
    const auto go = [&](auto& instrument, const OpticalModel<C>* truth) {
        ExperimentSpec x = nominal;  // the dark hole and the registration follow the placement, when there is one
        json centring = nullptr;
        if (!x.frames) {
            if (x.centring.registers()) centring = place_detector(x, model, instrument, o, report);
            return loop_on(instrument, truth, x, centring);
        }
        // images in counts: calibrated, with the off-axis peak's pixel fraction where the star falls (found by the
        // centring, which itself takes calibrated images: a flat would bias the spots' centroids)
        CountingCamera camera(instrument, x.frames->exposure_s);
        const auto calibrated = [&](const ExperimentSpec& e) {
            const double fraction = brightest_pixel_fraction(model, e.placement ? *e.placement : DetectorPlacement::of(e.detector));
            return CalibratedInstrument(camera, e.frames->calibration(fraction));
        };
        if (x.centring.registers()) {
            auto before = calibrated(x);
            centring = place_detector(x, model, before, o, report);
        }
        auto calibrated_instrument = calibrated(x);
        const DetectorCalibration& c = calibrated_instrument.calibration();
        report.line("calibration frames: images in counts over %.3g s; off-axis peak %.4g counts per second (through ND %.3g for %.3g s), "
                    "%ld bad pixels", x.frames->exposure_s, c.peak().counts_per_second, x.frames->nd_transmission, x.frames->psf_exposure_s,
                    static_cast<long>((c.bad_pixels() != 0).count()));
        json result = loop_on(calibrated_instrument, truth, x, centring);
        result["calibration_frames"] = {{"peak_counts_per_second", c.peak().counts_per_second},
                                        {"bad_pixels", (c.bad_pixels() != 0).count()}, {"exposure_s", x.frames->exposure_s}};
        return result;
    };
    return go(bench, bench_truth);
}

/// The simulation of the spec's bench in one wavelength: its truth the model with the spec's aberrations, its noise.
template <class C>
SimulatedInstrument<C> simulated_instrument(const ExperimentSpec& x, const OpticalModel<C>& model) {
    return SimulatedInstrument(model.with_aberrations(x.truth_aberrations), x.noise);
}
/// The simulation of the spec's bench over its band: one camera with broadband probing, else one per sub-band.
template <class C>
BroadbandInstrument<C> simulated_band_instrument(const ExperimentSpec& x, const OpticalModel<C>& model) {
    return BroadbandInstrument(PolychromaticModel<C>(model.with_aberrations(x.truth_aberrations), x.band()),
                               x.control.estimator_mode == "broadband" ? BandCamera::broadband : BandCamera::per_sub_band, x.noise);
}

/// The exchange's options for the spec's bench: its timeout, and each DM's range in every command (none through a
/// command map, whose outputs are the bench's own vector).
template <class M>
FileExchangeOptions exchange_options(const ExperimentSpec& x, const M& model) {
    FileExchangeOptions options{.timeout_s = x.instrument.timeout_s};
    if (!x.command_map)
        for (std::size_t k = 0; k < model.dm_count(); ++k) options.dm_actuators.push_back(model.dm(k).actuator_count());
    return options;
}

/// The same on the spec's instrument: the simulation in process (its truth the model with the spec's aberrations), or
/// the bench behind the spec's folders (told to stop once the loop is done).
template <class R, class C>
json run_with(const ExperimentSpec& nominal, const RunOptions& o, Session& report, const OpticalModel<C>& model,
              double& jacobian_seconds, bool& reused) {
    if (nominal.instrument.files()) {
        const ExperimentSpec& x = nominal;
        FileExchangeInstrument instrument(x.instrument.outbox, x.instrument.inbox, x.detector, exchange_options(x, model));
        report.line("bench behind files: commands to %s, images from %s (waiting at most %.0f s for each)", x.instrument.outbox.c_str(),
                    x.instrument.inbox.c_str(), x.instrument.timeout_s);
        json result;
        if (x.command_map) {
            MappedInstrument mapped(instrument, *x.command_map);
            report.line("command map: %ld heights to %ld bench commands", static_cast<long>(x.command_map->heights()),
                        static_cast<long>(x.command_map->outputs()));
            result = run_on<R>(nominal, o, report, model, mapped, nullptr, jacobian_seconds, reused);
        } else {
            result = run_on<R>(nominal, o, report, model, instrument, nullptr, jacobian_seconds, reused);
        }
        instrument.stop_bench();
        return result;
    }
    SimulatedInstrument instrument = simulated_instrument(nominal, model);
    return run_on<R>(nominal, o, report, model, instrument, &instrument.truth(), jacobian_seconds, reused);
}

/// The loop over a band on `instrument` (a camera per sub-band, or one with broadband probing), the controller's
/// model per sub-band at its centre, the sub-bands' Jacobians stacked; `truth` is the simulation's band (null for a
/// bench, judged by the images it returns). With [centring] the sub-band cameras' spots place the detector first,
/// and every sub-band's model is registered on it.
template <class R, class C, class I>
json run_band_loop(ExperimentSpec& x, const json& centring, const RunOptions& o, Session& report, const OpticalModel<C>& model, I& instrument,
                   const std::type_identity_t<PolychromaticModel<C>>* truth, double& jacobian_seconds, bool& reused) {
    const std::vector<Registration>& registrations = x.sub_band_registrations;
    const bool registered = !registrations.empty();
    const Band band = x.band();
    // with [control] jacobian_model = "truth" the controller's band knows the simulation's aberrations (a diagnostic)
    const PolychromaticModel<C> believed(truth && x.control.jacobian_model == "truth" ? truth->reference() : model, band);
    const bool broadband_probes = x.control.estimator_mode == "broadband";
    EfcOptions efc = x.control.efc;
    if (!x.control.spatial_weights.empty())
        efc.pixel_weights = registered ? band_radial_weights(believed, registrations, x.control.spatial_weights)
                                       : band_radial_weights(believed, x.dark_hole, x.control.spatial_weights);
    const std::vector<double> weights = sub_band_weights(band);
    // one set of maps fitted through every sub-band's model to the sub-band cameras' images
    std::optional<ModelCalibration<C>> calibration;
    if (x.control.calibration.enabled) {
        const auto make = [&](const OpticalModel<C>& m, CalibrationBasis basis, const CalibrationOptions& options) {
            if (registered)  // every detector pixel the model's grid reaches in every sub-band
                return ModelCalibration<C>(PolychromaticModel<C>(m, band),
                                           Registration::over_band(m.focal_grid(), detail::detector_band_limit(m), *x.placement,
                                                                   x.covered_by(m.focal_grid(), *x.placement), x.sub_band_ratios()),
                                           std::move(basis), options);
            return ModelCalibration<C>(PolychromaticModel<C>(m, band), std::move(basis), options, std::nullopt, x.control.calibration.sub_band_fit);
        };
        calibration.emplace(make(believed.reference(), x.calibration_basis(model), x.control.calibration.options));
        search_coarsely(x, believed.reference(), *calibration, make);
        report_calibration(report, x, *calibration);
    }
    ModelCalibration<C>* calibrating = calibration ? &*calibration : nullptr;
    // one plan per sub-band for every re-linearisation, of the calibrated band when there is one
    const PolychromaticModel<C>& linearized = calibration ? calibration->band_model() : believed;
    auto relinearize = registered ? band_relinearization(linearized, registrations, weights) : band_relinearization(linearized, x.dark_hole, weights);
    auto field = registered ? band_model_field(linearized, registrations, weights) : band_model_field(linearized, x.dark_hole, weights);
    const auto with_controller = [&](auto& controller) -> json {
        report.line("band: %zu sub-bands, %zu simulated wavelengths, %s", band.sub_bands().size(), band.sample_count(),
                    x.control.estimator == "perfect" ? "the true sub-band fields" : broadband_probes ? "broadband probing (one camera)" : "a camera per sub-band");
        // is the simulated band sampled finely enough? The final command's dark hole with about twice the wavelengths
        const auto checked = [&](json result) {
            if (!x.sampling_check || !truth) return result;
            const Vector& final_command = report.records.back().command;
            const int finer = 2 * static_cast<int>(band.sample_count()) + 1;
            const PolychromaticModel<C> fine(model.with_aberrations(x.truth_aberrations),
                                             Band::with_wavelengths(x.wavelength_m, x.fractional_bandwidth, x.control.subbands, finer));
            const double simulated = mean_normalized_intensity(weighted_by_sub_band(band, truth->sub_band_intensities(final_command)), x.dark_hole);
            const double finely = mean_normalized_intensity(fine.normalized_intensity(final_command), x.dark_hole);
            const double change = std::abs(finely / simulated - 1);
            result["wavelength_sampling_check"] = {{"wavelengths", band.sample_count()}, {"final_mean", simulated},
                                                   {"finer_wavelengths", finer}, {"finer_final_mean", finely}, {"relative_change", change}};
            report.line("band sampling: the final dark hole's mean is %.3e with %zu wavelengths, %.3e with %d (%.1f %% apart)%s", simulated,
                        band.sample_count(), finely, finer, 100 * change, change > 0.05 ? "; more [optics] wavelengths would be closer to the band" : "");
            return result;
        };
        if constexpr (requires { instrument.true_field(Vector{}, std::size_t{}); })
            if (x.control.estimator == "perfect") {
                BandPerfectEstimator estimator(x.dark_hole, weights);
                return checked(run_loop(x, o, report, model, truth, instrument, estimator, controller, calibrating, open_output(o, x),
                                        std::move(relinearize), std::move(field)));
            }
        if (x.control.estimator == "perfect")  // run_on_instrument refuses it first
            detail::fail<ConfigError>(where(x, "estimator.kind"), "\"pairwise\" with an instrument that does not give its true field", "\"perfect\"");
        const auto run = [&](auto& estimator, const PairwiseEstimator<C>& shown) {
            controller.use_pixels(estimator.usable());
            const Eigen::Index flagged = estimator.usable().size() - estimator.usable().count();
            report.line("pair-wise probing: %zu probes, %ld of %ld sub-band pixels flagged as ill-conditioned", x.probes.size(),
                        static_cast<long>(flagged), static_cast<long>(estimator.usable().size()));
            const fs::path out = open_output(o, x);
            write_invertibility(out, shown.inverse_smallest_singular_value(), x);
            json result = run_loop(x, o, report, model, truth, instrument, estimator, controller, calibrating, out, std::move(relinearize), std::move(field));
            result["flagged_pixels"] = flagged;
            if (!centring.is_null()) result["centring"] = centring;
            // a filter per sub-band needs a camera per sub-band (the spec refuses maintenance with broadband probing)
            if constexpr (std::is_same_v<std::decay_t<decltype(estimator)>, BandPairwiseEstimator<C>>)
                if (x.maintenance.enabled && truth)
                    result["maintenance"] = maintain(x, linearized, *truth, report.records.back().command, estimator, out, report);
            return checked(std::move(result));
        };
        if (broadband_probes) {
            BroadbandPairwiseEstimator estimator(believed, x.dark_hole, x.probes, x.control.pairwise);
            return run(estimator, estimator.broadband());
        }
        if constexpr (SubBandInstrument<I>) {
            BandPairwiseEstimator estimator = registered ? BandPairwiseEstimator(believed, x.dark_hole, registrations, x.probes, x.control.pairwise)
                                                         : BandPairwiseEstimator(believed, x.dark_hole, x.probes, x.control.pairwise);
            return run(estimator, estimator.sub_band(estimator.sub_band_count() / 2));
        } else {  // run_on_instrument refuses it first
            detail::fail<ConfigError>(where(x, "estimator.mode"), "\"broadband\" with an instrument of one camera", "\"per_subband\"");
        }
    };
    if constexpr (std::is_same_v<R, Tikhonov>)
        if (x.control.method == "adjoint") {
            AdjointEfc<C> controller(registered ? ModelResponse<C>(linearized, registrations, weights) : ModelResponse<C>(linearized, x.dark_hole, weights),
                                     std::get<Tikhonov>(x.control.regularization), efc, x.control.adjoint);
            report.line("control: adjoint EFC, no Jacobian formed (%zu actuators, %ld rows over %zu sub-bands)", controller.response().actuators().size(),
                        static_cast<long>(controller.response().rows()), band.sub_bands().size());
            return with_controller(controller);
        }
    // with [control] jacobian_model = "truth" the Jacobian knows the simulation's aberrations
    Efc<R> controller(obtain_jacobian(x, believed.reference(), o, report, jacobian_seconds, reused), std::get<R>(x.control.regularization), efc);
    return with_controller(controller);
}

/// `run_band_loop` on `instrument`, centred first if [centring] says so; behind [calibration_frames] each sub-band
/// camera's counts are calibrated with its own frames and its sub-band's off-axis peak (the brightest-pixel fraction
/// of that sub-band's model where the star falls at its sampling), before the centring and again once it has placed
/// the detector.
template <class R, class C, class I>
json run_band_on(const ExperimentSpec& nominal, const RunOptions& o, Session& report, const OpticalModel<C>& model, I& instrument,
                 const std::type_identity_t<PolychromaticModel<C>>* truth, double& jacobian_seconds, bool& reused) {
    ExperimentSpec x = nominal;  // the dark hole and the registrations follow the placement, when there is one
    json centring = nullptr;
    if (!x.frames) {
        if (x.centring.registers()) centring = place_detector(x, model, instrument, o, report);
        return run_band_loop<R>(x, centring, o, report, model, instrument, truth, jacobian_seconds, reused);
    }
    if constexpr (SubBandInstrument<I>) {
        const Band band = x.band();
        std::vector<OpticalModel<C>> sub_band_models;
        for (const SubBand& sub : band.sub_bands()) sub_band_models.push_back(model.at_wavelength(sub.center_m));
        detail::require_count(x.frames->cameras.size(), sub_band_models.size(), "[calibration_frames]", "frames (one set per sub-band camera)");
        const auto calibrated = [&](const ExperimentSpec& e) {
            const DetectorPlacement p = e.placement ? *e.placement : DetectorPlacement::of(e.detector);
            std::vector<DetectorCalibration> calibrations;
            for (std::size_t b = 0; b < sub_band_models.size(); ++b) {
                const double ratio = band.sub_bands()[b].center_m / e.wavelength_m;
                calibrations.push_back(e.frames->cameras[b].calibration(brightest_pixel_fraction(sub_band_models[b], p.at_wavelength_ratio(ratio))));
            }
            const double exposure = e.frames->exposure_s;
            FunctionInstrument out(e.detector, [&instrument, calibrations, exposure](const Vector& command) {
                std::vector<Image> raw = instrument.images(command);
                detail::require_count(raw.size(), calibrations.size(), "the bench's images", "images (one per sub-band camera)");
                for (std::size_t b = 0; b < raw.size(); ++b) raw[b] = calibrations[b].normalize(raw[b], exposure);
                return raw;
            }, x.camera_weights());
            // the bench's count, and a resumed run's, go through to it
            if constexpr (requires { instrument.images_taken(); }) out.count = [&instrument] { return instrument.images_taken(); };
            if constexpr (requires { instrument.resume_after(0L); }) out.resume = [&instrument](long images) { instrument.resume_after(images); };
            return std::pair{std::move(out), std::move(calibrations)};
        };
        if (x.centring.registers()) {
            auto before = calibrated(x);
            centring = place_detector(x, model, before.first, o, report);
        }
        auto [calibrated_instrument, calibrations] = calibrated(x);
        json peaks = json::array();
        long bad = 0;
        for (const DetectorCalibration& c : calibrations) peaks.push_back(c.peak().counts_per_second), bad += static_cast<long>((c.bad_pixels() != 0).count());
        report.line("calibration frames: each sub-band camera's images in counts over %.3g s; off-axis peaks %s counts per second (through ND "
                    "%.3g for %.3g s), %ld bad pixels over the cameras", x.frames->exposure_s, peaks.dump().c_str(), x.frames->nd_transmission,
                    x.frames->psf_exposure_s, bad);
        json result = run_band_loop<R>(x, centring, o, report, model, calibrated_instrument, truth, jacobian_seconds, reused);
        result["calibration_frames"] = {{"peak_counts_per_second", peaks}, {"bad_pixels", bad}, {"exposure_s", x.frames->exposure_s}};
        return result;
    } else {  // the spec refuses frames with one camera over a band
        detail::fail<ConfigError>(where(x, "calibration_frames"), "a camera per sub-band for calibration frames over a band", "one camera");
    }
}

/// The bench behind the spec's folders over its band, its answer to each command a cube of the sub-band cameras'
/// images (or, with broadband probing, one image), given to `use` as the one instrument type the experiment room
/// compiles for cameras of a band given from outside; then `use`'s result.
template <class C, class F>
auto on_band_files(const ExperimentSpec& x, const OpticalModel<C>& model, Session& report, F&& use) {
    FileExchangeOptions options = exchange_options(x, model);
    options.wavelengths = x.sub_band_filter_centres();
    FileExchangeInstrument files(x.instrument.outbox, x.instrument.inbox, x.detector, options);
    report.line("bench behind files over the band: commands to %s, %s from %s (waiting at most %.0f s for each)", x.instrument.outbox.c_str(),
                options.wavelengths.empty() ? "images" : "cubes of sub-band images", x.instrument.inbox.c_str(), x.instrument.timeout_s);
    std::optional<LinearCommandMap> map = x.command_map;
    FunctionInstrument instrument(x.detector, [&files, map](const Vector& command) { return files.images(map ? (*map)(command) : command); },
                                  x.camera_weights());
    instrument.count = [&files] { return files.images_taken(); };
    instrument.resume = [&files](long images) { files.resume_after(images); };
    return use(instrument, files);
}

/// The same on the spec's band: simulated, or the bench behind the spec's folders (`on_band_files`), told to stop
/// once the loop is done.
template <class R, class C>
json run_band_with(const ExperimentSpec& x, const RunOptions& o, Session& report, const OpticalModel<C>& model, double& jacobian_seconds,
                   bool& reused) {
    if (x.instrument.files())
        return on_band_files(x, model, report, [&](auto& instrument, FileExchangeInstrument& files) {
            json result = run_band_on<R>(x, o, report, model, instrument, nullptr, jacobian_seconds, reused);
            files.stop_bench();
            return result;
        });
    BroadbandInstrument instrument = simulated_band_instrument(x, model);
    return run_band_on<R>(x, o, report, model, instrument, &instrument.truth(), jacobian_seconds, reused);
}

/// A spec with its model, for the coronagraph policy `C` its fpm names.
template <class C>
struct Prepared {
    ExperimentSpec x;
    OpticalModel<C> model;
    /// With a centring placement file, the model is registered on it here, for every front-end.
    explicit Prepared(const ExperimentSpec& spec) : x(spec), model(x.template model<C>()) {
        if (x.centring.placement_file) x.place_detector(read_placement(*x.centring.placement_file, x), model);
    }
};

/// summary.json from a loop's result, and the closing lines.
template <class C>
ExperimentResult finish(const ExperimentSpec& x, const RunOptions& o, Session& report, const OpticalModel<C>& model, json result,
                        double jacobian_seconds, bool reused, clock_type::time_point start) {
    const fs::path out = o.out;
    result["configuration"] = x.description;
    result["jacobian_seconds"] = jacobian_seconds;
    result["jacobian_cached"] = reused;
    result["off_axis_throughput"] = model.off_axis_throughput(x.pupil);
    result["total_seconds"] = seconds_since(start);
    result["peak_memory_mib"] = peak_memory_mib();
    write_text_file(out / "summary.json", result.dump(2) + "\n");
    report.line("mean normalised intensity in the dark hole: %.3e before, %.3e after; %.1f s in all, peak memory %.0f MiB",
                result["initial_mean_normalized_intensity"].get<double>(), result["final_mean_normalized_intensity"].get<double>(),
                result["total_seconds"].get<double>(), result["peak_memory_mib"].get<double>());
    if (result.contains("calibration") && result["calibration"].contains("against_truth")) {
        const json& c = result["calibration"]["against_truth"];
        report.line("calibrated maps against the simulation's truth (%.0f-%.0f cycles per pupil, open Lyot stop): phase %.1f nm rms error for %.1f nm "
                    "(%.0f %%), log-amplitude %.4f for %.4f (%.0f %%)", c["band_cycles_per_pupil"][0].get<double>(), c["band_cycles_per_pupil"][1].get<double>(),
                    c["phase_error_rms_nm"].get<double>(), c["phase_true_rms_nm"].get<double>(),
                    100 * c["phase_relative_error"].get<double>(), c["log_amplitude_error_rms"].get<double>(),
                    c["log_amplitude_true_rms"].get<double>(), 100 * c["log_amplitude_relative_error"].get<double>());
    }
    report.line("pictures in %s: summary.png (before, after, contrast), initial_image.png, final_image.png, contrast_curves.png, "
                "dm_surface.png%s%s; data as FITS%s, summary.json", out.c_str(), model.dm_count() > 1 ? ", dm2_surface.png" : "",
                x.control.estimator == "pairwise" ? ", invertibility.png" : "",
                x.control.calibration.enabled ? " (calibrated_phase_nm.fits, calibrated_log_amplitude.fits)" : "");
    return {std::move(result), std::move(report.records)};
}

template <class C>
ExperimentResult run(const RunOptions& o, Prepared<C> setup, clock_type::time_point start) {
    auto& [x, model] = setup;
    Session report(o);
    report.line("darkhole run %s: %ld dark-hole pixels, %zu actuators, %s estimation, %d iterations", x.config_file.c_str(),
                static_cast<long>(x.dark_hole.count()), model.active_actuators().size(), x.control.estimator.c_str(),
                x.control.iterations);
    double jacobian_seconds = 0;
    bool reused = false;
    const bool svd = std::holds_alternative<TruncatedSvd>(x.control.regularization);
    json result;
    if (x.broadband()) {
        result = svd ? run_band_with<TruncatedSvd>(x, o, report, model, jacobian_seconds, reused)
                     : run_band_with<Tikhonov>(x, o, report, model, jacobian_seconds, reused);
    } else {  // the Jacobian once the detector is placed
        result = svd ? run_with<TruncatedSvd>(x, o, report, model, jacobian_seconds, reused)
                     : run_with<Tikhonov>(x, o, report, model, jacobian_seconds, reused);
    }
    return finish(x, o, report, model, std::move(result), jacobian_seconds, reused, start);
}

template <class C>
void jacobian_command(const RunOptions& o, Prepared<C> setup) {
    auto& [x, model] = setup;
    Session report(o);
    double seconds = 0;
    bool reused = false;
    const Jacobian g = obtain_jacobian(x, model, o, report, seconds, reused);
    const fs::path out = open_output(o, x);
    write_jacobian(out / "jacobian.fits", g, x);
    report.line("Jacobian written to %s (plane 0 real, plane 1 imaginary; rows: dark-hole pixels, columns: active actuators)",
                (out / "jacobian.fits").c_str());
}

template <class C>
void probes_command(const RunOptions& o, Prepared<C> setup) {
    auto& [x, model] = setup;
    Session report(o);
    const PairwiseEstimator estimator = x.registration ? PairwiseEstimator(model, *x.registration, x.probes, x.control.pairwise)
                                                       : PairwiseEstimator(model, x.dark_hole, x.probes, x.control.pairwise);
    const fs::path out = open_output(o, x);
    write_invertibility(out, estimator.inverse_smallest_singular_value(), x);
    std::vector<Image> probe_surfaces;
    for (const auto& p : x.probes) probe_surfaces.push_back(model.dm(x.probe_dm).surface(model.dm_command(p, x.probe_dm)) * 1e9);
    write_fits(out / "probes.fits", probe_surfaces, {{"BUNIT", std::string("nm"), "DM surface of each probe"},
                                                     {"CFGHASH", x.config_hash, "FNV-1a of the configuration"}});
    report.line("%zu probes: %ld of %ld dark-hole pixels flagged as ill-conditioned (condition number above %g); "
                "invertibility map in %s, probe surfaces in %s", x.probes.size(), static_cast<long>(estimator.flagged_count()),
                static_cast<long>(x.dark_hole.count()), x.control.pairwise.max_condition, (out / "invertibility.png").c_str(),
                (out / "probes.fits").c_str());
}

/// Centring alone: satellite spots through the configuration's instrument, placement.json and the spot image into the
/// output folder. A bench behind files is not told to stop: `darkhole run` may follow on the same folders.
template <class C>
void centre_command(const RunOptions& o, Prepared<C> setup) {
    auto& [x, model] = setup;
    Session report(o);
    if (x.control.estimator == "perfect" || (x.broadband() && x.control.estimator_mode == "broadband"))
        detail::fail<ConfigError>(where(x, "centring"), "a pair-wise configuration with a camera per sub-band to centre ([estimator] kind = "
                                  "\"pairwise\", over a band mode = \"per_subband\")", x.broadband() ? "broadband probing" : "the perfect estimator");
    DetectorPlacement placement;
    if (x.broadband()) {
        const fs::path out = open_output(o, x);
        if (x.instrument.files()) {
            on_band_files(x, model, report, [&](auto& instrument, FileExchangeInstrument&) { return centre_on_spots(x, model, instrument, out, report, placement); });
        } else {
            BroadbandInstrument instrument = simulated_band_instrument(x, model);
            centre_on_spots(x, model, instrument, out, report, placement);
        }
        return;
    }
    if (x.instrument.files()) {
        FileExchangeInstrument instrument(x.instrument.outbox, x.instrument.inbox, x.detector, exchange_options(x, model));
        const fs::path out = open_output(o, x);
        if (x.command_map) {
            MappedInstrument mapped(instrument, *x.command_map);
            centre_on_spots(x, model, mapped, out, report, placement);
        } else {
            centre_on_spots(x, model, instrument, out, report, placement);
        }
        return;
    }
    SimulatedInstrument instrument(model.with_aberrations(x.truth_aberrations), x.noise);
    centre_on_spots(x, model, instrument, open_output(o, x), report, placement);
}

/// The far side of a bench session's folders: a simulated bench with [simulated_bench]'s true aberrations, noise and
/// detector placement, answering each command in the outbox with an image in the inbox until the loop tells it to
/// stop, or until it has answered [simulated_bench] images (a bench that goes away).
template <class C>
void simulate_bench_command(const RunOptions& o, Prepared<C> setup) {
    auto& [x, model] = setup;
    Session report(o);
    if (!x.instrument.files())
        detail::fail<ConfigError>(where(x, "instrument.kind"), "\"files\" for simulate-bench (the bench side of a session behind files)", "\"simulated\"");
    const SimulatedBenchSettings& sb = x.simulated_bench;
    const auto truth = model.with_aberrations(sb.truth);
    const bool misplaced = sb.offset_x_px != 0 || sb.offset_y_px != 0 || sb.rotation_deg != 0;
    const bool serving = !o.outbox.empty() || !o.inbox.empty();
    if (serving && (o.outbox.empty() || o.inbox.empty()))
        detail::fail<ConfigError>(o.outbox.empty() ? "--outbox" : "--inbox", "both --outbox and --inbox to serve images", "one of them");
    if (!serving && !o.frames) detail::fail<ConfigError>("simulate-bench", "--outbox and --inbox (serve images), --frames (write calibration frames), or both", "none");
    if (o.frames && !sb.counts)
        detail::fail<ConfigError>(where(x, "simulated_bench.counts"), "true with --frames (calibration frames are of a bench in counts)", "false");
    for (const fs::path* dir : {&o.outbox, &o.inbox}) {
        std::error_code ec;
        if (serving && !fs::is_directory(*dir, ec)) detail::fail<FileError>(dir->string(), "an existing folder for the exchange");
    }
    // with a command map the bench receives its own commands and takes them back to heights (least squares: exact
    // for a map of full column rank)
    std::optional<Eigen::ColPivHouseholderQR<Eigen::MatrixXd>> unmap;
    if (x.command_map) unmap.emplace(x.command_map->matrix());
    // a detector in counts: a flat, a dark rate, bad pixels (hot and dead, alternately), one count per photon; over a
    // band each sub-band camera its own, and its share of the light
    const Eigen::Index rows = x.detector.rows(), cols = x.detector.cols();
    const std::vector<double> shares = x.camera_weights();
    const std::size_t cameras = shares.size();
    std::vector<Image> flat(cameras, Image::Ones(rows, cols)), dark(cameras, Image::Constant(rows, cols, sb.dark_counts_per_s)),
        bad(cameras, Image::Zero(rows, cols));
    if (sb.counts) {
        std::mt19937_64 rng(sb.defects_seed);
        std::normal_distribution<double> normal;
        for (std::size_t c = 0; c < cameras; ++c) {
            for (Eigen::Index i = 0; i < flat[c].size(); ++i) flat[c](i) = 1 + sb.flat_rms * normal(rng), dark[c](i) *= std::max(0.0, 1 + 0.1 * normal(rng));
            std::uniform_int_distribution<Eigen::Index> pick(0, flat[c].size() - 1);
            for (long k = 0; k < sb.bad_pixels;) {
                const Eigen::Index i = pick(rng);
                if (bad[c](i) == 0) bad[c](i) = k++ % 2 == 0 ? 1 : 2;  // 1: hot, 2: dead
            }
        }
    }
    const double rate = sb.noise.peak_photons_per_second;
    const auto in_counts = [&](const Image& normalized, double exposure_s, double transmission, std::size_t c) {
        Image counts = (normalized * (rate * (cameras > 1 ? shares[c] : 1.0) * transmission) * flat[c] + dark[c]) * exposure_s;
        for (Eigen::Index i = 0; i < counts.size(); ++i)
            if (bad[c](i) != 0) counts(i) = bad[c](i) == 1 ? 6.5e4 : 0.0;
        return counts;
    };
    // the bench's own off-axis PSF, through its aberrations; or the unaberrated one the simulation's normalised
    // intensity is relative to
    const auto off_axis_psf = [&](const auto& bench) {
        return sb.psf_through_aberrations ? Image((bench.coronagraph().off_axis_field(bench.entrance_field(bench.flat_command())) * bench.field_scale()).abs2())
                                          : Image(bench.off_axis_psf());
    };
    const auto serve = [&](auto& instrument) {
        if (o.frames) {
            // what the bench team measures: the dark rate with the source off, the flat, the bad pixels, and the off-axis
            // PSF (the star off the mask) through the neutral density, where the star falls on this detector; over a band
            // a cube of each, a plane per sub-band camera (its PSF its sub-band's light, each wavelength's peak 1)
            fs::create_directories(*o.frames);
            std::vector<Image> psf;
            if constexpr (requires { instrument.truth().coronagraph(); }) {
                psf.push_back(off_axis_psf(instrument.truth()));
            } else {
                const auto& band = instrument.truth();
                for (std::size_t b = 0; b < band.sub_band_count(); ++b) {
                    const SubBand& sub = band.band().sub_bands()[b];
                    Image sum = Image::Zero(rows, cols);
                    for (std::size_t k = 0; k < sub.samples.size(); ++k) sum += sub.samples[k].weight / sub.weight() * off_axis_psf(band.sample_models(b)[k]);
                    psf.push_back(std::move(sum));
                }
            }
            std::vector<Image> psf_counts, bad_map;
            for (std::size_t c = 0; c < cameras; ++c)
                psf_counts.push_back(in_counts(psf[c], sb.psf_exposure_s, sb.nd_transmission, c)), bad_map.push_back((bad[c] != 0).cast<double>());
            FitsHeader common = {{"CFGHASH", x.config_hash, "FNV-1a of the configuration"}};
            if (cameras > 1) common.push_back({"COMMENT", std::string("one plane per sub-band camera, bluest first"), ""});
            const auto write = [&](const char* name, const std::vector<Image>& planes, const FitsHeader& header) {
                if (planes.size() == 1) write_fits(*o.frames / name, planes.front(), header);
                else write_fits(*o.frames / name, planes, header);
            };
            write("background.fits", dark, with(common, {{"BUNIT", std::string("counts/s"), "dark rate, source off"}}));
            write("flat.fits", flat, with(common, {{"BUNIT", std::string("relative response"), ""}}));
            write("bad_pixels.fits", bad_map, with(common, {{"BUNIT", std::string("1: bad"), ""}}));
            write("off_axis_psf.fits", psf_counts,
                  with(common, {{"BUNIT", std::string("counts"), "off-axis PSF, star off the mask"},
                                {"EXPTIME", sb.psf_exposure_s, "exposure [s]"}, {"NDTRANS", sb.nd_transmission, "neutral-density transmission"}}));
            double brightest = 0;
            for (const Image& p : psf) brightest = std::max(brightest, p.maxCoeff());
            report.line("simulated bench: calibration frames in %s (background.fits, flat.fits, bad_pixels.fits, off_axis_psf.fits%s); the "
                        "true off-axis PSF's brightest pixel is %.5f of the unaberrated peak", o.frames->c_str(),
                        cameras > 1 ? ", each a cube of the sub-band cameras' frames" : "", brightest);
        }
        if (!serving) return ServedImages{};
        const Eigen::Index expected = x.command_map ? x.command_map->outputs() : model.actuator_count();
        const std::vector<Eigen::Index> bench_dms = exchange_options(x, model).dm_actuators;
        // the fault on request: the image it replaces, and the last answer (for a stale one)
        long answered = 0;
        BenchAnswer last_answer;
        // over a band with a camera per sub-band, a cube with the sub-bands' centre wavelengths
        const std::vector<double> wavelengths = x.sub_band_filter_centres();
        const auto misbehave = [&](const SequencedCommand& command, std::vector<Image> planes) -> BenchAnswer {
            BenchAnswer honest{std::move(planes), wavelengths, -1, detail::values_digest(command.values)};
            const bool now = ++answered == o.fault_at;
            BenchAnswer a = honest;
            if (now) {
                const std::vector<Eigen::Index> hole = x.dark_hole.indices();
                // a fault in every plane of a cube
                switch (o.fault) {
                    case BenchFault::none: break;
                    case BenchFault::wrong_size:
                        for (Image& image : a.planes) image = Image(image.topRows(image.rows() - 1));
                        break;
                    case BenchFault::nan_pixels:  // 20 pixels spread over the dark hole
                        for (Image& image : a.planes)
                            for (std::size_t k = 0; k < 20; ++k) image(hole[k * hole.size() / 20]) = std::numeric_limits<double>::quiet_NaN();
                        break;
                    case BenchFault::saturated:  // 20 pixels at the saturation of a 16-bit detector, or of the off-axis peak
                        for (Image& image : a.planes)
                            for (std::size_t k = 0; k < 20; ++k) image(hole[std::min(k * hole.size() / 20 + 1, hole.size() - 1)]) = sb.counts ? 65535.0 : 1.0;
                        break;
                    case BenchFault::stale:
                        if (answered > 1) a = last_answer;
                        break;
                    case BenchFault::old_sequence: a.sequence = command.number - 1; break;
                    case BenchFault::late: std::this_thread::sleep_for(std::chrono::duration<double>(x.instrument.timeout_s + 1.0)); break;
                }
                report.line("simulated bench: image %ld (answering command %ld) is the fault asked for: %s", answered, command.number,
                            std::string(name_of(bench_fault_names, o.fault)).c_str());
            }
            last_answer = std::move(honest);
            return a;
        };
        const auto ranges_text = [](const std::vector<Eigen::Index>& counts) {
            std::string text = std::to_string(counts.size()) + " DMs of";
            for (const Eigen::Index c : counts) text += " " + std::to_string(c);
            return text + " actuators";
        };
        return serve_commands(o.outbox, o.inbox, o.bench_timeout_s, sb.images, [&](const SequencedCommand& command) {
            detail::require_count<Eigen::Index>(command.values.size(), expected, "command " + std::to_string(command.number),
                                                x.command_map ? "bench commands (the command map's outputs)" : "heights (one per actuator)");
            // a command laid out for other DMs (their order or sizes) is refused, not applied
            if (!command.dm_actuators.empty() && command.dm_actuators != bench_dms)
                detail::fail<FileError>("command " + std::to_string(command.number) + " NDM",
                                        "the bench's DM ranges (" + ranges_text(bench_dms) + ")", ranges_text(command.dm_actuators));
            const Vector heights = unmap ? Vector(unmap->solve(command.values - x.command_map->offset())) : command.values;
            std::vector<Image> planes;
            if constexpr (requires { instrument.images(heights); }) planes = instrument.images(heights);
            else planes.push_back(instrument.image(heights));
            if (sb.counts)
                for (std::size_t c = 0; c < planes.size(); ++c) planes[c] = in_counts(planes[c], sb.noise.exposure_s, 1.0, c);
            return misbehave(command, std::move(planes));
        });
    };
    if (serving)
        report.line("simulated bench: commands from %s, images to %s%s%s", o.outbox.c_str(), o.inbox.c_str(),
                    misplaced ? " (its detector shifted and turned as [simulated_bench] says)" : "", sb.counts ? ", in counts" : "");
    ServedImages served;
    const BandCamera camera_kind = x.control.estimator_mode == "broadband" ? BandCamera::broadband : BandCamera::per_sub_band;
    const DetectorPlacement placement = DetectorPlacement::of(x.detector).moved(sb.offset_x_px, sb.offset_y_px, sb.rotation_deg * pi / 180);
    if (x.broadband() && misplaced) {  // every wavelength's exact transform to the placed detector
        BroadbandInstrument instrument(PolychromaticModel<PlacedDetector<C>>(on_placed_detector(truth, placement, x.detector.rows(), x.detector.cols()), x.band()),
                                       camera_kind, sb.noise, sb.drift);
        served = serve(instrument);
    } else if (x.broadband()) {
        BroadbandInstrument instrument(PolychromaticModel<C>(truth, x.band()), camera_kind, sb.noise, sb.drift);
        served = serve(instrument);
    } else if (misplaced) {
        SimulatedInstrument instrument(on_placed_detector(truth, placement, x.detector.rows(), x.detector.cols()), sb.noise, sb.drift);
        served = serve(instrument);
    } else {
        SimulatedInstrument instrument(truth, sb.noise, sb.drift);
        served = serve(instrument);
    }
    if (serving)
        report.line(served.stopped ? "simulated bench: %ld images, stopped by the loop"
                                   : "simulated bench: %ld images, as many as [simulated_bench] images; going away", served.images);
}


template <class C, class R>
ExperimentResult run_as(const ExperimentSpec& spec, const RunOptions& o) {
    const auto start = clock_type::now();
    Prepared<C> setup(spec);
    detail::require(std::holds_alternative<R>(setup.x.control.regularization), "run_as", "the spec's regularisation");
    return run<C>(o, std::move(setup), start);
}
template <class C>
void jacobian_as(const ExperimentSpec& spec, const RunOptions& o) { jacobian_command(o, Prepared<C>(spec)); }

template <class C, class I>
ExperimentResult run_on_instrument(const ExperimentSpec& spec, const OpticalModel<C>& model, I& instrument, const RunOptions& options) {
    const auto start = clock_type::now();
    if (spec.broadband()) {
        // a bench's band: its true sub-band fields are not known, nor, with one camera, its sub-bands' images
        if (spec.control.estimator == "perfect")
            detail::fail<ConfigError>(where(spec, "estimator.kind"), "\"pairwise\" with an instrument of your own over a band", "\"perfect\"");
        if (spec.maintenance.enabled)
            detail::fail<ConfigError>(where(spec, "maintenance.enabled"), "false with an instrument of your own over a band (the maintenance "
                                      "study simulates the band's truth)", "true");
        if constexpr (!SubBandInstrument<I>)
            if (spec.control.estimator_mode != "broadband")
                detail::fail<ConfigError>(where(spec, "estimator.mode"), "\"broadband\" with an instrument of one camera (probing per sub-band "
                                          "needs images(command): one image per sub-band)", "\"" + spec.control.estimator_mode + "\"");
    } else if constexpr (!FieldInstrument<I>) {
        if (spec.control.estimator == "perfect")
            detail::fail<ConfigError>(where(spec, "estimator.kind"), "\"pairwise\" with an instrument that does not give its true field", "\"perfect\"");
    }
    detail::require(instrument.focal_grid().rows() == spec.detector.rows() && instrument.focal_grid().cols() == spec.detector.cols(),
                    "run_experiment instrument", "images of the spec's detector size, " + std::to_string(spec.detector.rows()) + " x " +
                    std::to_string(spec.detector.cols()));
    // the cache keys what the spec says the model is, and this model may be another
    RunOptions o = options;
    o.cache_dir.reset();
    ExperimentSpec x = spec;
    if (x.centring.placement_file) x.place_detector(read_placement(*x.centring.placement_file, x), model);
    Session report(o);
    double jacobian_seconds = 0;
    bool reused = false;
    const bool svd = std::holds_alternative<TruncatedSvd>(x.control.regularization);
    json result;
    if (x.broadband())
        result = svd ? run_band_on<TruncatedSvd>(x, o, report, model, instrument, nullptr, jacobian_seconds, reused)
                     : run_band_on<Tikhonov>(x, o, report, model, instrument, nullptr, jacobian_seconds, reused);
    else
        result = svd ? run_on<TruncatedSvd>(x, o, report, model, instrument, nullptr, jacobian_seconds, reused)
                     : run_on<Tikhonov>(x, o, report, model, instrument, nullptr, jacobian_seconds, reused);
    return finish(x, o, report, model, std::move(result), jacobian_seconds, reused, start);
}
template <class C>
void probes_as(const ExperimentSpec& spec, const RunOptions& o) { probes_command(o, Prepared<C>(spec)); }
template <class C>
void centre_as(const ExperimentSpec& spec, const RunOptions& o) { centre_command(o, Prepared<C>(spec)); }
template <class C>
void simulate_bench_as(const ExperimentSpec& spec, const RunOptions& o) { simulate_bench_command(o, Prepared<C>(spec)); }

/// `run_on_instrument` with the spec's own model.
template <class C>
ExperimentResult on_function_instrument(const ExperimentSpec& spec, FunctionInstrument& instrument, const RunOptions& o) {
    return run_on_instrument(spec, spec.template model<C>(), instrument, o);
}
/// The spec's simulated bench (one wavelength, or its band's cameras) as a `FunctionInstrument`.
template <class C>
FunctionInstrument simulated_bench_of(const ExperimentSpec& spec) {
    if (spec.instrument.files())
        detail::fail<ConfigError>(where(spec, "instrument.kind"), "\"simulation\" for the spec's simulated bench", "\"files\"");
    const OpticalModel<C> model = spec.template model<C>();
    const auto made = [](auto simulation, std::vector<double> weights) {
        auto shared = std::make_shared<decltype(simulation)>(std::move(simulation));
        FunctionInstrument out(shared->focal_grid(), [shared](const Vector& command) {
            if constexpr (requires { shared->images(command); }) return shared->images(command);
            else return std::vector<Image>{shared->image(command)};
        }, std::move(weights));
        out.count = [shared] { return shared->images_taken(); };
        out.resume = [shared](long images) { shared->resume_after(images); };
        return out;
    };
    if (!spec.broadband()) return made(simulated_instrument(spec, model), spec.camera_weights());
    return made(simulated_band_instrument(spec, model), spec.camera_weights());
}

using PhaseMask = PhaseMaskCoronagraph<AnyPhaseMask>;

/// Calls `f.template operator()<C>()` with the policy the spec's fpm names.
template <class F>
decltype(auto) with_policy(const ExperimentSpec& spec, F&& f) {
    if (spec.fpm_kind == "opaque_disk") return f.template operator()<LyotCoronagraph>();
    return f.template operator()<PhaseMask>();
}

}  // namespace detail::experiment

#ifdef DARKHOLE_EXPERIMENT_COMPILED
// compiled once, in src/experiment/
#define DARKHOLE_EXPERIMENT_POLICY(C)                                                                                        \
    extern template ExperimentResult detail::experiment::run_as<C, TruncatedSvd>(const ExperimentSpec&, const RunOptions&); \
    extern template ExperimentResult detail::experiment::run_as<C, Tikhonov>(const ExperimentSpec&, const RunOptions&);     \
    extern template void detail::experiment::jacobian_as<C>(const ExperimentSpec&, const RunOptions&);                      \
    extern template void detail::experiment::probes_as<C>(const ExperimentSpec&, const RunOptions&);                        \
    extern template void detail::experiment::centre_as<C>(const ExperimentSpec&, const RunOptions&);                        \
    extern template void detail::experiment::simulate_bench_as<C>(const ExperimentSpec&, const RunOptions&);                \
    extern template ExperimentResult detail::experiment::on_function_instrument<C>(const ExperimentSpec&, FunctionInstrument&,    \
                                                                                   const RunOptions&);                             \
    extern template FunctionInstrument detail::experiment::simulated_bench_of<C>(const ExperimentSpec&);
DARKHOLE_EXPERIMENT_POLICY(LyotCoronagraph)
DARKHOLE_EXPERIMENT_POLICY(detail::experiment::PhaseMask)
#undef DARKHOLE_EXPERIMENT_POLICY
#endif

/// Runs the experiment: builds the model, the instrument (the simulation, or the bench behind files), the estimator,
/// the controller and the calibration; centres the detector if the spec says so; runs the loop (or resumes it) with
/// a checkpoint after every iteration; writes the images, the DM surfaces, the contrast curves and summary.json into
/// `o.out`. A bench behind files is told to stop at the end.
inline ExperimentResult run_experiment(const ExperimentSpec& spec, const RunOptions& o) {
    const bool svd = std::holds_alternative<TruncatedSvd>(spec.control.regularization);
    return detail::experiment::with_policy(spec, [&]<class C>() {
        return svd ? detail::experiment::run_as<C, TruncatedSvd>(spec, o) : detail::experiment::run_as<C, Tikhonov>(spec, o);
    });
}
/// Runs the experiment on your own instrument (a bench's camera and DM, or a simulation of your own: anything the
/// `Instrument` concept accepts) with your own model (any coronagraph policy the estimator and the Jacobian take): the
/// spec's dark hole, probes, estimator, controller, calibration, centring, loop and outputs, as `run_experiment` has
/// them, with the spec's own instrument settings (its simulated truth, its folders) left aside and the images judged as a
/// bench's. Over the spec's band the instrument is a camera per sub-band (a `SubBandInstrument`: `images(command)` in
/// the band's order, and `image(command)` their light-weighted sum) or, with broadband probing, one camera. The
/// Jacobian is not cached (its key describes the spec's model, not yours).
template <class C, Instrument I>
ExperimentResult run_experiment(const ExperimentSpec& spec, const OpticalModel<C>& model, I& instrument, const RunOptions& o) {
    return detail::experiment::run_on_instrument(spec, model, instrument, o);
}
/// Runs the experiment on an instrument given as functions (a binding's, a plug-in's) with the spec's own model, as
/// the template above does; compiled once with the experiment.
inline ExperimentResult run_experiment(const ExperimentSpec& spec, FunctionInstrument& instrument, const RunOptions& o) {
    return detail::experiment::with_policy(spec, [&]<class C>() { return detail::experiment::on_function_instrument<C>(spec, instrument, o); });
}
/// The bench the spec simulates (its truth, noise and cameras: one, or one per sub-band over a band) as an instrument
/// given as functions: what `run_experiment(spec, o)` takes its images from, to be driven from outside (a binding's
/// loop, a test of a bench's code path).
inline FunctionInstrument simulated_bench(const ExperimentSpec& spec) {
    return detail::experiment::with_policy(spec, [&]<class C>() { return detail::experiment::simulated_bench_of<C>(spec); });
}
/// Computes (or takes from the cache) the model's Jacobian and writes jacobian.fits into `o.out`.
inline void write_experiment_jacobian(const ExperimentSpec& spec, const RunOptions& o) {
    detail::experiment::with_policy(spec, [&]<class C>() { detail::experiment::jacobian_as<C>(spec, o); });
}
/// Writes the pair-wise invertibility map and the probe surfaces into `o.out`.
inline void write_experiment_probes(const ExperimentSpec& spec, const RunOptions& o) {
    detail::experiment::with_policy(spec, [&]<class C>() { detail::experiment::probes_as<C>(spec, o); });
}
/// Finds the star on the detector with the spec's satellite spots (through its instrument) and writes placement.json
/// and the spot image into `o.out`. A bench behind files is not told to stop: a run may follow on the same folders.
inline void centre_experiment(const ExperimentSpec& spec, const RunOptions& o) {
    detail::experiment::with_policy(spec, [&]<class C>() { detail::experiment::centre_as<C>(spec, o); });
}
/// Plays the bench of a session behind files: answers each command in `o.outbox` with an image in `o.inbox` (with the
/// spec's simulated truth, noise and detector placement) until the loop tells it to stop, and first writes the
/// calibration frames into `o.frames` when asked.
inline void simulate_bench(const ExperimentSpec& spec, const RunOptions& o) {
    detail::experiment::with_policy(spec, [&]<class C>() { detail::experiment::simulate_bench_as<C>(spec, o); });
}

}  // namespace darkhole
