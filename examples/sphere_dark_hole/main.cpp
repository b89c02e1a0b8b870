// The PW + EFC experiment of Potier et al. 2020 on the SPHERE model: dig a dark hole in simulation, or on a bench
// behind a file exchange (`--bench files`, e.g. examples/file_bench_simulator), and write the images, the DM
// surface, the PW invertibility map, contrast curves and a summary. `--centre` first finds the star on the
// detector with satellite spots and registers the model's focal grid on it.

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <functional>
#include <optional>
#include <sstream>
#include <variant>

#include "darkhole/darkhole.hpp"
#include "darkhole/io/io.hpp"

namespace fs = std::filesystem;
using namespace darkhole;
using json = nlohmann::json;

namespace {

/// Everything the command line sets.
struct Settings {
    std::string preset = "paper";
    std::string pupil = "internal";
    std::string dark_hole = "half";
    std::string estimator = "pairwise";
    std::string jacobian_model = "ideal";
    std::optional<std::string> probe_layout;
    std::optional<int> iterations, modes, probes, relinearize_every;
    std::optional<double> tikhonov, gain, probe_nm;
    std::optional<int> model_steps;  // Gauss-Newton steps through the controller's model per correction
    std::optional<int> model_iterations;  // corrections on the controller's model per image
    double photons = 0, exposure = sphere::exposure_s, read_noise = 0;
    std::uint64_t seed = 1;
    int pupil_pixels = 256;
    std::optional<int> max_rising;
    fs::path out = "out/sphere_dark_hole";
    std::string bench = "simulated";
    fs::path outbox, inbox;
    double timeout = 120;
    bool centre = false, remove_tip_tilt = false;
    double offset_x = 0, offset_y = 0, rotation_deg = 0;  // the simulated detector's true placement
    std::string side = "bottom";
    bool calibrate = false, adaptive_probes = false;
    std::optional<int> calibrate_every, calibration_iterations;
    std::string calibration_sub_bands = "centre";  // how a calibration over a band models each sub-band camera
    double bandwidth = 0;  // fraction of the centre wavelength; 0: monochromatic
    std::optional<int> wavelengths;
    int subbands = 1;
    bool broadband_probes = false;
    int dms = 1;
    double dm2_distance_m = sphere::second_dm_distance_m, beam_diameter_m = sphere::second_dm_beam_diameter_m, dm2_weight = 1.0;
    int probe_dm = 1;
};

/// Whichever instrument the loop talks to, the simulated bench in this process (in one wavelength or over a band)
/// or a bench behind files, behind one type: the loop and its estimators are compiled once.
class AnyInstrument {
public:
    template <Instrument I>
    explicit AnyInstrument(I& instrument)
        : image_([&instrument](const Vector& a) { return Image(instrument.image(a)); }),
          images_taken_([&instrument] { return instrument.images_taken(); }), grid_(instrument.focal_grid()) {
        if constexpr (FieldInstrument<I>) {
            true_field_ = [&instrument](const Vector& a) { return Field(instrument.true_field(a)); };
            true_sub_band_images_ = [&instrument](const Vector& a) { return std::vector<Image>{Image(instrument.true_field(a).abs2())}; };
        }
        if constexpr (SubBandInstrument<I>) images_ = [&instrument](const Vector& a) { return instrument.images(a); };
        if constexpr (requires { instrument.last_sub_band_images(); })
            last_sub_band_images_ = [&instrument] { return std::vector<Image>(instrument.last_sub_band_images()); };
        if constexpr (requires { instrument.truth().band(); }) {  // a simulated band
            band_ = instrument.truth().band();
            true_sub_band_images_ = [&instrument](const Vector& a) { return instrument.truth().sub_band_intensities(a); };
            true_sub_band_field_ = [&instrument](const Vector& a, std::size_t b) { return instrument.true_field(a, b); };
        }
    }
    Image image(const Vector& command) { return image_(command); }
    /// One exposure's images, one per camera (a band's sub-band cameras).
    std::vector<Image> images(const Vector& command) {
        detail::require(static_cast<bool>(images_), "per-sub-band estimation", "a camera per sub-band");
        return images_(command);
    }
    /// A camera per sub-band: the sub-band images of the last `image` (empty otherwise).
    [[nodiscard]] std::vector<Image> last_sub_band_images() const { return last_sub_band_images_ ? last_sub_band_images_() : std::vector<Image>{}; }
    [[nodiscard]] FocalGrid focal_grid() const { return grid_; }
    [[nodiscard]] long images_taken() const { return images_taken_(); }
    /// A simulation knows its field; a bench behind files does not.
    [[nodiscard]] bool knows_field() const { return static_cast<bool>(true_sub_band_images_); }
    [[nodiscard]] Field true_field(const Vector& command) const {
        detail::require(static_cast<bool>(true_field_), "--estimator perfect", "the simulated bench in one wavelength (a bench behind files keeps its field to itself)");
        return true_field_(command);
    }
    /// The simulated band (one wavelength unless the bench is simulated over a band).
    [[nodiscard]] const std::optional<Band>& band() const { return band_; }
    /// The true, noiseless image of every sub-band (one image in one wavelength).
    [[nodiscard]] std::vector<Image> true_sub_band_images(const Vector& command) const { return true_sub_band_images_(command); }
    /// The true, noiseless image of the whole band.
    [[nodiscard]] Image true_image(const Vector& command) const {
        std::vector<Image> sub_bands = true_sub_band_images(command);
        return band_ ? weighted_by_sub_band(*band_, sub_bands) : std::move(sub_bands.front());
    }
    /// The true field of sub-band `b` at its centre wavelength.
    [[nodiscard]] Field true_field(const Vector& command, std::size_t b) const {
        detail::require(static_cast<bool>(true_sub_band_field_), "--estimator perfect", "the simulated bench over a band");
        return true_sub_band_field_(command, b);
    }

private:
    std::function<Image(const Vector&)> image_;
    std::function<std::vector<Image>(const Vector&)> images_;
    std::function<std::vector<Image>()> last_sub_band_images_;
    std::function<long()> images_taken_;
    std::function<Field(const Vector&)> true_field_;
    std::function<std::vector<Image>(const Vector&)> true_sub_band_images_;
    std::function<Field(const Vector&, std::size_t)> true_sub_band_field_;
    std::optional<Band> band_;
    FocalGrid grid_;
};

/// The dark hole on the detector (its grid is the one the images live on), and the model's registration on it if
/// the star was centred (with the registration of every detector pixel the model's grid reaches, for a calibration).
struct Detector {
    Region dark_hole;
    std::optional<Registration> registration;
    std::optional<Registration> whole;
};

/// The settings a preset resolves to, after the command line's overrides.
struct Plan {
    int iterations, probes, relinearize_every;
    double probe_nm, gain;
    std::string probe_layout;
    std::variant<TruncatedSvd, Tikhonov> regularization;
    bool schedule;  // relax Tikhonov over the iterations with periodic bumps
    bool follow_dm;
    int calibrate_every;
    int max_rising;
    int model_steps = 1;  // steps through the controller's model per correction (1: the linear EFC step)
    int model_iterations = 1;  // corrections on the controller's model per image, each re-linearised
};

Plan make_plan(const Settings& s) {
    const bool deep = s.preset == "deep";
    const bool full = s.dark_hole == "full";
    Plan p{deep ? 15 : 10, deep ? 8 : 2, 0, deep ? 100.0 : sphere::probe_height_m * 1e9, deep ? 0.8 : sphere::loop_gain,
           deep ? "ring" : "paper", TruncatedSvd{full ? sphere::modes_full_dark_hole : sphere::modes_half_dark_hole}, deep, deep,
           deep ? 1 : 3,
           // The deep schedule relaxes Tikhonov for four iterations and bumps it back on the fifth: the step after
           // the strongest relaxation can rise, and so can the next while it settles, before the bump brings the
           // loop below its best. A guard that gives up after two rising iterations fights that schedule (measured:
           // best 2.5e-9 with 2, 8.9e-10 with 3, no revert, --calibrate).
           deep ? 3 : 2};
    // a calibrated model is worth following: its probe fields stay right around each new DM state
    if (s.calibrate) p.follow_dm = true;
    if (s.calibrate_every) p.calibrate_every = *s.calibrate_every;
    if (s.max_rising) p.max_rising = *s.max_rising;
    if (deep) p.regularization = Tikhonov{1e-2};
    // Over a band the relaxed steps of the schedule run away (measured at 3.2 %: best 5.3e-8 with it, 2.1e-8 with a
    // fixed 1e-2); the wider the band, the more weight the modes that trade one sub-band against another need
    // (at 10 %: 1.5e-7 with 1e-2, 1.0e-7 with 3e-2; at 20 %: 7.0e-7 and 2.9e-7).
    // A calibrated model keeps the schedule's relaxed steps true below 5 % (measured at 3.2 %: best 1.03e-8, where a
    // fixed 1e-2 stalls at 2.3e-8); wider, they still run away (20 %: 5.1e-6 at iteration 3), and a fixed 1e-2 with a
    // calibration every 2nd iteration (each one fits 5 or more cameras' images) gives 6.4e-8 at 10 %. Steps through the
    // calibrated model carry a lower α where the linear step runs away (measured at 10 %, 15 iterations: α 3e-3 with
    // 3 steps 4.0e-8, with the linear step 8.5e-8; α 1e-2 with 3 steps as with one, 8.46e-8 at iteration 6). With two
    // DMs they measured worse over 20 % (4.3e-7 after 15 iterations at α 1e-3, the linear step 3.5e-8), so two DMs keep
    // the linear step at 1e-2. Four corrections on the calibrated model per image, each re-linearised, take one DM
    // further in the same images and hold a lower α below 15 % (after 15 iterations, 10 %: 2.0e-8 at 3e-3 against
    // 4.0e-8 with one correction, 1.19e-8 at 1e-3, 1.006e-8 at 5e-4 and 9.88e-9 at 3e-4; 20 %: 4.6e-8 at 3e-3, against
    // 9.5e-8).
    if (deep && s.bandwidth > 0 && !s.calibrate) p.regularization = Tikhonov{s.bandwidth < 0.05 ? 1e-2 : 3e-2}, p.schedule = false;
    if (deep && s.bandwidth >= 0.05 && s.calibrate) {
        p.regularization = Tikhonov{s.dms == 2 ? 1e-2 : s.bandwidth < 0.15 ? 3e-4 : 3e-3}, p.schedule = false;
        p.model_steps = s.dms == 1 ? 3 : 1, p.model_iterations = s.dms == 1 ? 4 : 1;
        if (!s.calibrate_every) p.calibrate_every = 2;
    }
    // Two DMs correct amplitude on both sides of the star with strokes that pull the two DMs' phases against each
    // other, and the linearisation around the flat DMs soon stops holding (measured, full dark hole, second DM at
    // 0.3 m, 20 iterations: best 1.7e-6 never re-linearised, 2.4e-8 every 2nd iteration, 4.3e-8 every one). A half
    // dark hole needs no such strokes and goes deeper without (3.5e-9 never, 9.7e-9 every 2nd).
    if (deep && s.dms == 2 && s.dark_hole == "full") p.relinearize_every = 2;
    if (s.iterations) p.iterations = *s.iterations;
    if (s.probes) p.probes = *s.probes;
    if (s.relinearize_every) p.relinearize_every = *s.relinearize_every;
    if (s.probe_nm) p.probe_nm = *s.probe_nm;
    if (s.probe_layout) p.probe_layout = *s.probe_layout;
    if (s.gain) p.gain = *s.gain;
    if (s.modes) p.regularization = TruncatedSvd{*s.modes}, p.schedule = false;
    if (s.tikhonov) p.regularization = Tikhonov{*s.tikhonov}, p.schedule = false;
    if (s.model_steps) p.model_steps = *s.model_steps;
    if (s.model_iterations) p.model_iterations = *s.model_iterations;
    return p;
}

std::vector<Vector> make_probes(const DeformableMirror& dm, const std::string& layout, int count, double nm) {
    if (layout == "ring") return probes_on_ring(dm, count, 14.0, nm * 1e-9);
    detail::require(count <= 6, "--probes", "at most 6 probes with --probe-layout paper", count);
    std::vector<Vector> probes = probes_below_obstruction(dm, 0.20, nm * 1e-9, 2);
    // Further probes are horizontal neighbours of the first two: they lift the degeneracy along the
    // horizontal bar where two vertical pokes leave M ill-conditioned (the paper's Fig. 3).
    int first = 0, second = 0;
    probes[0].cwiseAbs().maxCoeff(&first);
    probes[1].cwiseAbs().maxCoeff(&second);
    const std::vector<int> extra = {first + 1, first - 1, second + 1, second - 1};
    std::vector<int> chosen(extra.begin(), extra.begin() + (count - 2));
    for (auto& p : actuator_pokes(dm, chosen, nm * 1e-9)) probes.push_back(std::move(p));
    return probes;
}

/// The plan's probes on DM `--probe-dm` of `model`, as commands of the whole model (the other DMs flat).
std::vector<Vector> model_probes(const OpticalModel<LyotCoronagraph>& model, const Plan& plan, const Settings& s) {
    const auto dm = static_cast<std::size_t>(s.probe_dm - 1);
    std::vector<Vector> probes;
    for (const Vector& p : make_probes(model.dm(dm), plan.probe_layout, plan.probes, plan.probe_nm)) probes.push_back(model.command_for_dm(p, dm));
    return probes;
}

/// EFC's options: the plan's gain, and with two DMs each DM's weight.
EfcOptions efc_options(const Plan& plan, const Settings& s) {
    EfcOptions options{.gain = plan.gain};
    if (s.dms == 2) options.dms = {{.weight = 1.0}, {.weight = s.dm2_weight}};
    return options;
}

FitsHeader focal_header(const FocalGrid& detector, const Settings& s) {
    return {{"WAVELEN", sphere::wavelength_m, "wavelength [m]"},
            {"PIXLAMD", detector.pixels_per_lambda_d(), "detector pixels per lambda/D"},
            {"PIXSCALE", sphere::angular_scale().mas_per_lambda_d() / detector.pixels_per_lambda_d(), "[mas]"},
            {"NORMALIZ", std::string("peak of off-axis PSF"), "image / off-axis PSF peak (no FPM)"},
            {"PRESET", s.preset, "sphere_dark_hole preset"},
            {"SOURCE", s.pupil, "internal or vlt"},
            {"BENCH", s.bench, "simulated in process, or behind files"}};
}

void write_focal(const fs::path& dir, const std::string& name, const std::string& title, const Image& image, const FocalGrid& grid,
                 const std::optional<Region>& dark_hole, const Settings& s, double min = 1e-11) {
    write_fits(dir / (name + ".fits"), image, focal_header(grid, s));
    plot_image(dir / (name + ".png"), image,
               {.title = title, .colorbar_label = "normalised intensity (off-axis PSF peak = 1)", .min = min,
                .max = 1e-3, .axes = PlotAxes::of(grid), .outline = dark_hole});
}

/// Satellite spots of two 10-cycle, 10 nm cosines (along the DM's x and y) find the star's pixel, the sampling and
/// the detector's rotation; the spot image is written too.
SpotMeasurement centre_star(AnyInstrument& instrument, const DeformableMirror& dm, const FocalGrid& nominal, const Settings& s) {
    const std::vector<CosinePattern> patterns = {{.cycles = 10.0, .angle_rad = 0.0, .amplitude_m = 10e-9},
                                                 {.cycles = 10.0, .angle_rad = 0.5 * pi, .amplitude_m = 10e-9}};
    const Image spots = satellite_spot_image(instrument, Vector::Zero(dm.actuator_count()),
                                             cosine_command(dm, patterns[0]) + cosine_command(dm, patterns[1]));
    const SpotMeasurement m = measure_satellite_spots(spots, nominal, patterns);
    write_focal(s.out, "satellite_spots", "Satellite spots: (I(+c) + I(-c))/2 - I(0)", spots, nominal, std::nullopt, s, 1e-7);
    std::printf("centring: star at (%+.3f, %+.3f) px from the array centre, %.4f px per λ/D (model %.4f), rotation %+.3f°\n",
                m.centre.x - 0.5 * (nominal.cols() - 1), m.centre.y - 0.5 * (nominal.rows() - 1), m.pixels_per_lambda_d,
                nominal.pixels_per_lambda_d(), m.rotation_rad * 180 / pi);
    return m;
}

/// What the loop asks of the controller's model (the calibrated one when calibrating): Jacobians around a command,
/// and its dark-hole field at a command in the Jacobian's rows (for `--model-steps`).
struct ModelHooks {
    std::function<Jacobian(const Vector&)> jacobian;
    std::function<ComplexVector(const Vector&)> field;
};

template <class Controller, class Estimator>
json run_loop(const Settings& s, const Plan& plan, const OpticalModel<LyotCoronagraph>& model, const Detector& detector,
              ModelHooks hooks, AnyInstrument& instrument, Estimator& estimator,
              Controller& controller, double jacobian_seconds, ModelCalibration<LyotCoronagraph>* calibration,
              const std::vector<double>& sub_band_weights = {},
              const std::function<void(const Vector& final_command, json& result)>& finish = {}) {
    using R = typename Controller::regularization_type;
    const Region& dark_hole = detector.dark_hole;
    LoopOptions<R> options{.iterations = plan.iterations, .relinearize_every = plan.relinearize_every,
                           .max_rising_iterations = plan.max_rising};
    options.jacobian = std::move(hooks.jacobian);
    options.model_steps = plan.model_steps;
    options.model_iterations = plan.model_iterations;
    options.model_field = std::move(hooks.field);
    if (calibration) {
        calibrate_with(options, *calibration);
        options.calibrate_every = plan.calibrate_every;
    }
    if constexpr (std::is_same_v<R, Tikhonov>)
        if (plan.schedule)
            options.regularization = RelaxAndBump{.alpha0 = std::get<Tikhonov>(plan.regularization).alpha};

    // A simulation is judged by its true images; a bench behind files only by the images it returns.
    const bool truth = instrument.knows_field();
    const std::optional<Band>& band = instrument.band();
    json iterations = json::array();
    std::vector<Image> images;
    std::vector<std::vector<Image>> sub_band_images;  // per iteration, over a band
    std::vector<ContrastCurve> curves;
    Vector previous = model.flat_command();
    double previous_mean = 0;
    const auto observer = [&](const IterationRecord& r) {
        Image image = r.image;
        json sub_band_means = json::array();
        if (truth) {
            std::vector<Image> sub_bands = instrument.true_sub_band_images(r.command);
            image = band ? weighted_by_sub_band(*band, sub_bands) : std::move(sub_bands.front());
            if (band) {
                for (const Image& sub : sub_bands) sub_band_means.push_back(mean_normalized_intensity(sub, dark_hole));
                sub_band_images.push_back(std::move(sub_bands));
            }
        }
        const double mean = mean_normalized_intensity(image, dark_hole);
        json it = {{"iteration", r.iteration}, {"mean_normalized_intensity", mean},
                   {"measured_mean_normalized_intensity", r.mean_normalized_intensity},
                   {"valid_pixel_fraction", r.valid_fraction}, {"clipped_actuators", r.clipped_actuators},
                   {"relinearized", r.relinearized}, {"reverted", r.reverted}, {"calibrated", r.calibrated},
                   {"seconds_calibration", r.seconds_calibration}, {"probe_scale", r.probe_scale}, {"seconds", r.seconds}};
        if (band) it["sub_band_mean_normalized_intensity"] = sub_band_means;
        std::string error_text = "";
        if (r.iteration > 0 && truth && band) {
            // each sub-band's estimate against its true field at its centre wavelength
            json errors = json::array();
            double worst = 0;
            for (std::size_t b = 0; b < sub_band_weights.size(); ++b) {
                const FieldEstimate sub = sub_band_estimate(r.estimate, b, sub_band_weights);
                const EstimationError error = estimation_error(sub, instrument.true_field(previous, b), dark_hole);
                errors.push_back(error.relative);
                worst = std::max(worst, error.relative);
            }
            it["sub_band_estimation_relative_error"] = errors;
            char buffer[64];
            std::snprintf(buffer, sizeof buffer, "  estimate error %5.1f %% (worst sub-band)", 100 * worst);
            error_text = buffer;
            if (sub_band_means.size() > 1) {
                error_text += "  sub-bands";
                for (const auto& m : sub_band_means) {
                    std::snprintf(buffer, sizeof buffer, " %.2e", m.get<double>());
                    error_text += buffer;
                }
            }
        } else if (r.iteration > 0 && truth) {
            const EstimationError error = estimation_error(r.estimate, instrument.true_field(previous), dark_hole);
            it["estimation_relative_error"] = error.relative;
            it["estimation_relative_error_after_global_gain"] = error.relative_after_global_gain;
            it["estimation_global_gain"] = {{"modulus", std::abs(error.global_gain)}, {"phase_rad", std::arg(error.global_gain)}};
            char buffer[96];
            std::snprintf(buffer, sizeof buffer, "  estimate error %5.1f %% (%4.1f %% in shape)", 100 * error.relative,
                          100 * error.relative_after_global_gain);
            error_text = buffer;
        }
        char calibration_text[48] = "";
        if (r.calibrated) std::snprintf(calibration_text, sizeof calibration_text, "  [model calibrated: %.1f s]", r.seconds_calibration);
        std::printf("iteration %2d  mean normalised intensity %.3e%s%s  valid %5.1f %%%s  %.2f s%s%s\n", r.iteration, mean,
                    r.iteration > 0 ? (mean < previous_mean ? "  (down " : "  (up ") : "",
                    r.iteration > 0 ? (std::to_string(std::lround(100 * std::abs(1 - mean / previous_mean))) + " %)").c_str() : "",
                    100 * r.valid_fraction, error_text.c_str(), r.seconds,
                    r.reverted ? "  [intensity rose: back to the best command, gain halved]" : "",
                    calibration_text);
        std::fflush(stdout);
        previous = r.command;
        previous_mean = mean;
        images.push_back(image);
        curves.push_back(contrast_curve(image, dark_hole));
        iterations.push_back(std::move(it));
    };
    const auto records = run_dark_hole_loop(instrument, estimator, controller, model.flat_command(), options, observer);

    // Files: images, cube, DM surface, contrast curves.
    const fs::path& dir = s.out;
    const std::string kind = truth ? "" : " (measured)";
    write_focal(dir, "initial_image", "Before correction (" + s.pupil + ", " + s.dark_hole + " dark hole)" + kind, images.front(),
                dark_hole.grid(), dark_hole, s);
    write_focal(dir, "final_image", "After " + std::to_string(plan.iterations) + " iterations of PW+EFC (" + s.preset + ")" + kind,
                images.back(), dark_hole.grid(), dark_hole, s);
    FitsHeader cube_header = focal_header(dark_hole.grid(), s);
    cube_header.push_back({"CUBEAXIS", std::string("iteration (0 = before correction)"), ""});
    write_fits(dir / "images.fits", images, cube_header);
    const Vector& final_command = records.back().command;
    for (std::size_t d = 0; d < model.dm_count(); ++d) {
        const Image surface_nm = model.dm(d).surface(model.dm_command(final_command, d)) * 1e9;
        const std::string name = d == 0 ? "dm_surface" : "dm" + std::to_string(d + 1) + "_surface";
        char title[96];
        if (model.dm_count() == 1) std::snprintf(title, sizeof title, "DM surface after correction");
        else std::snprintf(title, sizeof title, "DM %zu surface after correction (%.0f mm from the pupil)", d + 1, model.dm_distance_m(d) * 1e3);
        write_fits(dir / (name + ".fits"), surface_nm, {{"BUNIT", std::string("nm"), "DM surface height"}});
        plot_image(dir / (name + ".png"), surface_nm,
                   {.title = title, .colorbar_label = "surface [nm]", .log_scale = false, .axes = PlotAxes::of(model.pupil_grid())});
    }

    const double mas = sphere::angular_scale().mas_per_lambda_d();
    {
        std::ostringstream csv;
        csv << "iteration,separation_lambda_d,separation_mas,sigma,mean,pixels\n";
        for (std::size_t i = 0; i < curves.size(); ++i)
            for (std::size_t b = 0; b < curves[i].sigma.size(); ++b)
                csv << i << ',' << curves[i].separation_lambda_d[b] << ',' << curves[i].separation_lambda_d[b] * mas << ','
                    << curves[i].sigma[b] << ',' << curves[i].mean[b] << ',' << curves[i].pixels[b] << '\n';
        write_text_file(dir / "contrast_curves.csv", csv.str());
    }
    CurvePlot plot{.title = "1σ contrast in the dark hole (" + s.preset + " preset)" + kind, .x_label = "separation [λ/D]",
                   .y_label = "1σ normalised intensity"};
    for (std::size_t i = 0; i < curves.size(); ++i)
        plot.curves.push_back({i == 0 ? "before correction" : "iteration " + std::to_string(i), curves[i].separation_lambda_d,
                               curves[i].sigma, i == 0});
    plot_curves(dir / "contrast_curves.png", plot);

    json result;
    if (band && !sub_band_images.empty()) {
        // the last iteration in each sub-band: its image and its contrast curve next to the band's
        CurvePlot per_sub_band{.title = "1σ contrast per sub-band after " + std::to_string(plan.iterations) + " iterations",
                               .x_label = "separation [λ/D at the centre wavelength]", .y_label = "1σ normalised intensity"};
        json files = json::array();
        for (std::size_t b = 0; b < sub_band_images.back().size(); ++b) {
            const Image& image = sub_band_images.back()[b];
            const double nm = band->sub_bands()[b].center_m * 1e9;
            char label[64];
            std::snprintf(label, sizeof label, "sub-band %zu (%.0f nm)", b + 1, nm);
            const std::string name = "final_image_subband_" + std::to_string(b + 1);
            write_focal(dir, name, std::string("After correction, ") + label, image, dark_hole.grid(), dark_hole, s);
            files.push_back(name + ".png");
            const ContrastCurve curve = contrast_curve(image, dark_hole);
            per_sub_band.curves.push_back({label, curve.separation_lambda_d, curve.sigma, false});
        }
        per_sub_band.curves.push_back({"whole band", curves.back().separation_lambda_d, curves.back().sigma, true});
        plot_curves(dir / "contrast_curves_subbands.png", per_sub_band);
        files.push_back("contrast_curves_subbands.png");
        result["sub_band_files"] = files;
    }
    if (calibration) {
        const Aberrations& calibrated = calibration->model().aberrations();
        const double nm = model.wavelength_m() / (2 * pi) * 1e9;
        write_fits(dir / "calibrated_phase_nm.fits", Image(calibrated.phase * nm), {{"BUNIT", std::string("nm"), "calibrated wavefront error"}});
        write_fits(dir / "calibrated_log_amplitude.fits", calibrated.log_amplitude, {{"BUNIT", std::string("log-amplitude"), "calibrated alpha"}});
        result["calibration"] = {{"basis_functions", calibration->basis().size()},
                                 {"files", {"calibrated_phase_nm.fits", "calibrated_log_amplitude.fits"}}};
    }
    result["iterations"] = iterations;
    result["intensities_from"] = truth ? "the simulation's true images" : "the measured images";
    result["jacobian_seconds"] = jacobian_seconds;
    result["decompositions"] = controller.decompositions();
    result["images_taken"] = instrument.images_taken();
    result["final_mean_normalized_intensity"] = iterations.back()["mean_normalized_intensity"];
    result["initial_mean_normalized_intensity"] = iterations.front()["mean_normalized_intensity"];
    if (finish) finish(final_command, result);
    return result;
}

/// The calibration's noise weights (the photons of one exposure) and search length, from the flags.
CalibrationOptions calibration_options(const Settings& s) {
    CalibrationOptions options;
    if (s.photons > 0) options.peak_photons = s.photons * s.exposure, options.read_noise_e = s.read_noise;
    if (s.calibration_iterations) options.max_iterations = *s.calibration_iterations;
    return options;
}

template <class R>
json run_with(const Settings& s, const Plan& plan, const OpticalModel<LyotCoronagraph>& model, const OpticalModel<LyotCoronagraph>& truth,
              const Detector& detector, AnyInstrument& instrument, json& config) {
    const auto& jacobian_model = s.jacobian_model == "truth" ? truth : model;
    const Region& dark_hole = detector.dark_hole;
    const auto t0 = std::chrono::steady_clock::now();
    Jacobian g = detector.registration ? jacobian(jacobian_model, *detector.registration, model.flat_command())
                                       : jacobian(jacobian_model, dark_hole, model.flat_command());
    const double jacobian_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    std::printf("Jacobian: %ld dark-hole pixels x %ld actuators in %.2f s%s\n", static_cast<long>(g.matrix.rows()),
                static_cast<long>(g.matrix.cols()), jacobian_seconds, detector.registration ? " (registered on the detector)" : "");
    Efc<R> controller(std::move(g), std::get<R>(plan.regularization), efc_options(plan, s));
    // A calibration learns the true aberrations from the images, so the controller's model follows it.
    std::optional<ModelCalibration<LyotCoronagraph>> calibration;
    if (s.calibrate) {
        const CalibrationOptions options = calibration_options(s);
        CalibrationBasis basis = CalibrationBasis::finer_than(model.dm(), model.entrance_amplitude());
        if (detector.whole) calibration.emplace(model, std::move(basis), *detector.whole, options);
        else calibration.emplace(model, std::move(basis), options);
        config["calibration"] = {{"basis_functions", calibration->basis().size()}, {"every", plan.calibrate_every},
                                 {"optimiser_iterations", options.max_iterations}, {"weights_peak_photons", options.peak_photons}};
    }
    const auto& linearized_model = calibration ? calibration->model() : jacobian_model;
    // one plan for every re-linearisation
    ModelHooks relinearize{detector.registration ? relinearization(linearized_model, *detector.registration) : relinearization(linearized_model, dark_hole),
                           detector.registration ? model_field(linearized_model, *detector.registration) : model_field(linearized_model, dark_hole)};
    ModelCalibration<LyotCoronagraph>* calibrating = calibration ? &*calibration : nullptr;

    if (s.estimator == "perfect") {
        PerfectEstimator estimator(dark_hole);
        return run_loop(s, plan, model, detector, std::move(relinearize), instrument, estimator, controller, jacobian_seconds, calibrating);
    }
    auto probes = model_probes(model, plan, s);
    const PairwiseOptions options{.follow_dm = plan.follow_dm, .adaptive = {.enabled = s.adaptive_probes}};
    PairwiseEstimator estimator = detector.registration ? PairwiseEstimator(model, *detector.registration, std::move(probes), options)
                                                        : PairwiseEstimator(model, dark_hole, std::move(probes), options);
    controller.use_pixels(estimator.usable());
    config["flagged_pixels"] = estimator.flagged_count();
    std::printf("pair-wise probing: %d probes of %.0f nm, %ld of %ld dark-hole pixels flagged as ill-conditioned\n", plan.probes,
                plan.probe_nm, static_cast<long>(estimator.flagged_count()), static_cast<long>(dark_hole.count()));
    const Image invertibility = estimator.inverse_smallest_singular_value();
    write_fits(s.out / "invertibility.fits", invertibility, focal_header(dark_hole.grid(), s));
    plot_image(s.out / "invertibility.png", invertibility,
               {.title = "PW invertibility: 1 / smallest singular value of M", .colorbar_label = "1 / smallest singular value of M (normalised field units)",
                .min = invertibility.maxCoeff() * 1e-3, .axes = PlotAxes::of(dark_hole.grid()), .outline = dark_hole});
    return run_loop(s, plan, model, detector, std::move(relinearize), instrument, estimator, controller, jacobian_seconds, calibrating);
}

/// The loop over a band: the controller's model per sub-band at its centre, the sub-bands' Jacobians stacked and
/// weighted by their light, and pair-wise estimation per sub-band (a camera per sub-band) or over the whole band
/// (`--broadband-probes`, one camera), or the true sub-band fields.
template <class R>
json run_band_with(const Settings& s, const Plan& plan, const OpticalModel<LyotCoronagraph>& model, const OpticalModel<LyotCoronagraph>& truth,
                   const Region& dark_hole, AnyInstrument& instrument, json& config) {
    const Band& band = *instrument.band();
    const PolychromaticModel<LyotCoronagraph> believed(s.jacobian_model == "truth" ? truth : model, band);
    const std::vector<double> weights = sub_band_weights(band);
    const auto t0 = std::chrono::steady_clock::now();
    Jacobian g = band_jacobian(believed, dark_hole, model.flat_command(), weights);
    const double jacobian_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    std::printf("Jacobian: %zu sub-bands x %ld dark-hole pixels x %ld actuators in %.2f s\n", weights.size(),
                static_cast<long>(dark_hole.count()), static_cast<long>(g.matrix.cols()), jacobian_seconds);
    Efc<R> controller(std::move(g), std::get<R>(plan.regularization), efc_options(plan, s));
    // A calibration fits one set of maps through every sub-band's model to the sub-band cameras' images.
    std::optional<ModelCalibration<LyotCoronagraph>> calibration;
    if (s.calibrate) {
        const bool every_wavelength = s.calibration_sub_bands == "wavelengths";
        calibration.emplace(believed, CalibrationBasis::finer_than(model.dm(), model.entrance_amplitude()), calibration_options(s), std::nullopt,
                            every_wavelength ? SubBandFit::wavelengths : SubBandFit::centre);
        config["calibration"] = {{"basis_functions", calibration->basis().size()}, {"every", plan.calibrate_every},
                                 {"optimiser_iterations", calibration->options().max_iterations},
                                 {"weights_peak_photons", calibration->options().peak_photons}, {"cameras", calibration->camera_count()},
                                 {"sub_band_model", every_wavelength ? "every simulated wavelength in it" : "centre wavelength"}};
    }
    // one plan per sub-band for every re-linearisation, of the calibrated band when there is one
    const PolychromaticModel<LyotCoronagraph>& linearized_band = calibration ? calibration->band_model() : believed;
    const ModelHooks relinearize{band_relinearization(linearized_band, dark_hole, weights), band_model_field(linearized_band, dark_hole, weights)};
    ModelCalibration<LyotCoronagraph>* calibrating = calibration ? &*calibration : nullptr;
    // Is the simulated band sampled finely enough? The final command's dark hole with about twice the wavelengths.
    const auto sampling_check = [&](const Vector& final_command, json& result) {
        const int finer = 2 * static_cast<int>(band.sample_count()) + 1;
        const PolychromaticModel<LyotCoronagraph> fine(truth, Band::with_wavelengths(sphere::wavelength_m, s.bandwidth, s.subbands, finer));
        const double simulated = mean_normalized_intensity(instrument.true_image(final_command), dark_hole);
        const double finely = mean_normalized_intensity(fine.normalized_intensity(final_command), dark_hole);
        const double change = std::abs(finely / simulated - 1);
        result["wavelength_sampling_check"] = {{"wavelengths", band.sample_count()}, {"final_mean", simulated},
                                               {"finer_wavelengths", finer}, {"finer_final_mean", finely}, {"relative_change", change}};
        std::printf("band sampling: the final dark hole's mean is %.3e with %zu wavelengths, %.3e with %d (%.1f %% apart)%s\n", simulated,
                    band.sample_count(), finely, finer, 100 * change, change > 0.05 ? "; more --wavelengths would be closer to the band" : "");
    };
    if (s.estimator == "perfect") {
        BandPerfectEstimator estimator(dark_hole, weights);
        return run_loop(s, plan, model, Detector{dark_hole, std::nullopt, std::nullopt}, relinearize, instrument, estimator, controller,
                        jacobian_seconds, calibrating, weights, sampling_check);
    }
    auto probes = model_probes(model, plan, s);
    const PairwiseOptions options{.follow_dm = plan.follow_dm};
    const auto run = [&](auto& estimator, const PairwiseEstimator<LyotCoronagraph>& shown) {
        controller.use_pixels(estimator.usable());
        const Eigen::Index flagged = estimator.usable().size() - estimator.usable().count();
        config["flagged_pixels"] = flagged;
        std::printf("pair-wise probing %s: %d probes of %.0f nm, %ld of %ld sub-band pixels flagged as ill-conditioned\n",
                    s.broadband_probes ? "over the whole band" : "per sub-band", plan.probes, plan.probe_nm, static_cast<long>(flagged),
                    static_cast<long>(estimator.usable().size()));
        const Image invertibility = shown.inverse_smallest_singular_value();
        write_fits(s.out / "invertibility.fits", invertibility, focal_header(dark_hole.grid(), s));
        plot_image(s.out / "invertibility.png", invertibility,
                   {.title = s.broadband_probes ? "PW invertibility over the band" : "PW invertibility in the middle sub-band",
                    .colorbar_label = "1 / smallest singular value of M (normalised field units)",
                    .min = invertibility.maxCoeff() * 1e-3, .axes = PlotAxes::of(dark_hole.grid()), .outline = dark_hole});
        return run_loop(s, plan, model, Detector{dark_hole, std::nullopt, std::nullopt}, relinearize, instrument, estimator, controller,
                        jacobian_seconds, calibrating, weights, sampling_check);
    };
    if (s.broadband_probes) {
        BroadbandPairwiseEstimator estimator(believed, dark_hole, std::move(probes), options);
        return run(estimator, estimator.broadband());
    }
    BandPairwiseEstimator estimator(believed, dark_hole, std::move(probes), options);
    return run(estimator, estimator.sub_band(estimator.sub_band_count() / 2));
}

}  // namespace

int main(int argc, char** argv) {
    Settings s;
    CLI::App app{"PW + EFC dark hole on the SPHERE model (Potier et al. 2020): writes images, DM surface, "
                 "invertibility map, contrast curves and summary.json"};
    app.add_option("--preset", s.preset, "paper: the paper's settings; deep: 8 ring probes of 100 nm, Tikhonov 1e-2 schedule (over a band: "
                   "fixed, 1e-2 below 5 % and 3e-2 above; with --calibrate over 5 % or more, 1e-2, and with one DM 3e-4 below 15 % and 3e-3 "
                   "above, with 3 steps through the model and 4 corrections on the model per image), "
                   "gain 0.8, 15 iterations")
        ->check(CLI::IsMember({"paper", "deep"}))->capture_default_str();
    app.add_option("--pupil", s.pupil, "internal (circular, calibration source) or vlt (on-sky pupil)")
        ->check(CLI::IsMember({"internal", "vlt"}))->capture_default_str();
    app.add_option("--dark-hole", s.dark_hole, "half (13x31 λ/D) or full (31x31 λ/D, 800 modes)")
        ->check(CLI::IsMember({"half", "full"}))->capture_default_str();
    app.add_option("--side", s.side, "side of the star the half dark hole lies on (the paper's: bottom)")
        ->check(CLI::IsMember({"bottom", "top", "left", "right"}))->capture_default_str();
    app.add_flag("--calibrate", s.calibrate,
                 "learn the instrument: fit the model's aberrations to the loop's own images after iteration 1 and then every "
                 "--calibrate-every iterations, and re-linearise the estimator and the Jacobian on the calibrated model");
    app.add_option("--calibrate-every", s.calibrate_every, "with --calibrate: iterations between calibrations (default 3; deep preset 1, over a band of 5 % or more 2; 0: once)")
        ->check(CLI::Range(0, 1000));
    app.add_option("--calibration-iterations", s.calibration_iterations, "with --calibrate: L-BFGS iterations per calibration at most (default 100)")
        ->check(CLI::Range(1, 100000));
    app.add_option("--calibration-sub-bands", s.calibration_sub_bands,
                   "with --calibrate over a band: centre (each sub-band camera modelled at its light's mean wavelength, as the controller sees it) or "
                   "wavelengths (at every simulated wavelength in it, weighted by its light: the spectrum within the sub-band, at one "
                   "propagation per wavelength)")
        ->check(CLI::IsMember({"centre", "wavelengths"}))->capture_default_str();
    app.add_flag("--adaptive-probes", s.adaptive_probes,
                 "probe heights follow the dark hole: probe intensity about sqrt(mean x 1e-5), between 0.1 and 1 times the probe height");
    app.add_option("--estimator", s.estimator, "pairwise or perfect (the simulation's true field)")
        ->check(CLI::IsMember({"pairwise", "perfect"}))->capture_default_str();
    app.add_option("--jacobian-model", s.jacobian_model,
                   "ideal: the controller's model ignores the aberrations; truth: it knows them (a diagnostic)")
        ->check(CLI::IsMember({"ideal", "truth"}))->capture_default_str();
    app.add_option("--iterations", s.iterations, "loop iterations")->check(CLI::Range(1, 1000));
    app.add_option("--modes", s.modes, "truncated-SVD modes kept (selects truncated SVD)")->check(CLI::Range(1, 100000));
    app.add_option("--tikhonov", s.tikhonov, "Tikhonov α relative to the largest singular value (selects Tikhonov)")
        ->check(CLI::PositiveNumber);
    app.add_option("--model-steps", s.model_steps,
                   "Gauss-Newton steps through the controller's model per correction, its Jacobian held (1: the linear EFC step; "
                   "more follow the model's non-linear response, each halved until the model's cost falls; default 1, deep preset with "
                   "one DM and --calibrate over 5 % or more 3)")
        ->check(CLI::Range(1, 20));
    app.add_option("--model-iterations", s.model_iterations,
                   "corrections computed on the controller's model per image: after the first, each re-linearises at the command so "
                   "far and corrects the field the model predicts there (the estimate plus the model's change), while that "
                   "prediction falls (default 1; deep preset with one DM and --calibrate over 5 % or more 4)")
        ->check(CLI::Range(1, 20));
    app.add_option("--gain", s.gain, "loop gain")->check(CLI::Range(0.01, 2.0));
    app.add_option("--probes", s.probes, "number of actuator-poke probes")->check(CLI::Range(2, 16));
    app.add_option("--probe-layout", s.probe_layout,
                   "paper: vertical neighbours below the central obstruction (then horizontal ones); ring: pokes spread "
                   "on a ring of 14 pitches, so the unknown aberration phases under them average out")
        ->check(CLI::IsMember({"paper", "ring"}));
    app.add_option("--probe-nm", s.probe_nm, "probe height [nm of DM surface]")->check(CLI::PositiveNumber);
    app.add_option("--relinearize-every", s.relinearize_every, "re-linearise the Jacobian every n iterations (0: never)")
        ->check(CLI::Range(0, 1000));
    app.add_option("--photons", s.photons, "photons/s at the off-axis PSF peak (0: no noise)")->check(CLI::NonNegativeNumber)->capture_default_str();
    app.add_option("--exposure", s.exposure, "exposure per image [s]")->check(CLI::PositiveNumber)->capture_default_str();
    app.add_option("--read-noise", s.read_noise, "read noise [e- rms]")->check(CLI::NonNegativeNumber)->capture_default_str();
    app.add_option("--seed", s.seed, "seed of the aberrations and the noise")->capture_default_str();
    app.add_option("--max-rising", s.max_rising,
                   "after this many rising iterations in a row return to the best command and halve the gain (default 2; deep preset 3; 0: off)")
        ->check(CLI::Range(0, 1000));
    app.add_option("--bandwidth", s.bandwidth,
                   "simulated light over a band of this fraction of 1667 nm, centred on it (0: monochromatic; H3 is 0.032)")
        ->check(CLI::Range(0.0, 0.5))->capture_default_str();
    app.add_option("--wavelengths", s.wavelengths,
                   "with --bandwidth: wavelengths the simulation integrates over the band (default 2 per sub-band + 1)")
        ->check(CLI::Range(1, 1000));
    app.add_option("--subbands", s.subbands,
                   "with --bandwidth: sub-bands the controller works in, each modelled at its light's mean wavelength (1: the monochromatic "
                   "controller at 1667 nm on broadband light)")
        ->check(CLI::Range(1, 100))->capture_default_str();
    app.add_flag("--broadband-probes", s.broadband_probes,
                 "with --bandwidth: one camera over the whole band, each probe image broadband, the probe model summed over "
                 "the sub-bands (default: a camera per sub-band, pair-wise estimation in each)");
    app.add_option("--dms", s.dms,
                   "1: the HODM in the pupil; 2: and a second 41x41 DM out of the pupil (--dm2-distance-m), which corrects "
                   "amplitude too, so a full dark hole can go deep")
        ->check(CLI::Range(1, 2))->capture_default_str();
    app.add_option("--dm2-distance-m", s.dm2_distance_m,
                   "with --dms 2: the second DM's distance from the pupil plane [m]; negative: before the pupil, so the light "
                   "meets it before the HODM")
        ->check(CLI::Range(-10.0, 10.0))->capture_default_str();
    app.add_option("--beam-diameter-m", s.beam_diameter_m, "with --dms 2: the pupil's diameter on the DMs [m]")
        ->check(CLI::Range(0.001, 1.0))->capture_default_str();
    app.add_option("--dm2-weight", s.dm2_weight, "with --dms 2: the second DM's weight in EFC (its Jacobian columns scaled by it)")
        ->check(CLI::PositiveNumber)->capture_default_str();
    app.add_option("--probe-dm", s.probe_dm, "the DM the probes are applied with (2 needs --dms 2)")->check(CLI::Range(1, 2))->capture_default_str();
    app.add_option("--pupil-pixels", s.pupil_pixels, "pixels across the pupil")->check(CLI::Range(64, 1024))->capture_default_str();
    app.add_option("--out", s.out, "output folder")->capture_default_str();
    app.add_option("--bench", s.bench,
                   "simulated: the SPHERE bench in this process; files: a bench behind a file exchange (--outbox, --inbox), "
                   "e.g. examples/file_bench_simulator; its star is centred first (--centre)")
        ->check(CLI::IsMember({"simulated", "files"}))->capture_default_str();
    app.add_option("--outbox", s.outbox, "--bench files: folder the DM commands are written into");
    app.add_option("--inbox", s.inbox, "--bench files: folder the bench writes its images into");
    app.add_option("--timeout", s.timeout, "--bench files: seconds to wait for each image")->check(CLI::PositiveNumber)->capture_default_str();
    app.add_flag("--centre", s.centre,
                 "find the star's pixel, the sampling and the detector's rotation with satellite spots, and register the model on them");
    app.add_option("--offset-x", s.offset_x, "simulated bench: the star's true offset on the detector along columns, pixels (unknown to the model)")
        ->check(CLI::Range(-20.0, 20.0))->capture_default_str();
    app.add_option("--offset-y", s.offset_y, "simulated bench: the star's true offset along rows, pixels")->check(CLI::Range(-20.0, 20.0))->capture_default_str();
    app.add_option("--rotation", s.rotation_deg, "simulated bench: the detector's true rotation against the DM, degrees counter-clockwise")
        ->check(CLI::Range(-10.0, 10.0))->capture_default_str();
    app.add_flag("--remove-tip-tilt", s.remove_tip_tilt,
                 "take tip and tilt out of the true phase: the star held on the mask, as SPHERE's tip-tilt loop does (satellite "
                 "spots find the star's image, which tip and tilt would move off the mask)");
    CLI11_PARSE(app, argc, argv);

    try {
        const auto start = std::chrono::steady_clock::now();
        const Plan plan = make_plan(s);
        const bool files = s.bench == "files";
        const bool misplaced = s.offset_x != 0 || s.offset_y != 0 || s.rotation_deg != 0;
        if (files) {
            detail::require(!s.outbox.empty() && !s.inbox.empty(), "--bench files", "--outbox and --inbox folders");
            detail::require(!misplaced, "--offset-x/--offset-y/--rotation", "no detector placement with --bench files (the bench has its own)");
            detail::require(s.estimator == "pairwise" && s.jacobian_model == "ideal", "--bench files",
                            "--estimator pairwise and --jacobian-model ideal (a bench behind files keeps its truth to itself)");
            s.centre = true;
        }
        detail::require(s.estimator == "pairwise" || !(misplaced || s.centre), "--estimator perfect",
                        "a detector where the model expects it (no --offset, --rotation or --centre)");
        const bool broadband = s.bandwidth > 0;
        if (broadband) {
            detail::require(!files && !misplaced && !s.centre, "--bandwidth",
                            "the simulated bench on the model's own detector (no --bench files, --offset, --rotation or --centre)");
            detail::require(!(s.calibrate && s.broadband_probes), "--calibrate",
                            "a camera per sub-band over a band (no --broadband-probes: the calibration fits each sub-band's images)");
            detail::require(!s.adaptive_probes, "--adaptive-probes", "monochromatic light (no --bandwidth)");
            detail::require(!s.wavelengths || *s.wavelengths >= s.subbands, "--wavelengths",
                            "at least one simulated wavelength per sub-band (--subbands " + std::to_string(s.subbands) + ")", s.wavelengths.value_or(0));
            detail::require(!(s.broadband_probes && s.estimator == "perfect"), "--broadband-probes", "--estimator pairwise");
        } else {
            detail::require(s.subbands == 1 && s.wavelengths.value_or(1) == 1 && !s.broadband_probes, "--subbands/--wavelengths/--broadband-probes",
                            "--bandwidth above 0 (in monochromatic light there is one wavelength and one sub-band)");
        }
        detail::require(s.calibration_sub_bands == "centre" || (broadband && s.calibrate), "--calibration-sub-bands wavelengths",
                        "--calibrate over a band (--bandwidth above 0)");
        detail::require(s.probe_dm <= s.dms, "--probe-dm", "a DM the bench has (--dms " + std::to_string(s.dms) + ")", s.probe_dm);
        if (s.dms == 2) {
            detail::require(!files && !misplaced && !s.centre, "--dms 2",
                            "the simulated bench on the model's own detector (no --bench files, --offset, --rotation or --centre: "
                            "satellite spots and the file exchange drive one DM)");
            detail::require(s.dm2_distance_m != 0, "--dm2-distance-m", "a distance other than 0 with --dms 2 (0 is a second pupil DM)");
        } else {
            detail::require(s.dm2_distance_m == sphere::second_dm_distance_m && s.beam_diameter_m == sphere::second_dm_beam_diameter_m &&
                                s.dm2_weight == 1.0,
                            "--dm2-distance-m/--beam-diameter-m/--dm2-weight", "--dms 2");
        }
        fs::create_directories(s.out);
        const auto source = s.pupil == "vlt" ? sphere::Source::on_sky : sphere::Source::internal;
        // an out-of-pupil DM spreads light past the pupil's edge: the grid keeps it, for the longest wavelength simulated
        const int grid_pixels = s.dms == 2 ? sphere::pupil_grid_for_second_dm(s.pupil_pixels, s.dm2_distance_m, s.beam_diameter_m,
                                                                                sphere::wavelength_m * (1 + 0.5 * s.bandwidth))
                                           : 0;
        const sphere::Bench bench = sphere::bench({.source = source, .pupil_pixels = s.pupil_pixels, .pupil_grid_pixels = grid_pixels});
        const auto model = s.dms == 2 ? bench.two_dm_model(s.dm2_distance_m, s.beam_diameter_m) : bench.aplc_model();
        Aberrations aberrations = sphere::paper_aberrations(bench, s.seed);
        if (s.remove_tip_tilt) aberrations.phase = without_tip_tilt(bench.pupil_grid, bench.pupil, aberrations.phase);
        const auto truth = model.with_aberrations(aberrations);

        // The instrument: a bench behind files, the simulated bench on a detector placed as the flags say, or the
        // simulated bench on the model's own detector grid.
        NoiseOptions noise{.peak_photons_per_second = s.photons, .exposure_s = s.exposure, .read_noise_e = s.read_noise,
                           .seed = s.seed + 100};
        std::optional<FileExchangeInstrument> remote;
        std::optional<SimulatedInstrument<PlacedDetector<LyotCoronagraph>>> placed;
        std::optional<SimulatedInstrument<LyotCoronagraph>> local;
        std::optional<BroadbandInstrument<LyotCoronagraph>> over_band;
        std::optional<AnyInstrument> instrument;
        if (broadband) {
            const int wavelengths = s.wavelengths.value_or(2 * s.subbands + 1);
            over_band.emplace(PolychromaticModel<LyotCoronagraph>(truth, Band::with_wavelengths(sphere::wavelength_m, s.bandwidth, s.subbands, wavelengths)),
                              s.broadband_probes ? BandCamera::broadband : BandCamera::per_sub_band, noise);
            instrument.emplace(*over_band);
        } else if (files) {
            remote.emplace(s.outbox, s.inbox, bench.detector, FileExchangeOptions{.timeout_s = s.timeout});
            instrument.emplace(*remote);
        } else if (misplaced) {
            const DetectorPlacement p = DetectorPlacement::of(bench.detector).moved(s.offset_x, s.offset_y, s.rotation_deg * pi / 180);
            placed.emplace(on_placed_detector(truth, p, bench.detector.rows(), bench.detector.cols()), noise);
            instrument.emplace(*placed);
        } else {
            local.emplace(truth, noise);
            instrument.emplace(*local);
        }

        // The detector: the model's grid, or the one centring measures (with the model registered on it).
        const auto draw_dark_hole = [&](const FocalGrid& grid) {
            const Side side = s.side == "bottom" ? Side::bottom : s.side == "top" ? Side::top : s.side == "left" ? Side::left : Side::right;
            return s.dark_hole == "full" ? full_dark_hole(grid).minus(annulus(grid, 0.0, 2.85)) : half_dark_hole(grid, side);
        };
        json centring = nullptr;
        std::optional<Detector> detector;
        if (s.centre) {
            const SpotMeasurement m = centre_star(*instrument, model.dm(), bench.detector, s);
            const DetectorPlacement p = m.placement();
            const FocalGrid grid = p.detector_grid(bench.detector.rows(), bench.detector.cols());
            const Region dh = draw_dark_hole(grid);
            detector.emplace(Detector{dh, Registration::of(model, p, dh), std::nullopt});
            if (s.calibrate) detector->whole = Registration::of(model, p, Registration::coverable_region(model.focal_grid(), p, grid));
            centring = {{"star_offset_px", {m.centre.x - 0.5 * (grid.cols() - 1), m.centre.y - 0.5 * (grid.rows() - 1)}},
                        {"pixels_per_lambda_d", m.pixels_per_lambda_d},
                        {"model_pixels_per_lambda_d", bench.detector.pixels_per_lambda_d()},
                        {"rotation_deg", m.rotation_rad * 180 / pi},
                        {"images", instrument->images_taken()}};
        } else {
            detector.emplace(Detector{draw_dark_hole(bench.detector), std::nullopt, std::nullopt});
        }
        const Region& dark_hole = detector->dark_hole;
        json config = {{"preset", s.preset}, {"pupil", s.pupil}, {"dark_hole", s.dark_hole}, {"estimator", s.estimator},
                       {"jacobian_model", s.jacobian_model}, {"iterations", plan.iterations}, {"gain", plan.gain}, {"model_steps", plan.model_steps}, {"model_iterations", plan.model_iterations},
                       {"probes", plan.probes}, {"probe_layout", plan.probe_layout}, {"probe_nm", plan.probe_nm}, {"relinearize_every", plan.relinearize_every},
                       {"photons_per_second", s.photons}, {"exposure_s", s.exposure}, {"read_noise_e", s.read_noise},
                       {"seed", s.seed}, {"pupil_pixels", s.pupil_pixels}, {"max_rising", plan.max_rising}, {"wavelength_m", sphere::wavelength_m},
                       {"side", s.side}, {"calibrate", s.calibrate}, {"calibrate_every", plan.calibrate_every}, {"adaptive_probes", s.adaptive_probes},
                       {"follow_dm", plan.follow_dm},
                       {"dark_hole_pixels", dark_hole.count()}, {"off_axis_throughput", model.off_axis_throughput(bench.pupil)},
                       {"phase_rms_nm", sphere::ncpa_rms_m * 1e9}, {"amplitude_rms", sphere::amplitude_rms},
                       {"bench", s.bench}, {"remove_tip_tilt", s.remove_tip_tilt},
                       {"true_detector_placement", files ? json("the bench's own") : json{{"offset_px", {s.offset_x, s.offset_y}}, {"rotation_deg", s.rotation_deg}}},
                       {"centring", centring}};
        config["dms"] = json::array();
        for (std::size_t d = 0; d < model.dm_count(); ++d)
            config["dms"].push_back({{"actuators_across", model.dm(d).actuators_across()}, {"active_actuators", model.dm(d).active_actuators().size()},
                                     {"distance_m", model.dm_distance_m(d)}, {"efc_weight", d == 0 ? 1.0 : s.dm2_weight},
                                     {"surface_file", d == 0 ? "dm_surface.png" : "dm" + std::to_string(d + 1) + "_surface.png"}});
        config["probe_dm"] = s.probe_dm;
        if (s.dms == 2) config["beam_diameter_m"] = s.beam_diameter_m, config["pupil_grid_pixels"] = bench.pupil_grid.size();
        if (broadband) {
            json sub_bands = json::array();
            for (const SubBand& sub : instrument->band()->sub_bands()) {
                json wavelengths = json::array();
                for (const SpectralSample& sample : sub.samples) wavelengths.push_back(sample.wavelength_m);
                sub_bands.push_back({{"center_m", sub.center_m}, {"light_fraction", sub.weight()}, {"wavelengths_m", wavelengths}});
            }
            config["band"] = {{"center_m", sphere::wavelength_m}, {"fractional_width", s.bandwidth},
                              {"bandwidth_nm", s.bandwidth * sphere::wavelength_m * 1e9}, {"spectrum", "flat (equal photons per unit wavelength)"},
                              {"wavelengths", instrument->band()->sample_count()}, {"subbands", s.subbands},
                              {"estimator_mode", s.estimator == "perfect" ? "perfect" : s.broadband_probes ? "broadband" : "per_subband"},
                              {"sub_bands", sub_bands}};
        } else {
            config["band"] = {{"center_m", sphere::wavelength_m}, {"fractional_width", 0.0}, {"wavelengths", 1}, {"subbands", 1}};
        }
        std::printf("SPHERE %s source, %s dark hole (%ld pixels), %s estimation, preset %s, %s bench\n", s.pupil.c_str(), s.dark_hole.c_str(),
                    static_cast<long>(dark_hole.count()), s.estimator.c_str(), s.preset.c_str(), s.bench.c_str());
        if (s.dms == 2)
            std::printf("two DMs: the HODM in the pupil and a 41x41 DM %.0f mm from it on a %.0f mm beam (pupil grid %d pixels for %d across)\n",
                        s.dm2_distance_m * 1e3, s.beam_diameter_m * 1e3, bench.pupil_grid.size(), s.pupil_pixels);
        json result;
        if (std::holds_alternative<TruncatedSvd>(plan.regularization)) {
            config["regularization"] = {{"kind", "truncated_svd"}, {"modes", std::get<TruncatedSvd>(plan.regularization).modes}};
            result = broadband ? run_band_with<TruncatedSvd>(s, plan, model, truth, dark_hole, *instrument, config)
                               : run_with<TruncatedSvd>(s, plan, model, truth, *detector, *instrument, config);
        } else {
            config["regularization"] = {{"kind", "tikhonov"}, {"alpha", std::get<Tikhonov>(plan.regularization).alpha},
                                        {"alpha_scale", "relative to the largest singular value"},
                                        {"schedule", plan.schedule ? "halved per iteration down to alpha/4, bumped back every 5th iteration" : "fixed"}};
            result = broadband ? run_band_with<Tikhonov>(s, plan, model, truth, dark_hole, *instrument, config)
                               : run_with<Tikhonov>(s, plan, model, truth, *detector, *instrument, config);
        }
        if (remote) remote->stop_bench();
        result["configuration"] = config;
        result["total_seconds"] = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
        write_text_file(s.out / "summary.json", result.dump(2) + "\n");
        std::printf("mean normalised intensity in the dark hole: %.3e before, %.3e after; %.1f s in all\n",
                    result["initial_mean_normalized_intensity"].get<double>(), result["final_mean_normalized_intensity"].get<double>(),
                    result["total_seconds"].get<double>());
        std::printf("results in %s: summary.json, initial_image.png, final_image.png, contrast_curves.png, dm_surface.png%s%s\n",
                    s.out.c_str(), s.dms == 2 ? ", dm2_surface.png" : "", s.estimator == "pairwise" ? ", invertibility.png (and FITS files)" : " (and FITS files)");
    } catch (const darkhole::Error& e) {
        std::fprintf(stderr, "sphere_dark_hole: %s\n", e.what());
        return 1;
    }
}
