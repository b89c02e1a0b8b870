// `darkhole`: runs a PW + EFC dark-hole experiment described by a TOML file, computes and caches its Jacobian,
// or maps the invertibility of its probes; writes FITS data, PNG figures and a summary.

#include <CLI/CLI.hpp>
#include <sys/resource.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <random>

#include "darkhole/io/io.hpp"
#include "experiment.hpp"

namespace fs = std::filesystem;
using namespace darkhole;
using namespace darkhole::program;

namespace {

/// What the command line sets besides the configuration.
struct Options {
    fs::path config;
    std::optional<fs::path> out;
    std::vector<std::string> overrides;
    std::optional<fs::path> cache_dir;
    bool no_cache = false;
    bool quiet = false;
    std::optional<fs::path> log_json;
    int threads = 0;
    bool resume = false;
    bool no_checkpoint = false;
    /// simulate-bench: the folders it reads commands from and writes images to, and how long it waits for a command.
    fs::path outbox, inbox;
    double bench_timeout_s = 600.0;
    std::optional<fs::path> frames;
};

using clock_type = std::chrono::steady_clock;
double seconds_since(clock_type::time_point t) { return std::chrono::duration<double>(clock_type::now() - t).count(); }

/// Peak resident memory of this process so far, MiB (Linux reports ru_maxrss in KiB).
double peak_memory_mib() {
    rusage usage{};
    ::getrusage(RUSAGE_SELF, &usage);
    return static_cast<double>(usage.ru_maxrss) / 1024.0;
}

/// Progress lines on stdout (unless quiet) and a progress bar on stderr.
class Reporter {
public:
    explicit Reporter(bool quiet) : quiet_(quiet), tty_(::isatty(STDERR_FILENO) != 0) {}
    template <class... A>
    void line(const char* format, A... a) const {
        if (quiet_) return;
        std::printf(format, a...);
        std::printf("\n");
        std::fflush(stdout);
    }
    /// A bar with the time remaining, redrawn in place on a terminal, every quarter otherwise.
    void bar(const char* what, Eigen::Index done, Eigen::Index total, clock_type::time_point start) {
        if (quiet_ || total <= 0) return;
        const double fraction = static_cast<double>(done) / static_cast<double>(total);
        const int quarter = static_cast<int>(4 * fraction);
        if (!tty_ && quarter == last_quarter_ && done < total) return;
        last_quarter_ = quarter;
        const double elapsed = seconds_since(start);
        const double left = fraction > 0 ? elapsed * (1 - fraction) / fraction : 0.0;
        constexpr int width = 30;
        const int filled = static_cast<int>(width * fraction);
        std::fprintf(stderr, "%s%s [%.*s%.*s] %3d %%  %ld/%ld  %.1f s left%s", tty_ ? "\r" : "", what, filled,
                     "##############################", width - filled, "..............................",
                     static_cast<int>(100 * fraction), static_cast<long>(done), static_cast<long>(total), left,
                     tty_ && done < total ? "" : "\n");
        std::fflush(stderr);
    }

private:
    bool quiet_, tty_;
    int last_quarter_ = -1;
};

/// Keywords every focal-plane FITS file carries.
FitsHeader focal_header(const Experiment& x) {
    const double lambda_d_per_pixel = x.image_grid().pixel_size();
    return {{"WAVELEN", x.wavelength_m, "wavelength [m]"},
            {"PIXSCLLD", lambda_d_per_pixel, "pixel scale [lambda/D per pixel]"},
            {"PIXSCALE", lambda_d_per_pixel * x.angular_scale().mas_per_lambda_d(), "pixel scale [mas per pixel]"},
            {"NORMALIZ", std::string("peak of off-axis PSF"), "intensities / off-axis PSF peak (no FPM)"},
            {"CFGHASH", x.config_hash, "FNV-1a of the configuration"}};
}
FitsHeader with(FitsHeader h, std::initializer_list<FitsKeyword> more) {
    h.insert(h.end(), more.begin(), more.end());
    return h;
}

fs::path cache_folder(const Options& o) {
    if (o.cache_dir) return *o.cache_dir;
    if (const char* xdg = std::getenv("XDG_CACHE_HOME"); xdg && *xdg) return fs::path(xdg) / "darkhole";
    if (const char* home = std::getenv("HOME"); home && *home) return fs::path(home) / ".cache" / "darkhole";
    return fs::temp_directory_path() / "darkhole-cache";
}

/// Writes a Jacobian as a FITS cube: plane 0 the real part, plane 1 the imaginary part (rows: dark-hole pixels,
/// columns: active actuators).
void write_jacobian(const fs::path& path, const Jacobian& j, const Experiment& x) {
    write_fits(path, std::vector<Image>{j.matrix.real().array(), j.matrix.imag().array()},
               with(focal_header(x), {{"JACKEY", x.jacobian_key(), "digest of what the model depends on"},
                                      {"BUNIT", std::string("normalized field per m"), "per metre of DM surface"},
                                      {"PLANES", std::string("real, imaginary"), ""}}));
}

/// The model's Jacobian around the flat DM: from the cache if a file with its key is there, else computed
/// (with a progress bar) and stored.
template <class C>
Jacobian obtain_jacobian(const Experiment& x, const OpticalModel<C>& model, const Options& o, Reporter& report,
                         double& seconds, bool& reused) {
    const fs::path cached = cache_folder(o) / ("jacobian-" + x.jacobian_key() + ".fits");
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
    if (!o.no_cache && fs::is_regular_file(cached, ec)) {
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
    if (x.broadband())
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
    if (!o.no_cache) {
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

/// A field over the dark hole's pixels placed on the detector, NaN elsewhere and where not valid.
std::pair<Image, Image> on_detector(const FieldEstimate& e, const Region& dark_hole) {
    const auto& grid = dark_hole.grid();
    Image re = Image::Constant(grid.rows(), grid.cols(), std::numeric_limits<double>::quiet_NaN()), im = re;
    const auto pixels = dark_hole.indices();
    for (std::size_t p = 0; p < pixels.size(); ++p) {
        const auto i = static_cast<Eigen::Index>(p);
        if (i < e.field.size() && e.valid(i)) re(pixels[p]) = e.field(i).real(), im(pixels[p]) = e.field(i).imag();
    }
    return {re, im};
}

void write_invertibility(const fs::path& out, const Image& map, const Experiment& x) {
    write_fits(out / "invertibility.fits", map, with(focal_header(x), {{"BUNIT", std::string("1/normalized field"), "1 / smallest singular value of M"}}));
    plot_image(out / "invertibility.png", map,
               {.title = "PW invertibility: 1 / smallest singular value of M",
                .colorbar_label = "1 / smallest singular value of M (normalised field units)", .min = map.maxCoeff() * 1e-3,
                .axes = PlotAxes::of(x.image_grid()), .outline = x.dark_hole});
}

ImagePlot focal_plot(const Experiment& x, const std::string& title) {
    return {.title = title, .colorbar_label = "intensity / off-axis PSF peak", .min = 1e-11, .max = 1e-3,
            .axes = PlotAxes::of(x.image_grid()), .outline = x.dark_hole};
}

/// Writes the calibrated maps (phase in nm, log-amplitude) on the pupil grid, oriented as the input maps are read.
void write_calibrated_maps(const fs::path& out, const Aberrations& calibrated, const Experiment& x) {
    const FitsHeader pupil = {{"WAVELEN", x.wavelength_m, "wavelength [m]"}, {"PIXSCLD", x.pupil_grid.pixel_size(), "pupil sampling [D per pixel]"},
                              {"CFGHASH", x.config_hash, "FNV-1a of the configuration"}};
    write_fits(out / "calibrated_phase_nm.fits", Image(calibrated.phase * (x.wavelength_m / (2 * pi) * 1e9)),
               with(pupil, {{"BUNIT", std::string("nm"), "calibrated wavefront error (phase x lambda / 2 pi)"}}));
    write_fits(out / "calibrated_log_amplitude.fits", calibrated.log_amplitude,
               with(pupil, {{"BUNIT", std::string("log-amplitude"), "calibrated alpha: amplitude = exp(alpha)"}}));
}

/// A simulation's calibrated maps against its true ones, over the open Lyot stop, piston removed, at 3 to 15 cycles
/// per pupil (what the detector sees outside the mask and inside its field; less if the detector is smaller).
json calibration_against_truth(const Aberrations& calibrated, const Experiment& x) {
    const auto or_zero = [&](const Image& m) { return m.size() > 0 ? m : Image(Image::Zero(x.pupil_grid.size(), x.pupil_grid.size())); };
    const double detector_edge = 0.5 * std::min(x.detector.rows(), x.detector.cols()) * x.detector.pixel_size();
    const double f_max = std::min({15.0, detector_edge, 0.5 * x.pupil_grid.pixels_across()});
    const MapComparison phase = compare_in_band(calibrated.phase, or_zero(x.truth_aberrations.phase), x.pupil_grid, x.lyot_stop, 3.0, f_max);
    const MapComparison amplitude = compare_in_band(calibrated.log_amplitude, or_zero(x.truth_aberrations.log_amplitude), x.pupil_grid,
                                                    x.lyot_stop, 3.0, f_max);
    const double nm = x.wavelength_m / (2 * pi) * 1e9;
    return {{"band_cycles_per_pupil", {3.0, f_max}},
            {"phase_true_rms_nm", phase.true_rms * nm}, {"phase_error_rms_nm", phase.error_rms * nm}, {"phase_relative_error", phase.relative_error},
            {"log_amplitude_true_rms", amplitude.true_rms}, {"log_amplitude_error_rms", amplitude.error_rms},
            {"log_amplitude_relative_error", amplitude.relative_error}};
}

/// The loop, its pictures and its summary; `truth` is the simulation's bench (an `OpticalModel`, or a
/// `PolychromaticModel` over a band; null for a bench behind files, judged by the images it returns), `relinearize`
/// the controller's Jacobian at a DM command and `field` its model's dark-hole field there (for `[control] model_steps` and
/// `model_iterations`).
template <class C, class Estimator, class R, class Truth, class I>
json run_loop(const Experiment& x, const Options& o, Reporter& report, const OpticalModel<C>& model, const Truth* truth,
              I& instrument, Estimator& estimator, Efc<R>& controller, ModelCalibration<C>* calibration, const fs::path& out,
              std::function<Jacobian(const Vector&)> relinearize, std::function<ComplexVector(const Vector&)> field) {
    constexpr bool over_band = std::is_same_v<Truth, PolychromaticModel<C>>;
    LoopOptions<R> options{.iterations = x.control.iterations, .relinearize_every = x.control.relinearize_every,
                           .max_rising_iterations = x.control.max_rising, .max_rise_factor = x.control.max_rise_factor};
    const fs::path checkpoint_file = out / "checkpoint.fits";
    if (!o.no_checkpoint)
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
    const std::vector<double> weights = sub_band_weights(x.band());
    const auto observer = [&](const IterationRecord& r) {
        Image true_image = r.image;  // a bench's own image, or below the simulation's noiseless one
        json sub_band_means = json::array();
        if constexpr (over_band) {
            last_sub_bands = truth->sub_band_intensities(r.command);
            true_image = weighted_by_sub_band(truth->band(), last_sub_bands);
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
    const auto records = resume_from ? resume_dark_hole_loop(instrument, estimator, controller, std::move(*resume_from), options, observer)
                                     : run_dark_hole_loop(instrument, estimator, controller, model.flat_command(), options, observer);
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
    if constexpr (over_band) {
        // the last iteration in each sub-band: a FITS cube, an image each, their contrast curves next to the band's
        write_fits(out / "final_image_subbands.fits", last_sub_bands, with(focal, {{"CUBEAXIS", std::string("sub-band, shortest first"), ""}}));
        CurvePlot per_sub_band{.title = "1σ contrast per sub-band after the last iteration", .x_label = "separation [λ/D at the centre wavelength]",
                               .y_label = "1σ normalised intensity"};
        for (std::size_t b = 0; b < last_sub_bands.size(); ++b) {
            char label[64];
            std::snprintf(label, sizeof label, "sub-band %zu (%.0f nm)", b + 1, truth->band().sub_bands()[b].center_m * 1e9);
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
    result["decompositions"] = controller.decompositions();
    result["images_taken"] = instrument.images_taken();
    result["initial_mean_normalized_intensity"] = iterations.front()["mean_normalized_intensity"];
    result["final_mean_normalized_intensity"] = iterations.back()["mean_normalized_intensity"];
    return result;
}

fs::path output_folder(const Options& o) { return o.out ? *o.out : fs::path("out") / o.config.stem(); }

/// Makes the output folder and records the configuration as run in it. When resuming, first removes the
/// temporary files a killed run left (atomic writes not yet renamed: `.NAME.tmp-PID-N`).
fs::path open_output(const Options& o, const ConfigFile& cfg) {
    const fs::path out = output_folder(o);
    fs::create_directories(out);
    if (o.resume)
        for (const auto& entry : fs::directory_iterator(out)) {
            const std::string name = entry.path().filename().string();
            if (name.starts_with('.') && name.find(".tmp-") != std::string::npos) fs::remove(entry.path());
        }
    write_text_file(out / "config.toml", "# " + o.config.string() + " as run (overrides applied)\n" + cfg.text() + "\n");
    return out;
}

/// Says when and on what the loop calibrates its model.
template <class C>
void report_calibration(Reporter& report, const Experiment& x, const ModelCalibration<C>& calibration) {
    const CalibrationSettings& c = x.control.calibration;
    report.line("model calibration: after iteration %d%s, on %ld functions per map (%s basis), from the latest %zu images%s", c.after,
                c.every > 0 ? (" then every " + std::to_string(c.every)).c_str() : "", static_cast<long>(calibration.basis().size()),
                c.basis.c_str(), c.exposures, calibration.camera_count() > 1 ? " of every sub-band camera" : "");
}

/// A placement as placement.json holds it: the star's pixel (column, row from the first pixel's centre), the
/// sampling, the rotation, each with its standard error from the spots' scatter.
json placement_json(const SpotMeasurement& m, const Experiment& x) {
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
DetectorPlacement read_placement(const fs::path& path, const Experiment& x) {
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
/// star's pixel, the sampling and the rotation. The spot image and placement.json go into `out`.
template <class C, class I>
json centre_on_spots(const Experiment& x, const OpticalModel<C>& model, I& instrument, const fs::path& out, Reporter& report,
                     DetectorPlacement& placement) {
    const DeformableMirror& dm = model.dm(x.probe_dm);
    Vector heights = Vector::Zero(dm.actuator_count());
    for (const CosinePattern& p : x.centring.patterns) heights += cosine_command(dm, p);
    const Image spots = satellite_spot_image(instrument, model.flat_command(), model.command_for_dm(heights, x.probe_dm));
    const SpotMeasurement m = measure_satellite_spots(spots, x.detector, x.centring.patterns);
    write_fits(out / "satellite_spots.fits", spots, with(focal_header(x), {{"COMMENT", std::string("(I(+c) + I(-c))/2 - I(0), c the patterns"), ""}}));
    plot_image(out / "satellite_spots.png", spots,
               {.title = "Satellite spots: (I(+c) + I(-c))/2 - I(0)", .colorbar_label = "normalised intensity", .min = 1e-7, .max = 1e-3,
                .axes = PlotAxes::of(x.detector)});
    json j = placement_json(m, x);
    write_text_file(out / "placement.json", j.dump(2) + "\n");
    report.line("centring: star at (%+.3f ± %.3f, %+.3f ± %.3f) px from the array centre, %.4f ± %.4f px per λ/D (model %.4f), rotation "
                "%+.3f ± %.3f°; placement.json in %s", j["star_offset_from_array_centre_px"][0].get<double>(), m.centre_uncertainty.x,
                j["star_offset_from_array_centre_px"][1].get<double>(), m.centre_uncertainty.y, m.pixels_per_lambda_d,
                m.pixels_per_lambda_d_uncertainty, x.detector.pixels_per_lambda_d(), m.rotation_rad * 180 / pi,
                m.rotation_uncertainty_rad * 180 / pi, out.c_str());
    placement = m.placement();
    return j;
}

/// The placement the run registers on: [centring] placement_file (registered on in `Setup`), the output folder's
/// placement.json when resuming (the centring of the run that was stopped), or satellite spots now. Returns it as
/// placement.json holds it.
template <class C, class I>
json place_detector(Experiment& x, const OpticalModel<C>& model, I& instrument, const Options& o, const ConfigFile& cfg, Reporter& report) {
    const fs::path kept = output_folder(o) / "placement.json";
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
    json j = centre_on_spots(x, model, instrument, open_output(o, cfg), report, placement);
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

/// Builds the instrument (in counts behind [calibration_frames]), centres on it if [centring] says so, then the
/// Jacobian, the controller and the estimator (which check their settings against the Jacobian, the model and the
/// folders), and only then opens the output folder (a centring opened it already) and runs the loop: on the
/// simulation in process, or on a bench behind the folders of [instrument] (told to stop once the loop is done).
template <class R, class C>
json run_with(const Experiment& nominal, const ConfigFile& cfg, const Options& o, Reporter& report, const OpticalModel<C>& model,
              double& jacobian_seconds, bool& reused) {
    // the loop on `instrument`, once the detector is placed (`x`, `centring`)
    const auto loop_on = [&](auto& instrument, const OpticalModel<C>* truth, Experiment& x, const json& centring) {
        Jacobian g = obtain_jacobian(x, model, o, report, jacobian_seconds, reused);
        EfcOptions efc = x.control.efc;
        if (!x.control.spatial_weights.empty()) efc.pixel_weights = radial_weights(x.dark_hole, x.control.spatial_weights);
        Efc<R> controller(std::move(g), std::get<R>(x.control.regularization), efc);
        std::optional<ModelCalibration<C>> calibration;
        if (x.control.calibration.enabled) {
            if (x.registration)  // every detector pixel the model's grid reaches
                calibration.emplace(model, x.calibration_basis(model),
                                    Registration::of(model, *x.placement, Registration::coverable_region(model.focal_grid(), *x.placement, x.image_grid())),
                                    x.control.calibration.options);
            else
                calibration.emplace(model, x.calibration_basis(model), x.control.calibration.options);
            report_calibration(report, x, *calibration);
        }
        ModelCalibration<C>* calibrating = calibration ? &*calibration : nullptr;
        // one plan for every re-linearisation, of the calibrated model when there is one
        const OpticalModel<C>& linearized = calibration ? calibration->model() : model;
        auto relinearize = x.registration ? relinearization(linearized, *x.registration) : relinearization(linearized, x.dark_hole);
        auto field = x.registration ? model_field(linearized, *x.registration) : model_field(linearized, x.dark_hole);
        json result;
        if constexpr (FieldInstrument<std::decay_t<decltype(instrument)>>)
            if (x.control.estimator == "perfect") {
                PerfectEstimator estimator(x.dark_hole);
                return run_loop(x, o, report, model, truth, instrument, estimator, controller, calibrating, open_output(o, cfg), std::move(relinearize), std::move(field));
            }
        PairwiseEstimator estimator = x.registration ? PairwiseEstimator(model, *x.registration, x.probes, x.control.pairwise)
                                                     : PairwiseEstimator(model, x.dark_hole, x.probes, x.control.pairwise);
        controller.use_pixels(estimator.usable());
        report.line("pair-wise probing: %zu probes, %ld of %ld dark-hole pixels flagged as ill-conditioned", x.probes.size(),
                    static_cast<long>(estimator.flagged_count()), static_cast<long>(x.dark_hole.count()));
        const fs::path out = open_output(o, cfg);
        write_invertibility(out, estimator.inverse_smallest_singular_value(), x);
        result = run_loop(x, o, report, model, truth, instrument, estimator, controller, calibrating, out, std::move(relinearize), std::move(field));
        result["flagged_pixels"] = estimator.flagged_count();
        if (!centring.is_null()) result["centring"] = centring;
        return result;
    };
    const auto go = [&](auto& instrument, const OpticalModel<C>* truth) {
        Experiment x = nominal;  // the dark hole and the registration follow the placement, when there is one
        json centring = nullptr;
        if (!x.frames) {
            if (x.centring.registers()) centring = place_detector(x, model, instrument, o, cfg, report);
            return loop_on(instrument, truth, x, centring);
        }
        // images in counts: calibrated, with the off-axis peak's pixel fraction where the star falls (found by the
        // centring, which itself takes calibrated images: a flat would bias the spots' centroids)
        CountingCamera camera(instrument, x.frames->exposure_s);
        const auto calibrated = [&](const Experiment& e) {
            const double fraction = brightest_pixel_fraction(model, e.placement ? *e.placement : DetectorPlacement::of(e.detector));
            return CalibratedInstrument(camera, e.frames->calibration(fraction));
        };
        if (x.centring.registers()) {
            auto before = calibrated(x);
            centring = place_detector(x, model, before, o, cfg, report);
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
    if (nominal.instrument.files()) {
        const Experiment& x = nominal;
        FileExchangeInstrument instrument(x.instrument.outbox, x.instrument.inbox, x.detector, {.timeout_s = x.instrument.timeout_s});
        report.line("bench behind files: commands to %s, images from %s (waiting at most %.0f s for each)", x.instrument.outbox.c_str(),
                    x.instrument.inbox.c_str(), x.instrument.timeout_s);
        json result;
        if (x.command_map) {
            MappedInstrument mapped(instrument, *x.command_map);
            report.line("command map: %ld heights to %ld bench commands", static_cast<long>(x.command_map->heights()),
                        static_cast<long>(x.command_map->outputs()));
            result = go(mapped, nullptr);
        } else {
            result = go(instrument, nullptr);
        }
        instrument.stop_bench();
        return result;
    }
    const auto truth = model.with_aberrations(nominal.truth_aberrations);
    SimulatedInstrument instrument(truth, nominal.noise);
    return go(instrument, &truth);
}

/// The same over a band: a camera per sub-band (or one, with broadband probing), the controller's model per sub-band
/// at its centre, the sub-bands' Jacobians stacked.
template <class R, class C>
json run_band_with(const Experiment& x, const ConfigFile& cfg, const Options& o, Reporter& report, const OpticalModel<C>& model,
                   Jacobian g) {
    const Band band = x.band();
    const PolychromaticModel<C> truth(model.with_aberrations(x.truth_aberrations), band), believed(model, band);
    const bool broadband_probes = x.control.estimator_mode == "broadband";
    BroadbandInstrument instrument(truth, broadband_probes ? BandCamera::broadband : BandCamera::per_sub_band, x.noise);
    EfcOptions efc = x.control.efc;
    if (!x.control.spatial_weights.empty()) efc.pixel_weights = band_radial_weights(believed, x.dark_hole, x.control.spatial_weights);
    Efc<R> controller(std::move(g), std::get<R>(x.control.regularization), efc);
    const std::vector<double> weights = sub_band_weights(band);
    // one set of maps fitted through every sub-band's model to the sub-band cameras' images
    std::optional<ModelCalibration<C>> calibration;
    if (x.control.calibration.enabled) {
        calibration.emplace(believed, x.calibration_basis(model), x.control.calibration.options);
        report_calibration(report, x, *calibration);
    }
    ModelCalibration<C>* calibrating = calibration ? &*calibration : nullptr;
    // one plan per sub-band for every re-linearisation, of the calibrated band when there is one
    const PolychromaticModel<C>& linearized = calibration ? calibration->band_model() : believed;
    auto relinearize = band_relinearization(linearized, x.dark_hole, weights);
    auto field = band_model_field(linearized, x.dark_hole, weights);
    report.line("band: %zu sub-bands, %zu simulated wavelengths, %s", band.sub_bands().size(), band.sample_count(),
                x.control.estimator == "perfect" ? "the true sub-band fields" : broadband_probes ? "broadband probing (one camera)" : "a camera per sub-band");
    if (x.control.estimator == "perfect") {
        BandPerfectEstimator estimator(x.dark_hole, weights);
        return run_loop(x, o, report, model, &truth, instrument, estimator, controller, calibrating, open_output(o, cfg), std::move(relinearize), std::move(field));
    }
    const auto run = [&](auto& estimator, const PairwiseEstimator<C>& shown) {
        controller.use_pixels(estimator.usable());
        const Eigen::Index flagged = estimator.usable().size() - estimator.usable().count();
        report.line("pair-wise probing: %zu probes, %ld of %ld sub-band pixels flagged as ill-conditioned", x.probes.size(),
                    static_cast<long>(flagged), static_cast<long>(estimator.usable().size()));
        const fs::path out = open_output(o, cfg);
        write_invertibility(out, shown.inverse_smallest_singular_value(), x);
        json result = run_loop(x, o, report, model, &truth, instrument, estimator, controller, calibrating, out, std::move(relinearize), std::move(field));
        result["flagged_pixels"] = flagged;
        return result;
    };
    if (broadband_probes) {
        BroadbandPairwiseEstimator estimator(believed, x.dark_hole, x.probes, x.control.pairwise);
        return run(estimator, estimator.broadband());
    }
    BandPairwiseEstimator estimator(believed, x.dark_hole, x.probes, x.control.pairwise);
    return run(estimator, estimator.sub_band(estimator.sub_band_count() / 2));
}

/// A configuration read and checked: what every subcommand starts from.
struct Loaded {
    Reporter report;
    ConfigFile cfg;
    Experiment x;
    explicit Loaded(const Options& o) : report(o.quiet), cfg(o.config, o.overrides), x(load_experiment(cfg)) {}
};

/// A loaded configuration with its model, for the coronagraph policy `C` its [fpm] names.
template <class C>
struct Setup {
    Reporter report;
    ConfigFile cfg;
    Experiment x;
    OpticalModel<C> model;
    /// With [centring] placement_file, the model is registered on it here, for every subcommand.
    explicit Setup(Loaded&& l)
        : report(std::move(l.report)), cfg(std::move(l.cfg)), x(std::move(l.x)), model(x.template model<C>()) {
        if (x.centring.placement_file) x.place_detector(read_placement(*x.centring.placement_file, x), model);
    }
};

/// Runs `command` on the configuration's setup with the policy its [fpm] kind names: the Lyot coronagraph for the
/// opaque disk, one phase-mask policy for the vortex and the four quadrants.
template <class Command>
int with_setup(const Options& o, Command command) {
    Loaded loaded(o);  // every check of the configuration before anything is written
    if (loaded.x.fpm_kind == "opaque_disk") return command(Setup<LyotCoronagraph>(std::move(loaded)));
    return command(Setup<PhaseMaskCoronagraph<AnyPhaseMask>>(std::move(loaded)));
}

template <class C>
int run(const Options& o, Setup<C> setup, clock_type::time_point start) {
    auto& [report, cfg, x, model] = setup;
    report.line("darkhole run %s: %ld dark-hole pixels, %zu actuators, %s estimation, %d iterations", o.config.c_str(),
                static_cast<long>(x.dark_hole.count()), model.active_actuators().size(), x.control.estimator.c_str(),
                x.control.iterations);
    double jacobian_seconds = 0;
    bool reused = false;
    const bool svd = std::holds_alternative<TruncatedSvd>(x.control.regularization);
    json result;
    if (x.broadband()) {
        Jacobian g = obtain_jacobian(x, model, o, report, jacobian_seconds, reused);
        result = svd ? run_band_with<TruncatedSvd>(x, cfg, o, report, model, std::move(g)) : run_band_with<Tikhonov>(x, cfg, o, report, model, std::move(g));
    } else {  // the Jacobian once the detector is placed
        result = svd ? run_with<TruncatedSvd>(x, cfg, o, report, model, jacobian_seconds, reused)
                     : run_with<Tikhonov>(x, cfg, o, report, model, jacobian_seconds, reused);
    }
    const fs::path out = output_folder(o);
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
    return 0;
}

template <class C>
int jacobian_command(const Options& o, Setup<C> setup) {
    auto& [report, cfg, x, model] = setup;
    double seconds = 0;
    bool reused = false;
    const Jacobian g = obtain_jacobian(x, model, o, report, seconds, reused);
    const fs::path out = open_output(o, cfg);
    write_jacobian(out / "jacobian.fits", g, x);
    report.line("Jacobian written to %s (plane 0 real, plane 1 imaginary; rows: dark-hole pixels, columns: active actuators)",
                (out / "jacobian.fits").c_str());
    return 0;
}

template <class C>
int probes_command(const Options& o, Setup<C> setup) {
    auto& [report, cfg, x, model] = setup;
    const PairwiseEstimator estimator = x.registration ? PairwiseEstimator(model, *x.registration, x.probes, x.control.pairwise)
                                                       : PairwiseEstimator(model, x.dark_hole, x.probes, x.control.pairwise);
    const fs::path out = open_output(o, cfg);
    write_invertibility(out, estimator.inverse_smallest_singular_value(), x);
    std::vector<Image> probe_surfaces;
    for (const auto& p : x.probes) probe_surfaces.push_back(model.dm(x.probe_dm).surface(model.dm_command(p, x.probe_dm)) * 1e9);
    write_fits(out / "probes.fits", probe_surfaces, {{"BUNIT", std::string("nm"), "DM surface of each probe"},
                                                     {"CFGHASH", x.config_hash, "FNV-1a of the configuration"}});
    report.line("%zu probes: %ld of %ld dark-hole pixels flagged as ill-conditioned (condition number above %g); "
                "invertibility map in %s, probe surfaces in %s", x.probes.size(), static_cast<long>(estimator.flagged_count()),
                static_cast<long>(x.dark_hole.count()), x.control.pairwise.max_condition, (out / "invertibility.png").c_str(),
                (out / "probes.fits").c_str());
    return 0;
}

/// Centring alone: satellite spots through the configuration's instrument, placement.json and the spot image into the
/// output folder. A bench behind files is not told to stop: `darkhole run` may follow on the same folders.
template <class C>
int centre_command(const Options& o, Setup<C> setup) {
    auto& [report, cfg, x, model] = setup;
    if (x.control.estimator == "perfect" || x.broadband())
        detail::fail<ConfigError>(cfg.where("centring"), "a monochromatic pair-wise configuration to centre ([optics] bandwidth_nm = 0, "
                                  "[estimator] kind = \"pairwise\")", x.broadband() ? "a band" : "the perfect estimator");
    DetectorPlacement placement;
    if (x.instrument.files()) {
        FileExchangeInstrument instrument(x.instrument.outbox, x.instrument.inbox, x.detector, {.timeout_s = x.instrument.timeout_s});
        const fs::path out = open_output(o, cfg);
        if (x.command_map) {
            MappedInstrument mapped(instrument, *x.command_map);
            centre_on_spots(x, model, mapped, out, report, placement);
        } else {
            centre_on_spots(x, model, instrument, out, report, placement);
        }
        return 0;
    }
    SimulatedInstrument instrument(model.with_aberrations(x.truth_aberrations), x.noise);
    centre_on_spots(x, model, instrument, open_output(o, cfg), report, placement);
    return 0;
}

/// The far side of a bench session's folders: a simulated bench with [simulated_bench]'s true aberrations, noise and
/// detector placement, answering each command in the outbox with an image in the inbox until the loop tells it to
/// stop, or until it has answered [simulated_bench] images (a bench that goes away).
template <class C>
int simulate_bench_command(const Options& o, Setup<C> setup) {
    auto& [report, cfg, x, model] = setup;
    if (!x.instrument.files())
        detail::fail<ConfigError>(cfg.where("instrument.kind"), "\"files\" for simulate-bench (the bench side of a session behind files)", "\"simulated\"");
    const SimulatedBenchSettings& sb = x.simulated_bench;
    const auto truth = model.with_aberrations(sb.truth);
    const bool misplaced = sb.offset_x_px != 0 || sb.offset_y_px != 0 || sb.rotation_deg != 0;
    if (misplaced && model.dm_count() > 1)
        detail::fail<ConfigError>(cfg.where("simulated_bench.offset_x_px"), "no detector offsets with several DMs (a placed detector takes one DM in the pupil)",
                                  std::to_string(model.dm_count()) + " DMs");
    const bool serving = !o.outbox.empty() || !o.inbox.empty();
    if (serving && (o.outbox.empty() || o.inbox.empty()))
        detail::fail<ConfigError>(o.outbox.empty() ? "--outbox" : "--inbox", "both --outbox and --inbox to serve images", "one of them");
    if (!serving && !o.frames) detail::fail<ConfigError>("simulate-bench", "--outbox and --inbox (serve images), --frames (write calibration frames), or both", "none");
    if (o.frames && !sb.counts)
        detail::fail<ConfigError>(cfg.where("simulated_bench.counts"), "true with --frames (calibration frames are of a bench in counts)", "false");
    for (const fs::path* dir : {&o.outbox, &o.inbox}) {
        std::error_code ec;
        if (serving && !fs::is_directory(*dir, ec)) detail::fail<FileError>(dir->string(), "an existing folder for the exchange");
    }
    // with a command map the bench receives its own commands and takes them back to heights (least squares: exact
    // for a map of full column rank)
    std::optional<Eigen::ColPivHouseholderQR<Eigen::MatrixXd>> unmap;
    if (x.command_map) unmap.emplace(x.command_map->matrix());
    // a detector in counts: a flat, a dark rate, bad pixels (hot and dead, alternately), one count per photon
    const Eigen::Index rows = x.detector.rows(), cols = x.detector.cols();
    Image flat = Image::Ones(rows, cols), dark = Image::Constant(rows, cols, sb.dark_counts_per_s), bad = Image::Zero(rows, cols);
    if (sb.counts) {
        std::mt19937_64 rng(sb.defects_seed);
        std::normal_distribution<double> normal;
        for (Eigen::Index i = 0; i < flat.size(); ++i) flat(i) = 1 + sb.flat_rms * normal(rng), dark(i) *= std::max(0.0, 1 + 0.1 * normal(rng));
        std::uniform_int_distribution<Eigen::Index> pick(0, flat.size() - 1);
        for (long k = 0; k < sb.bad_pixels;) {
            const Eigen::Index i = pick(rng);
            if (bad(i) == 0) bad(i) = k++ % 2 == 0 ? 1 : 2;  // 1: hot, 2: dead
        }
    }
    const double rate = sb.noise.peak_photons_per_second;
    const auto in_counts = [&](const Image& normalized, double exposure_s, double transmission) {
        Image counts = (normalized * (rate * transmission) * flat + dark) * exposure_s;
        for (Eigen::Index i = 0; i < counts.size(); ++i)
            if (bad(i) != 0) counts(i) = bad(i) == 1 ? 6.5e4 : 0.0;
        return counts;
    };
    const auto serve = [&](auto& instrument) {
        if (o.frames) {
            // what the bench team measures: the dark rate with the source off, the flat, the bad pixels, and the off-axis
            // PSF (the star off the mask) through the neutral density, where the star falls on this detector
            fs::create_directories(*o.frames);
            // the bench's own off-axis PSF, through its aberrations; or the unaberrated one the simulation's normalised
            // intensity is relative to
            const auto& bench = instrument.truth();
            const Image psf = sb.psf_through_aberrations
                                  ? Image((bench.coronagraph().off_axis_field(bench.entrance_field(bench.flat_command())) * bench.field_scale()).abs2())
                                  : bench.off_axis_psf();
            const FitsHeader common = {{"CFGHASH", x.config_hash, "FNV-1a of the configuration"}};
            write_fits(*o.frames / "background.fits", dark, with(common, {{"BUNIT", std::string("counts/s"), "dark rate, source off"}}));
            write_fits(*o.frames / "flat.fits", flat, with(common, {{"BUNIT", std::string("relative response"), ""}}));
            write_fits(*o.frames / "bad_pixels.fits", Image((bad != 0).cast<double>()), with(common, {{"BUNIT", std::string("1: bad"), ""}}));
            write_fits(*o.frames / "off_axis_psf.fits", in_counts(psf, sb.psf_exposure_s, sb.nd_transmission),
                       with(common, {{"BUNIT", std::string("counts"), "off-axis PSF, star off the mask"},
                                     {"EXPTIME", sb.psf_exposure_s, "exposure [s]"}, {"NDTRANS", sb.nd_transmission, "neutral-density transmission"}}));
            report.line("simulated bench: calibration frames in %s (background.fits, flat.fits, bad_pixels.fits, off_axis_psf.fits); the "
                        "true off-axis PSF's brightest pixel is %.5f of the unaberrated peak", o.frames->c_str(), psf.maxCoeff());
        }
        if (!serving) return ServedImages{};
        const Eigen::Index expected = x.command_map ? x.command_map->outputs() : model.actuator_count();
        return serve_commands(o.outbox, o.inbox, o.bench_timeout_s, sb.images, [&](const SequencedCommand& command) {
            detail::require_count<Eigen::Index>(command.values.size(), expected, "command " + std::to_string(command.number),
                                                x.command_map ? "bench commands (the command map's outputs)" : "heights (one per actuator)");
            const Vector heights = unmap ? Vector(unmap->solve(command.values - x.command_map->offset())) : command.values;
            const Image image = instrument.image(heights);
            return sb.counts ? in_counts(image, sb.noise.exposure_s, 1.0) : image;
        });
    };
    if (serving)
        report.line("simulated bench: commands from %s, images to %s%s%s", o.outbox.c_str(), o.inbox.c_str(),
                    misplaced ? " (its detector shifted and turned as [simulated_bench] says)" : "", sb.counts ? ", in counts" : "");
    ServedImages served;
    if (misplaced) {
        const DetectorPlacement placement =
            DetectorPlacement::of(x.detector).moved(sb.offset_x_px, sb.offset_y_px, sb.rotation_deg * pi / 180);
        SimulatedInstrument instrument(on_placed_detector(truth, placement, x.detector.rows(), x.detector.cols()), sb.noise);
        served = serve(instrument);
    } else {
        SimulatedInstrument instrument(truth, sb.noise);
        served = serve(instrument);
    }
    if (serving)
        report.line(served.stopped ? "simulated bench: %ld images, stopped by the loop"
                                   : "simulated bench: %ld images, as many as [simulated_bench] images; going away", served.images);
    return 0;
}

void add_common(CLI::App& command, Options& o) {
    command.add_option("config", o.config, "TOML configuration file (see examples/configs/)")->required();
    command.add_option("--out", o.out, "output folder (default: out/<configuration name>)");
    command.add_option("--set", o.overrides, "override a configuration key, e.g. --set control.iterations=2 (TOML value); repeatable")
        ->expected(1)
        ->multi_option_policy(CLI::MultiOptionPolicy::TakeAll);
    command.add_option("--cache-dir", o.cache_dir, "Jacobian cache folder (default: $XDG_CACHE_HOME/darkhole or ~/.cache/darkhole)");
    command.add_flag("--no-cache", o.no_cache, "neither read nor write the Jacobian cache");
    command.add_flag("--quiet", o.quiet, "print nothing but errors");
    command.add_option("--threads", o.threads, "threads for the Jacobian and products (default: all cores)")->check(CLI::Range(1, 1024));
}

}  // namespace

int main(int argc, char** argv) {
    CLI::App app{"darkhole: pair-wise probing + EFC dark holes for coronagraphs (Potier et al. 2020), driven by a TOML file"};
    app.require_subcommand(1);
    app.footer("Every configuration key is listed, with its meaning, unit and default, in the commented files of "
               "examples/configs/ (sphere_internal_half.toml, sphere_internal_full.toml, sphere_vlt_half.toml).");
    Options o;
    CLI::App* run_app = app.add_subcommand("run", "run the dark-hole experiment the configuration describes and write its results");
    add_common(*run_app, o);
    run_app->add_option("--log-json", o.log_json, "also write one JSON object per iteration to this file");
    run_app->add_flag("--resume", o.resume,
                      "continue from the output folder's checkpoint.fits (same configuration); without one, start afresh");
    run_app->add_flag("--no-checkpoint", o.no_checkpoint, "do not write checkpoint.fits after every iteration");
    CLI::App* jac_app = app.add_subcommand("jacobian", "compute (or take from the cache) the model's Jacobian and write jacobian.fits");
    add_common(*jac_app, o);
    CLI::App* probes_app = app.add_subcommand("probes", "write the PW invertibility map and the probe surfaces of the configuration");
    add_common(*probes_app, o);
    CLI::App* centre_app = app.add_subcommand("centre", "find the star on the detector with [centring]'s satellite spots and write "
                                                        "placement.json (for [centring] placement_file)");
    add_common(*centre_app, o);
    CLI::App* bench_app = app.add_subcommand("simulate-bench", "play the bench of a session behind files ([instrument] kind = \"files\"): "
                                                               "answer each command with an image, with [simulated_bench]'s truth");
    bench_app->add_option("config", o.config, "TOML configuration file of the bench session")->required();
    bench_app->add_option("--set", o.overrides, "override a configuration key (TOML value); repeatable")
        ->expected(1)
        ->multi_option_policy(CLI::MultiOptionPolicy::TakeAll);
    bench_app->add_option("--outbox", o.outbox, "the folder the loop writes its commands into");
    bench_app->add_option("--inbox", o.inbox, "the folder this bench writes its images into");
    bench_app->add_option("--frames", o.frames, "first write the calibration frames of a bench in counts ([simulated_bench] counts = true) "
                                                "into this folder: background.fits, flat.fits, bad_pixels.fits, off_axis_psf.fits");
    bench_app->add_option("--timeout", o.bench_timeout_s, "seconds to wait for each command")->check(CLI::Range(0.001, 1e6))->capture_default_str();
    bench_app->add_flag("--quiet", o.quiet, "print nothing but errors");
    CLI11_PARSE(app, argc, argv);
    try {
        if (o.threads > 0) set_threads(o.threads);
        const auto start = clock_type::now();
        if (run_app->parsed()) return with_setup(o, [&](auto setup) { return run(o, std::move(setup), start); });
        if (jac_app->parsed()) return with_setup(o, [&](auto setup) { return jacobian_command(o, std::move(setup)); });
        if (centre_app->parsed()) return with_setup(o, [&](auto setup) { return centre_command(o, std::move(setup)); });
        if (bench_app->parsed()) return with_setup(o, [&](auto setup) { return simulate_bench_command(o, std::move(setup)); });
        return with_setup(o, [&](auto setup) { return probes_command(o, std::move(setup)); });
    } catch (const darkhole::Error& e) {
        std::fprintf(stderr, "%s\n", e.what());
        return 1;
    } catch (const std::exception& e) {
        std::fprintf(stderr, "darkhole: unexpected failure: %s\n", e.what());
        return 2;
    }
}
