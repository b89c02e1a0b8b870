// The on-sky prediction of Potier et al. 2020 (Fig. 4 and 5): PW + EFC corrects the NCPA and amplitude
// aberrations in a half dark hole without turbulence, then long exposures behind SAXO and SAXO+ show what that
// correction is worth on the sky, with the AO residuals of each system. The correction is the experiment of a shipped
// configuration (the deep preset or the paper's) on the VLT pupil, run by the experiment room as `darkhole run` runs it.

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <sstream>

#include "darkhole/darkhole.hpp"
#include "darkhole/experiment/experiment.hpp"
#include "darkhole/io/io.hpp"
#include "darkhole/sim/ao_residuals.hpp"

namespace fs = std::filesystem;
using json = nlohmann::json;
using namespace darkhole;

namespace {

struct Settings {
    int screens = 1000;
    int iterations = 9;
    int pupil_pixels = 256;
    std::uint64_t seed = 1;
    int threads = 2;
    std::string preset = "deep";
    fs::path config;
    std::vector<std::string> overrides;
    Atmosphere atmosphere = sphere::paper_atmosphere();
    AoSystem saxo = sphere::saxo(), saxo_plus = sphere::saxo_plus();
    fs::path out = "out/sphere_on_sky";
};

double seconds_since(std::chrono::steady_clock::time_point t0) {
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

/// The mean of `image` over the dark hole's pixels in each annulus of `curve` (the AO-halo prediction).
std::vector<double> annulus_means(const Image& image, const Region& dark_hole, const ContrastCurve& curve) {
    const ContrastCurve c = contrast_curve(image, dark_hole);
    std::vector<double> out;
    for (double s : curve.separation_lambda_d) {
        double value = std::numeric_limits<double>::quiet_NaN();
        for (std::size_t i = 0; i < c.separation_lambda_d.size(); ++i)
            if (std::abs(c.separation_lambda_d[i] - s) < 1e-9) value = c.mean[i];
        out.push_back(value);
    }
    return out;
}

/// min and mean over the annuli with centres in [from, to] of a / b.
std::pair<double, double> ratio_over(const ContrastCurve& curve, const std::vector<double>& a, const std::vector<double>& b, double from,
                                     double to) {
    double lowest = std::numeric_limits<double>::infinity(), sum = 0;
    int n = 0;
    for (std::size_t i = 0; i < curve.separation_lambda_d.size(); ++i) {
        const double s = curve.separation_lambda_d[i];
        if (s < from || s > to) continue;
        lowest = std::min(lowest, a[i] / b[i]);
        sum += a[i] / b[i];
        ++n;
    }
    return {lowest, n ? sum / n : std::numeric_limits<double>::quiet_NaN()};
}

}  // namespace

int main(int argc, char** argv) {
    Settings s;
    CLI::App app{"PW + EFC on the sky: SAXO and SAXO+ long exposures with and without the dark-hole correction "
                 "(Potier et al. 2020, Fig. 4 and 5)"};
    app.add_option("--screens", s.screens, "AO-residual phase screens averaged per long exposure")->check(CLI::Range(2, 1000000));
    app.add_option("--iterations", s.iterations, "PW + EFC iterations without turbulence")->check(CLI::Range(1, 100));
    app.add_option("--pupil-pixels", s.pupil_pixels, "pupil sampling (pixels across D)")->check(CLI::Range(64, 1024));
    app.add_option("--seed", s.seed, "seed of the aberrations and of the phase screens");
    app.add_option("--preset", s.preset,
                   "deep: examples/configs/sphere_deep.toml (8 ring probes of 100 nm, Tikhonov 1e-2 relaxed and bumped, gain 0.8); "
                   "paper: sphere_paper.toml (the paper's two 400 nm probes, 700 modes, gain 0.5); both on the VLT pupil")
        ->check(CLI::IsMember({"deep", "paper"}))
        ->capture_default_str();
    app.add_option("--config", s.config, "the correction's configuration instead of the preset's (one wavelength, one DM, the APLC)")
        ->check(CLI::ExistingFile)
        ->excludes("--preset");
    app.add_option("--set", s.overrides, "override a key of the correction's configuration (TOML value), as darkhole run --set; repeatable");
    app.add_option("--threads", s.threads, "threads")->check(CLI::Range(1, 256));
    // Every preset value of the atmosphere and of both AO systems can be changed from here.
    app.add_option("--seeing", s.atmosphere.seeing_arcsec, "seeing at 500 nm, arcsec")->capture_default_str();
    app.add_option("--outer-scale", s.atmosphere.outer_scale_m, "outer scale, m")->capture_default_str();
    double wind = s.atmosphere.layers.front().wind_speed_m_s;
    app.add_option("--wind", wind, "wind speed of every layer, m/s")->capture_default_str();
    for (auto [prefix, ao] : {std::pair<std::string, AoSystem*>{"saxo", &s.saxo}, {"saxo-plus", &s.saxo_plus}}) {
        app.add_option("--" + prefix + "-actuators", ao->actuators_across, "actuators across the pupil")->capture_default_str();
        app.add_option("--" + prefix + "-frequency", ao->loop_frequency_hz, "loop rate, Hz")->capture_default_str();
        app.add_option("--" + prefix + "-delay", ao->delay_frames, "loop delay, frames")->capture_default_str();
        app.add_option("--" + prefix + "-gain", ao->gain, "loop gain")->capture_default_str();
        app.add_option("--" + prefix + "-aliasing", ao->aliasing_factor, "Shack–Hartmann aliasing factor (0: none)")
            ->capture_default_str();
        app.add_option("--" + prefix + "-wfs-wavelength", ao->wfs_wavelength_m, "WFS wavelength, m")->capture_default_str();
    }
    app.add_option("--out", s.out, "output folder");
    CLI11_PARSE(app, argc, argv);
    for (auto& layer : s.atmosphere.layers) layer.wind_speed_m_s = wind;

    try {
        set_threads(s.threads);
        const auto t0 = std::chrono::steady_clock::now();
        // 1. The correction, without turbulence: the preset's experiment on the VLT pupil, the flags' overrides after it.
        const fs::path config = !s.config.empty() ? s.config
                                                  : fs::path(DARKHOLE_CONFIGS_DIR) / (s.preset == "deep" ? "sphere_deep.toml" : "sphere_paper.toml");
        std::vector<std::string> overrides = {"pupil.kind=\"vlt\"", "optics.pupil_pixels=" + std::to_string(s.pupil_pixels),
                                              "control.iterations=" + std::to_string(s.iterations), "aberrations.seed=" + std::to_string(s.seed)};
        overrides.insert(overrides.end(), s.overrides.begin(), s.overrides.end());
        const ExperimentSpec spec = spec_from_toml(ConfigFile(config, overrides));
        if (spec.fpm_kind != "opaque_disk" || spec.broadband() || spec.dms.size() > 1 || spec.instrument.files())
            detail::fail<ConfigError>("--config " + config.string(), "a simulated experiment in one wavelength with one DM and the APLC (the long exposures model "
                                                       "no other)");
        const auto model = spec.model<LyotCoronagraph>();
        const auto truth = model.with_aberrations(spec.truth_aberrations);
        const Region& dark_hole = spec.dark_hole;
        const double mas = spec.angular_scale().mas_per_lambda_d();
        const ExperimentResult result = run_experiment(spec, {.out = s.out / "correction", .checkpoint = false});
        const Vector correction = result.records.back().command;
        const double before = mean_normalized_intensity(truth.normalized_intensity(model.flat_command()), dark_hole);
        const double after = mean_normalized_intensity(truth.normalized_intensity(correction), dark_hole);
        std::printf("PW + EFC without turbulence (%s), %d iterations: mean normalised intensity %.3e -> %.3e (%.1f s; its images in %s)\n",
                    config.filename().c_str(), spec.control.iterations, before, after, seconds_since(t0), (s.out / "correction").c_str());

        // 2. Long exposures through each AO system's residuals, the same screens with and without the correction.
        struct System {
            std::string name, label;
            AoSystem ao;
        };
        const std::vector<System> systems = {{"saxo", "SAXO", s.saxo}, {"saxo_plus", "SAXO+", s.saxo_plus}};
        fs::create_directories(s.out);
        const FitsHeader header = {{"WAVELEN", spec.wavelength_m, "wavelength [m]"},
                                   {"PIXLAMD", spec.detector.pixels_per_lambda_d(), "detector pixels per lambda/D"},
                                   {"NORMALIZ", std::string("peak of off-axis PSF"), "image / off-axis PSF peak (no FPM)"},
                                   {"NSCREENS", static_cast<double>(s.screens), "AO-residual screens averaged"}};
        std::map<std::string, ContrastCurve> curves;
        std::map<std::string, std::vector<double>> halos;
        json systems_json = json::object();
        for (const auto& system : systems) {
            const auto t1 = std::chrono::steady_clock::now();
            const AoResidualPsd psd(s.atmosphere, system.ao, spec.diameter_m, spec.wavelength_m);
            const PhaseScreens screens(truth.pupil_grid(), psd, s.seed + 100);
            const auto images = long_exposures(truth, {model.flat_command(), correction}, screens, s.screens);
            const Image halo = ao_halo(truth, psd);
            const double variance = screens.variance();
            for (int corrected = 0; corrected < 2; ++corrected) {
                const std::string name = system.name + (corrected ? "_corrected" : "_uncorrected");
                const std::string title = system.label + (corrected ? ", PW + EFC correction" : ", no correction") + " (" +
                                          std::to_string(s.screens) + " screens)";
                write_fits(s.out / (name + ".fits"), images[corrected], header);
                plot_image(s.out / (name + ".png"), images[corrected],
                           {.title = title, .colorbar_label = "normalised intensity (off-axis PSF peak = 1)", .min = 1e-9,
                            .max = 1e-3, .axes = PlotAxes::of(spec.detector), .outline = dark_hole});
                curves[name] = contrast_curve(images[corrected], dark_hole);
            }
            halos[system.name] = annulus_means(halo, dark_hole, curves[system.name + "_uncorrected"]);
            systems_json[system.name] = {{"actuators_across", system.ao.actuators_across},
                                         {"sensor", system.ao.sensor == WavefrontSensor::pyramid ? "pyramid" : "shack_hartmann"},
                                         {"aliasing_factor", system.ao.aliasing_factor},
                                         {"loop_frequency_hz", system.ao.loop_frequency_hz},
                                         {"delay_frames", system.ao.delay_frames},
                                         {"gain", system.ao.gain},
                                         {"wfs_wavelength_m", system.ao.wfs_wavelength_m},
                                         {"residual_variance_rad2", variance},
                                         {"strehl_estimate", std::exp(-variance)},
                                         {"seconds", seconds_since(t1)},
                                         {"mean_uncorrected", mean_normalized_intensity(images[0], dark_hole)},
                                         {"mean_corrected", mean_normalized_intensity(images[1], dark_hole)},
                                         {"mean_ao_halo", mean_normalized_intensity(halo, dark_hole)}};
            std::printf("%-6s residual variance %.3f rad² at H3; long exposures of %d screens in %.1f s: mean %.3e without, %.3e with the "
                        "correction (AO halo %.3e)\n",
                        system.label.c_str(), variance, s.screens, seconds_since(t1), mean_normalized_intensity(images[0], dark_hole),
                        mean_normalized_intensity(images[1], dark_hole), mean_normalized_intensity(halo, dark_hole));
        }

        // 3. The 1σ contrast curves (Fig. 5), their CSV and the checks of the paper's findings.
        const ContrastCurve& reference = curves["saxo_uncorrected"];
        const std::vector<std::string> names = {"saxo_uncorrected", "saxo_corrected", "saxo_plus_uncorrected", "saxo_plus_corrected"};
        std::ostringstream csv;
        csv << "separation_lambda_d,separation_mas";
        for (const auto& n : names) csv << ',' << n << "_sigma";
        csv << ",saxo_corrected_mean,saxo_ao_halo_mean,saxo_plus_ao_halo_mean\n";
        for (std::size_t i = 0; i < reference.separation_lambda_d.size(); ++i) {
            csv << reference.separation_lambda_d[i] << ',' << reference.separation_lambda_d[i] * mas;
            for (const auto& n : names) csv << ',' << curves[n].sigma[i];
            csv << ',' << curves["saxo_corrected"].mean[i] << ',' << halos["saxo"][i] << ',' << halos["saxo_plus"][i] << '\n';
        }
        write_text_file(s.out / "contrast_curves.csv", csv.str());
        CurvePlot plot{.title = "1σ contrast in the half dark hole, " + std::to_string(s.screens) + " AO-residual screens",
                       .x_label = "separation (λ/D)",
                       .y_label = "1σ normalised intensity"};
        const std::map<std::string, std::string> labels = {{"saxo_uncorrected", "SAXO, no correction"},
                                                           {"saxo_corrected", "SAXO, PW + EFC"},
                                                           {"saxo_plus_uncorrected", "SAXO+, no correction"},
                                                           {"saxo_plus_corrected", "SAXO+, PW + EFC"}};
        for (const auto& n : names) plot.curves.push_back({labels.at(n), curves[n].separation_lambda_d, curves[n].sigma});
        plot.curves.push_back({"SAXO AO halo (PSD, mean)", reference.separation_lambda_d, halos["saxo"], true});
        plot.curves.push_back({"SAXO+ AO halo (PSD, mean)", reference.separation_lambda_d, halos["saxo_plus"], true});
        plot_curves(s.out / "contrast_curves.png", plot);

        const auto [uncorrected_min, uncorrected_mean] =
            ratio_over(reference, curves["saxo_uncorrected"].sigma, curves["saxo_plus_uncorrected"].sigma, 3.0, 16.0);
        const auto [gain_min, gain_mean] = ratio_over(reference, curves["saxo_uncorrected"].sigma, curves["saxo_plus_corrected"].sigma, 3.0, 16.0);
        const auto [halo_min, halo_mean] = ratio_over(reference, curves["saxo_corrected"].mean, halos["saxo"], 3.0, 16.0);
        json summary = {
            {"settings", {{"screens", s.screens}, {"iterations", s.iterations}, {"preset", s.config.empty() ? s.preset : "none"}, {"config", config.string()}, {"config_hash", spec.config_hash},
                          {"seeing_arcsec", s.atmosphere.seeing_arcsec}, {"outer_scale_m", s.atmosphere.outer_scale_m}, {"wind_m_s", wind}, {"pupil_pixels", s.pupil_pixels}, {"seed", s.seed}, {"threads", s.threads}}},
            {"correction", {{"mean_before", before}, {"mean_after", after}}},
            {"systems", systems_json},
            {"checks_3_to_16_lambda_d",
             {{"uncorrected_saxo_over_saxo_plus_sigma", {{"min", uncorrected_min}, {"mean", uncorrected_mean}}},
              {"uncorrected_saxo_over_corrected_saxo_plus_sigma", {{"min", gain_min}, {"mean", gain_mean}}},
              {"corrected_saxo_mean_over_saxo_ao_halo_mean", {{"min", halo_min}, {"mean", halo_mean}}}}},
            {"curves", json::object()},
            {"seconds", seconds_since(t0)}};
        summary["curves"]["separation_lambda_d"] = reference.separation_lambda_d;
        for (const auto& n : names) summary["curves"][n + "_sigma"] = curves[n].sigma;
        summary["curves"]["saxo_ao_halo"] = halos["saxo"];
        summary["curves"]["saxo_plus_ao_halo"] = halos["saxo_plus"];
        write_text_file(s.out / "summary.json", summary.dump(2) + "\n");
        std::printf("between 3 and 16 λ/D: uncorrected SAXO / SAXO+ 1σ = %.2f (mean; min %.2f); uncorrected SAXO / corrected SAXO+ = "
                    "%.1f (mean; min %.1f); mean intensity of corrected SAXO / SAXO AO halo = %.2f (mean; min %.2f)\n",
                    uncorrected_mean, uncorrected_min, gain_mean, gain_min, halo_mean, halo_min);
        std::printf("results in %s: summary.json, contrast_curves.csv, contrast_curves.png, and {saxo,saxo_plus}_{uncorrected,corrected} "
                    ".fits/.png (%.1f s in all)\n",
                    s.out.c_str(), seconds_since(t0));
    } catch (const Error& e) {
        std::fprintf(stderr, "sphere_on_sky: %s\n", e.what());
        return 1;
    }
    return 0;
}
