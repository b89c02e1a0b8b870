// custom_bench: a laboratory bench unlike SPHERE, assembled from the library's parts in this file: a clear circular
// pupil, a vortex (or four-quadrant, or this file's own sampled-mask) coronagraph, a Lyot stop, a 32 × 32 DM with
// the Boston Micromachines Kilo-DM's geometry, 650 nm light, aberrations the model does not know, pair-wise probing
// and EFC. It writes summary.json, the initial and final images (FITS, PNG), the image cube, the DM surface and
// contrast curves. docs/building_your_own_bench.md walks through it.

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <optional>
#include <sstream>
#include <string>

#include "darkhole/darkhole.hpp"
#include "darkhole/io/io.hpp"

namespace fs = std::filesystem;
using darkhole::Complex;
using darkhole::Field;
using darkhole::Image;
using json = nlohmann::json;

namespace {

/// The bench's own coronagraph policy: a focal-plane mask known only as samples, e.g. a measured mask or one
/// designed elsewhere, read from a FITS file (plane 1 the phase in radians, an optional plane 2 the amplitude
/// transmission, keyword PIXPERLD its samples per λ/D, the axis on the centre of an odd square array). Beyond the
/// array the mask is clear. The Lyot-plane field is the Babinet form E − B⁻¹[(1 − t)·B[E]], B the MFT to the mask's
/// samples: two small transforms. It satisfies `darkhole::Coronagraph` and nothing else, so the Jacobian takes the
/// general path (one propagation per actuator, over threads).
class SampledMaskCoronagraph {
public:
    SampledMaskCoronagraph(const darkhole::PupilGrid& pupil, const darkhole::FocalGrid& detector, const fs::path& mask_file,
                           const Image& lyot_stop)
        : pupil_(pupil), detector_(detector), lyot_stop_(darkhole::transmission_map(lyot_stop, pupil, "lyot_stop")),
          to_detector_(pupil, detector), mask_grid_(1.0, 1), to_mask_(pupil, mask_grid_) {
        const darkhole::FitsData data = darkhole::read_fits(mask_file);
        const std::string name = "custom mask " + mask_file.string();
        const auto check = [&](bool ok, const std::string& what) {
            if (!ok) throw darkhole::Error("darkhole: " + name + ": expected " + what);
        };
        check(data.planes.size() == 1 || data.planes.size() == 2, "1 plane (phase) or 2 (phase, amplitude)");
        const Image& phase = data.planes[0];
        check(phase.rows() == phase.cols() && phase.rows() % 2 == 1, "an odd square array (the axis on its centre pixel)");
        check(phase.allFinite(), "finite phases");
        const Image amplitude = data.planes.size() == 2 ? data.planes[1] : Image::Ones(phase.rows(), phase.cols());
        check(amplitude.rows() == phase.rows() && amplitude.cols() == phase.cols(), "an amplitude plane the size of the phase plane");
        check(amplitude.allFinite() && (amplitude >= 0).all() && (amplitude <= 1).all(), "amplitudes in [0, 1]");
        const double pixels_per_lambda_d = data.number("PIXPERLD");
        check(std::isfinite(pixels_per_lambda_d) && pixels_per_lambda_d >= 1, "PIXPERLD of at least 1 sample per λ/D");
        mask_grid_ = darkhole::FocalGrid(pixels_per_lambda_d, static_cast<int>(phase.rows()));
        to_mask_ = darkhole::Mft(pupil, mask_grid_);
        blocked_ = 1.0 - amplitude * (Complex(0, 1) * phase.cast<Complex>()).exp();
    }

    [[nodiscard]] const darkhole::PupilGrid& pupil_grid() const { return pupil_; }
    [[nodiscard]] const darkhole::FocalGrid& focal_grid() const { return detector_; }
    [[nodiscard]] const Image& lyot_stop() const { return lyot_stop_; }
    [[nodiscard]] Field lyot_plane_field(const Field& entrance) const {
        return entrance - to_mask_.inverse(blocked_ * to_mask_.forward(entrance));
    }
    [[nodiscard]] Field detector_field(const Field& entrance) const {
        return to_detector_.forward(lyot_plane_field(entrance) * lyot_stop_);
    }
    [[nodiscard]] Field off_axis_field(const Field& entrance) const { return to_detector_.forward(entrance * lyot_stop_); }

private:
    darkhole::PupilGrid pupil_;
    darkhole::FocalGrid detector_;
    Image lyot_stop_;
    darkhole::Mft to_detector_;
    darkhole::FocalGrid mask_grid_;
    darkhole::Mft to_mask_;
    Field blocked_;
};
static_assert(darkhole::Coronagraph<SampledMaskCoronagraph>);

/// Writes a Roddier & Roddier (1997) phase dot: a π phase disk of 0.53 λ/D radius, grey at its edge, in the file
/// format `SampledMaskCoronagraph` reads.
void write_phase_dot(const fs::path& path) {
    const darkhole::OpaqueDisk dot(0.53, 16.0);  // its grey-edged area on an odd grid centred on the axis
    darkhole::write_fits(path, Image(darkhole::pi * dot.area()),
                         {{"PIXPERLD", dot.pixels_per_lambda_d(), "mask samples per lambda/D"},
                          {"BUNIT", std::string("rad"), "phase of a Roddier & Roddier phase dot"}});
}

struct Settings {
    std::string coronagraph = "vortex";
    int charge = 2;
    std::string aberrations = "default";
    int iterations = 20;
    fs::path out = "custom_bench_out";
    int pupil_pixels = 128;
    double wavelength_nm = 650;
    double probe_nm = 5;
    std::string custom_mask;
};

/// The bench's pieces, none from `darkhole::sphere`.
struct Bench {
    darkhole::PupilGrid grid;
    darkhole::FocalGrid camera;
    Image pupil, lyot_stop;
    darkhole::DmGeometry dm;
    darkhole::Region dark_hole;
};

Bench make_bench(const Settings& s) {
    const darkhole::PupilGrid grid(s.pupil_pixels, 0.009);  // the beam is 9 mm across on the DM
    // Kilo-DM: 32 × 32 actuators at 300 µm; the 9 mm beam spans 30 pitches, so the DM controls to 15 λ/D (its four
    // corner actuators, absent on the real device, lie outside the beam and are never active)
    const darkhole::DmGeometry kilo_dm{.actuators_across = 32, .pitch = 1.0 / 30, .coupling = 0.15};
    const darkhole::FocalGrid camera(3.0, 108);  // ±18 λ/D at 3 pixels per λ/D
    return {grid, camera, darkhole::circular_aperture(grid, 1.0), darkhole::circular_aperture(grid, 0.95), kilo_dm,
            darkhole::half_annulus(camera, 3.0, 13.0, darkhole::Side::right)};
}

/// 20 nm rms phase (power law f⁻²) and 3 % rms amplitude: what a polished laboratory bench keeps.
darkhole::Aberrations bench_aberrations(const Bench& b, const Settings& s) {
    if (s.aberrations == "none") return {};
    return {.log_amplitude = darkhole::amplitude_aberration(b.grid, b.pupil, 0.03, {.seed = 12}),
            .phase = darkhole::phase_aberration(b.grid, b.pupil, 20e-9, s.wavelength_nm * 1e-9, {.seed = 11})};
}

void write_image(const fs::path& dir, const std::string& name, const std::string& title, const Image& image, const Bench& b) {
    darkhole::write_fits(dir / (name + ".fits"), image, {{"PIXPERLD", b.camera.pixels_per_lambda_d(), "pixels per lambda/D"},
                                                         {"NORMALIZ", std::string("peak of off-axis PSF"), "image / off-axis peak"}});
    darkhole::plot_image(dir / (name + ".png"), image,
                         {.title = title, .colorbar_label = "normalised intensity (off-axis PSF peak = 1)", .min = 1e-11, .max = 1e-3,
                          .axes = darkhole::PlotAxes::of(b.camera), .outline = b.dark_hole});
}

/// Mean normalised intensity from 3 to 15 λ/D all around, and the same off the axes (|x|, |y| ≥ 1 λ/D), where the
/// four-quadrant mask's boundaries lie.
json annulus_means(const Image& image, const Bench& b) {
    const darkhole::Region ring = darkhole::annulus(b.camera, 3.0, 15.0);
    const darkhole::Region off_axes =
        ring.minus(darkhole::rectangle(b.camera, -1, 1, -20, 20)).minus(darkhole::rectangle(b.camera, -20, 20, -1, 1));
    return {{"mean_normalized_intensity", darkhole::mean_normalized_intensity(image, ring)},
            {"mean_normalized_intensity_off_axes", darkhole::mean_normalized_intensity(image, off_axes)}};
}

template <darkhole::Coronagraph C>
json run(const Settings& s, const Bench& b, const C& coronagraph, const std::string& label) {
    using namespace darkhole;
    const double wavelength_m = s.wavelength_nm * 1e-9;
    const OpticalModel<C> model(coronagraph, b.pupil, DeformableMirror(b.grid, b.dm), wavelength_m);
    SimulatedInstrument<C> instrument(model.with_aberrations(bench_aberrations(b, s)));
    json result = {{"coronagraph", label}, {"wavelength_nm", s.wavelength_nm}, {"pupil_pixels", s.pupil_pixels},
                   {"aberrations", s.aberrations}, {"iterations_requested", s.iterations},
                   {"dm", {{"actuators_across", b.dm.actuators_across}, {"active_actuators", model.dm().active_actuators().size()}}},
                   {"dark_hole", {{"shape", "half annulus, 3 to 13 lambda/D, x > 0"}, {"pixels", b.dark_hole.count()}}}};
    std::vector<Image> images;
    json iterations = json::array();
    const auto record = [&](int iteration, const Image& image, double seconds) {
        const double mean = mean_normalized_intensity(image, b.dark_hole);
        std::printf("iteration %2d  mean normalised intensity in the dark hole %.3e  (%.2f s)\n", iteration, mean, seconds);
        std::fflush(stdout);
        iterations.push_back({{"iteration", iteration}, {"mean_normalized_intensity", mean}, {"seconds", seconds}});
        images.push_back(image);
    };
    Vector final_command = model.flat_command();
    if (s.iterations == 0) {
        record(0, instrument.image(final_command), 0.0);
    } else {
        const auto t0 = std::chrono::steady_clock::now();
        Jacobian g = jacobian(model, b.dark_hole, model.flat_command());
        result["jacobian_seconds"] = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
        std::printf("Jacobian: %ld dark-hole pixels x %ld actuators in %.2f s\n", static_cast<long>(g.matrix.rows()),
                    static_cast<long>(g.matrix.cols()), result["jacobian_seconds"].get<double>());
        Efc<Tikhonov> controller(std::move(g), Tikhonov{1e-2}, {.gain = 0.8});
        PairwiseEstimator<C> estimator(model, b.dark_hole, probes_on_ring(model.dm(), 4, 9.0, s.probe_nm * 1e-9));
        controller.use_pixels(estimator.usable());
        LoopOptions<Tikhonov> options{.iterations = s.iterations, .max_rising_iterations = 2};
        options.regularization = RelaxAndBump{.alpha0 = 1e-2};
        const auto records = run_dark_hole_loop(instrument, estimator, controller, model.flat_command(), options,
                                                [&](const IterationRecord& r) { record(r.iteration, r.image, r.seconds); });
        final_command = records.back().command;
        result["flagged_pixels"] = estimator.flagged_count();
    }
    const fs::path& dir = s.out;
    write_image(dir, "initial_image", "Before correction (" + label + ")", images.front(), b);
    write_image(dir, "final_image", "After " + std::to_string(images.size() - 1) + " iterations of PW+EFC (" + label + ")", images.back(), b);
    write_fits(dir / "images.fits", images, {{"CUBEAXIS", std::string("iteration (0 = before correction)"), ""}});
    const Image surface_nm = model.dm().surface(final_command) * 1e9;
    write_fits(dir / "dm_surface.fits", surface_nm, {{"BUNIT", std::string("nm"), "DM surface height"}});
    plot_image(dir / "dm_surface.png", surface_nm,
               {.title = "Kilo-DM surface after correction", .colorbar_label = "surface [nm]", .log_scale = false,
                .axes = PlotAxes::of(b.grid)});
    std::ostringstream csv;
    csv << "iteration,separation_lambda_d,sigma,mean,pixels\n";
    CurvePlot plot{.title = "1σ contrast in the dark hole (" + label + ")", .x_label = "separation [λ/D]", .y_label = "1σ normalised intensity"};
    for (std::size_t i = 0; i < images.size(); ++i) {
        const ContrastCurve curve = contrast_curve(images[i], b.dark_hole);
        for (std::size_t k = 0; k < curve.sigma.size(); ++k)
            csv << i << ',' << curve.separation_lambda_d[k] << ',' << curve.sigma[k] << ',' << curve.mean[k] << ',' << curve.pixels[k] << '\n';
        plot.curves.push_back({i == 0 ? "before correction" : "iteration " + std::to_string(i), curve.separation_lambda_d, curve.sigma, i == 0});
    }
    write_text_file(dir / "contrast_curves.csv", csv.str());
    plot_curves(dir / "contrast_curves.png", plot);

    double best = iterations.front()["mean_normalized_intensity"];
    for (const auto& it : iterations) best = std::min(best, it["mean_normalized_intensity"].get<double>());
    result["iterations"] = iterations;
    result["initial_mean_normalized_intensity"] = iterations.front()["mean_normalized_intensity"];
    result["final_mean_normalized_intensity"] = iterations.back()["mean_normalized_intensity"];
    result["best_mean_normalized_intensity"] = best;
    result["annulus_3_to_15_lambda_d"] = {{"initial", annulus_means(images.front(), b)}, {"final", annulus_means(images.back(), b)}};
    return result;
}

}  // namespace

int main(int argc, char** argv) {
    Settings s;
    CLI::App app{"A laboratory bench built from darkhole's parts: clear pupil, vortex / four-quadrant / own coronagraph, Kilo-DM, "
                 "pair-wise probing and EFC; writes summary.json, images, the DM surface and contrast curves"};
    app.add_option("--coronagraph", s.coronagraph, "vortex, fqpm (four-quadrant phase mask) or custom (this file's sampled-mask policy)")
        ->check(CLI::IsMember({"vortex", "fqpm", "custom"}));
    app.add_option("--charge", s.charge, "the vortex's topological charge")->check(CLI::Range(-64, 64));
    app.add_option("--aberrations", s.aberrations, "default: 20 nm rms phase and 3 % rms amplitude the model does not know; none")
        ->check(CLI::IsMember({"none", "default"}));
    app.add_option("--iterations", s.iterations, "PW+EFC iterations (0: the coronagraphic image alone)")->check(CLI::Range(0, 200));
    app.add_option("--out", s.out, "output folder");
    app.add_option("--pupil-pixels", s.pupil_pixels, "samples across the pupil")->check(CLI::Range(64, 1024));
    app.add_option("--probe-nm", s.probe_nm, "pair-wise probe height [nm of DM surface]")->check(CLI::PositiveNumber);
    app.add_option("--custom-mask", s.custom_mask,
                   "with --coronagraph custom: the mask's FITS file (phase [rad], optional amplitude plane, PIXPERLD); default: "
                   "a Roddier phase dot written to the output folder")
        ->check(CLI::ExistingFile);
    CLI11_PARSE(app, argc, argv);
    try {
        if (s.coronagraph != "vortex" && app.count("--charge") > 0)
            throw darkhole::Error("darkhole: --charge: expected only with --coronagraph vortex, got --coronagraph " + s.coronagraph);
        if (s.coronagraph != "custom" && !s.custom_mask.empty())
            throw darkhole::Error("darkhole: --custom-mask: expected only with --coronagraph custom, got --coronagraph " + s.coronagraph);
        const Bench b = make_bench(s);
        // the optics are built (a user's mask file read) before anything is written: bad input leaves no output folder.
        // Both of the library's phase masks are one policy type (`AnyPhaseMask`), so the loop is compiled twice, not thrice.
        using PhaseMask = darkhole::PhaseMaskCoronagraph<darkhole::AnyPhaseMask>;
        std::optional<PhaseMask> phase_mask;
        std::optional<SampledMaskCoronagraph> own;
        if (s.coronagraph == "vortex") phase_mask.emplace(b.grid, b.camera, darkhole::VortexMask(s.charge), b.lyot_stop);
        if (s.coronagraph == "fqpm") phase_mask.emplace(b.grid, b.camera, darkhole::FourQuadrantMask{}, b.lyot_stop);
        if (!s.custom_mask.empty()) own.emplace(b.grid, b.camera, s.custom_mask, b.lyot_stop);
        fs::create_directories(s.out);
        json result;
        if (phase_mask) {
            result = run(s, b, *phase_mask, s.coronagraph == "vortex" ? "vortex, charge " + std::to_string(s.charge) : "four-quadrant phase mask");
        } else {
            fs::path mask = s.custom_mask;
            if (!own) {
                mask = s.out / "custom_mask.fits";
                write_phase_dot(mask);
                own.emplace(b.grid, b.camera, mask, b.lyot_stop);
            }
            result = run(s, b, *own, "sampled mask " + mask.filename().string());
            result["custom_mask"] = mask.string();
        }
        darkhole::write_text_file(s.out / "summary.json", result.dump(2) + "\n");
        std::printf("best mean normalised intensity %.3e; results in %s: summary.json, initial_image.png, final_image.png, "
                    "contrast_curves.png, dm_surface.png\n",
                    result["best_mean_normalized_intensity"].get<double>(), s.out.c_str());
    } catch (const std::exception& e) {
        std::fprintf(stderr, "%s\n", e.what());
        return 1;
    }
    return 0;
}
