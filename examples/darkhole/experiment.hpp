#pragma once
// A dark-hole experiment built from a configuration: the controller's optical model, the simulated instrument's
// true aberrations, the dark hole, the probes and the loop settings. Everything is read and checked (FITS maps
// included) before anything is written, so a broken configuration leaves no output behind.

#include <nlohmann/json.hpp>

#include <cstdint>
#include <fstream>
#include <iterator>
#include <functional>
#include <optional>
#include <variant>

#include "config.hpp"
#include "darkhole/darkhole.hpp"
#include "darkhole/io/command_map_file.hpp"
#include "darkhole/io/fits.hpp"

namespace darkhole::program {

using json = nlohmann::json;

/// 64-bit FNV-1a: a stable digest of configuration text and input files for cache keys.
inline std::uint64_t fnv1a(std::string_view bytes, std::uint64_t h = 1469598103934665603ull) {
    for (unsigned char c : bytes) h = (h ^ c) * 1099511628211ull;
    return h;
}
inline std::string hex(std::uint64_t h) {
    char buffer[17];
    std::snprintf(buffer, sizeof buffer, "%016llx", static_cast<unsigned long long>(h));
    return buffer;
}
/// Digest of a file's bytes.
inline std::string file_digest(const fs::path& path) {
    std::ifstream in(path, std::ios::binary);
    const std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    return hex(fnv1a(bytes));
}

/// How the controller's model is calibrated from the loop's own images.
struct CalibrationSettings {
    bool enabled = false;
    int after = 1;
    int every = 3;
    /// "fine" (Gaussians `refinement` times as dense as the DM's actuators), "dm" (its influence functions) or
    /// "pixels" (one per pupil pixel, with the power-law prior).
    std::string basis = "fine";
    int refinement = 2;
    CalibrationOptions options = {};
    std::size_t exposures = 64;
};

/// [instrument]: the simulation in process, or a bench behind two folders (`FileExchangeInstrument`).
struct InstrumentSettings {
    std::string kind = "simulated";
    fs::path outbox, inbox;
    double timeout_s = 60.0;
    [[nodiscard]] bool files() const { return kind == "files"; }
};

/// [simulated_bench]: the bench `darkhole simulate-bench` plays on the far side of the folders: its true aberrations
/// (generated), its noise, where its detector sits, and how many images it answers before it goes away (0: until
/// told to stop).
struct SimulatedBenchSettings {
    Aberrations truth;
    NoiseOptions noise;
    double offset_x_px = 0.0, offset_y_px = 0.0, rotation_deg = 0.0;
    long images = 0;
    /// Images in detector counts instead of normalised intensity: (I · peak rate · flat + dark) · exposure, the
    /// peak rate being `noise.peak_photons_per_second` (one count per photon), with bad pixels hot or dead; and the
    /// frames a calibration needs, for `simulate-bench --frames`.
    bool counts = false;
    double flat_rms = 0.03, dark_counts_per_s = 20.0, nd_transmission = 1e-3, psf_exposure_s = 0.01;
    long bad_pixels = 10;
    std::uint64_t defects_seed = 5;
    /// The off-axis PSF frame through the bench's aberrations (as a bench measures it: normalised intensity is then
    /// relative to the aberrated peak), or without them (the simulation's own reference, for comparisons with it).
    bool psf_through_aberrations = true;
};

/// [calibration_frames]: the bench's images arrive in counts and are calibrated to normalised intensity
/// (`DetectorCalibration`): background rate, flat, bad pixels, and the off-axis PSF through a neutral density.
struct CalibrationFrames {
    Image background_rate, flat, bad_pixels, psf;
    double psf_exposure_s = 0.0, nd_transmission = 0.0, exposure_s = 0.0;
    /// The calibration, the off-axis peak rate measured from `psf` with the brightest-pixel fraction the model
    /// predicts for where the star falls on the pixels.
    [[nodiscard]] DetectorCalibration calibration(double peak_fraction) const {
        return {background_rate, flat, bad_pixels,
                DetectorCalibration::measure_peak(psf, psf_exposure_s, nd_transmission, peak_fraction, background_rate, flat, bad_pixels)};
    }
};

/// [centring]: satellite spots find the star on the detector, its sampling and rotation before the loop (or a
/// `placement.json` an earlier centring wrote says them), and the model is registered on that placement.
struct CentringSettings {
    bool before_loop = false;
    std::optional<fs::path> placement_file;
    /// Cosines on the probing DM, all applied at once: ±cycles λ/D along each angle.
    std::vector<CosinePattern> patterns;
    /// The run registers its model on a placement (measured or read).
    [[nodiscard]] bool registers() const { return before_loop || placement_file.has_value(); }
};

/// How the loop is run.
struct ControlSettings {
    std::string estimator = "pairwise";
    /// Over a band: "per_subband" (a camera per sub-band, pair-wise estimation in each) or "broadband" (one camera,
    /// the probe model summed over the band).
    std::string estimator_mode = "per_subband";
    /// Sub-bands the controller works in (1 in monochromatic light).
    int subbands = 1;
    PairwiseOptions pairwise = {};
    std::variant<TruncatedSvd, Tikhonov> regularization = TruncatedSvd{sphere::modes_half_dark_hole};
    bool relax_and_bump = false;
    EfcOptions efc = {};
    /// Rings of the dark hole (in λ/D at the centre wavelength) whose intensity counts more in the EFC cost.
    std::vector<RadialWeight> spatial_weights = {};
    int iterations = 10;
    int relinearize_every = 0;
    /// Steps through the model per correction (`Efc::correct_through`; 1: the linear EFC step).
    int model_steps = 1;
    /// Corrections on the model per image, each re-linearised (`LoopOptions::model_iterations`; 1: one per image).
    int model_iterations = 1;
    int max_rising = 2;
    double max_rise_factor = 0.0;
    CalibrationSettings calibration = {};
};

/// Everything a run needs, built from a configuration file.
struct Experiment {
    PupilGrid pupil_grid;
    FocalGrid detector;
    double wavelength_m;
    /// The band's width as a fraction of `wavelength_m` (0: monochromatic), and the wavelengths simulated over it.
    double fractional_bandwidth = 0.0;
    int wavelengths = 1;
    double diameter_m;
    Image pupil, apodizer, lyot_stop;
    OpaqueDisk fpm;
    DmGeometry dm;
    Aberrations truth_aberrations;
    Region dark_hole;
    std::vector<Vector> probes;
    ControlSettings control;
    NoiseOptions noise;
    /// What the controller's model depends on (the Jacobian cache key is its digest).
    json model_description;
    /// The whole configuration, resolved, for summary.json.
    json description;
    /// Digest of the configuration text with overrides: CFGHASH in every FITS file.
    std::string config_hash;
    /// Every DM ([dm] or each [[dm]], in command order; `dm` is the first), its distance from the
    /// pupil plane, and the pupil's diameter on them.
    std::vector<DmGeometry> dms = {};
    std::vector<double> dm_distances_m = {};
    double beam_diameter_m = 0.0;
    /// The DM the probes are applied with (0-based).
    std::size_t probe_dm = 0;
    /// [fpm] kind: "opaque_disk" (the Lyot coronagraph, `fpm`), or a phase mask ("vortex", "four_quadrant").
    std::string fpm_kind = "opaque_disk";
    int vortex_charge = 2;
    InstrumentSettings instrument;
    SimulatedBenchSettings simulated_bench;
    /// [command_map]: heights to the bench's own commands, applied to every command written to the outbox.
    std::optional<LinearCommandMap> command_map;
    CentringSettings centring;
    std::optional<CalibrationFrames> frames;
    /// The dark hole of [dark_hole] drawn on a detector grid (the model's, or the one a placement measured).
    std::function<Region(const FocalGrid&)> draw_dark_hole;
    /// Where the detector sits, once centred or read: `dark_hole` is then on its grid and `registration` resamples
    /// the model there.
    std::optional<DetectorPlacement> placement;
    std::optional<Registration> registration;

    /// The grid the images arrive on: the model's `detector`, or the placed one.
    [[nodiscard]] FocalGrid image_grid() const { return registration ? registration->dark_hole().grid() : detector; }
    /// Registers `model` on the detector `placement` describes: the dark hole is drawn again on its grid, and the
    /// placement becomes part of what the Jacobian depends on.
    template <class C>
    void place_detector(const DetectorPlacement& p, const OpticalModel<C>& model) {
        // the pixels of the dark hole the model's grid reaches (with the resampling's margin)
        const FocalGrid placed = p.detector_grid(detector.rows(), detector.cols());
        dark_hole = draw_dark_hole(placed) & Registration::coverable_region(model.focal_grid(), p, placed);
        if (dark_hole.empty()) detail::fail<ConfigError>("[dark_hole]", "a dark hole with pixels on the placed detector that the model's grid covers", "an empty region");
        registration = Registration::of(model, p, dark_hole);
        placement = p;
        model_description["placement"] = {{"star_px", {p.star.x, p.star.y}}, {"pixels_per_lambda_d", p.pixels_per_lambda_d},
                                          {"rotation_rad", p.rotation_rad}};
    }

    /// The coronagraph of [fpm]: `LyotCoronagraph` for the opaque disk, `PhaseMaskCoronagraph<AnyPhaseMask>` for
    /// both phase masks.
    template <class C>
    [[nodiscard]] C coronagraph() const {
        if constexpr (std::is_same_v<C, LyotCoronagraph>) {
            return {pupil_grid, detector, fpm, lyot_stop};
        } else {
            const AnyPhaseMask mask = fpm_kind == "vortex" ? AnyPhaseMask(VortexMask(vortex_charge)) : AnyPhaseMask(FourQuadrantMask{});
            return {pupil_grid, detector, mask, lyot_stop};
        }
    }
    template <class C>
    [[nodiscard]] OpticalModel<C> model() const {
        C coronagraph = this->coronagraph<C>();
        if (dms.size() <= 1 && (dm_distances_m.empty() || dm_distances_m.front() == 0.0))
            return {std::move(coronagraph), pupil * apodizer, DeformableMirror(pupil_grid, dm), wavelength_m};
        std::vector<PlacedDm> placed;
        for (std::size_t i = 0; i < dms.size(); ++i) placed.push_back({DeformableMirror(pupil_grid, dms[i]), dm_distances_m[i]});
        return {std::move(coronagraph), pupil, apodizer, std::move(placed), beam_diameter_m, wavelength_m};
    }
    [[nodiscard]] AngularScale angular_scale() const { return {wavelength_m, diameter_m}; }
    /// Light over a band ([optics] bandwidth_nm above 0).
    [[nodiscard]] bool broadband() const { return fractional_bandwidth > 0; }
    /// The simulated band: `control.subbands` sub-bands holding `wavelengths` wavelengths, a flat spectrum.
    [[nodiscard]] Band band() const {
        return broadband() ? Band::with_wavelengths(wavelength_m, fractional_bandwidth, control.subbands, wavelengths) : Band::monochromatic(wavelength_m);
    }
    /// The basis the calibration fits the aberrations on.
    template <class C>
    [[nodiscard]] CalibrationBasis calibration_basis(const OpticalModel<C>& model) const {
        const std::string& b = control.calibration.basis;
        if (b == "dm") return CalibrationBasis::influence_functions(model.dm(), model.entrance_amplitude());
        if (b == "pixels") return CalibrationBasis::pixels(pupil_grid, model.entrance_amplitude());
        return CalibrationBasis::finer_than(model.dm(), model.entrance_amplitude(), control.calibration.refinement);
    }
    [[nodiscard]] std::string jacobian_key() const { return hex(fnv1a(model_description.dump())); }
};

namespace detail_experiment {

constexpr auto positive = [](double v) { return v > 0; };
constexpr auto non_negative = [](double v) { return v >= 0; };

inline Image pupil_map(const Section& s, const PupilGrid& grid, const std::string& kind, json& d) {
    if (kind == "circular") return circular_aperture(grid);
    if (kind == "vlt") return vlt_pupil(grid);
    const fs::path f = s.required_file("file", "(pupil kind = \"fits\")");
    d["file_digest"] = file_digest(f);
    return transmission_map(read_fits_image(f, grid.size(), grid.size()), grid, f.string());
}

/// Power-law aberration screens from a section's phase_rms_nm, amplitude_rms, power_law and seed (the phase's seed;
/// the amplitude's is seed + 1), described into `d`.
inline Aberrations generated_aberrations(const Section& s, const PupilGrid& grid, const Image& pupil, double wavelength_m, json& d) {
    const double phase_nm = s.number("phase_rms_nm", sphere::ncpa_rms_m * 1e9, non_negative, "a non-negative rms in nm");
    const double amplitude = s.number("amplitude_rms", sphere::amplitude_rms, [](double v) { return v >= 0 && v < 1; },
                                      "an rms amplitude fraction in [0, 1)");
    const double power = s.number("power_law", 2.0, [](double v) { return v >= 0 && v <= 6; }, "a PSD power-law index in [0, 6]");
    const auto seed = static_cast<std::uint64_t>(s.integer("seed", 1, [](auto v) { return v >= 0; }, "a non-negative seed"));
    Aberrations truth;
    if (phase_nm > 0) truth.phase = phase_aberration(grid, pupil, phase_nm * 1e-9, wavelength_m, {.power_law = power, .seed = seed});
    if (amplitude > 0) truth.log_amplitude = amplitude_aberration(grid, pupil, amplitude, {.power_law = power, .seed = seed + 1});
    // a tip-tilt loop holds the star on the mask (SPHERE's DTTS): without it, the screen's tilt moves the star off the
    // mask and the satellite spots with it
    const bool tip_tilt_removed = s.boolean("remove_tip_tilt", false);
    if (tip_tilt_removed && phase_nm > 0) truth.phase = without_tip_tilt(grid, pupil, truth.phase);
    d.update({{"phase_rms_nm", phase_nm}, {"amplitude_rms", amplitude}, {"power_law", power}, {"seed", seed}, {"remove_tip_tilt", tip_tilt_removed}});
    return truth;
}

/// Photon, read and background noise from a section's keys (`seed_key` names the noise's seed), described into `d`.
inline NoiseOptions noise_options(const Section& s, const std::string& seed_key, json& d) {
    NoiseOptions noise;
    noise.peak_photons_per_second = s.number("photons_per_second", 0.0, non_negative, "a non-negative flux (0: no noise)");
    noise.exposure_s = s.number("exposure_s", sphere::exposure_s, positive, "a positive exposure time in s");
    noise.read_noise_e = s.number("read_noise_e", 0.0, non_negative, "a non-negative read noise in e- rms");
    noise.background_e_per_s = s.number("background_e_per_s", 0.0, non_negative, "a non-negative background in e-/s/pixel");
    noise.seed = static_cast<std::uint64_t>(s.integer(seed_key, 101, [](auto v) { return v >= 0; }, "a non-negative seed"));
    d.update({{"photons_per_second", noise.peak_photons_per_second}, {"exposure_s", noise.exposure_s},
              {"read_noise_e", noise.read_noise_e}, {"background_e_per_s", noise.background_e_per_s}, {seed_key, noise.seed}});
    return noise;
}

}  // namespace detail_experiment

/// Reads and checks the whole configuration and builds the experiment.
inline Experiment load_experiment(const ConfigFile& cfg) {
    using namespace detail_experiment;
    cfg.require_sections({"optics", "pupil", "apodizer", "fpm", "lyot_stop", "detector", "dm", "aberrations", "dark_hole",
                          "probes", "estimator", "control", "calibration", "noise", "instrument", "simulated_bench", "command_map",
                          "centring", "calibration_frames"},
                         {"dm"});
    json model, all;

    // [instrument] first: a bench behind files has no truth to describe
    const Section inst_s(cfg, "instrument", {"kind", "outbox", "inbox", "timeout_s"});
    InstrumentSettings instrument;
    instrument.kind = inst_s.choice("kind", "simulated", {"simulated", "files"});
    for (const char* key : {"outbox", "inbox", "timeout_s"})
        if (!instrument.files() && inst_s.has(key)) inst_s.fail(key, "this key only with kind = \"files\"", "kind = \"simulated\"");
    if (instrument.files()) {
        for (const char* section : {"aberrations", "noise"})
            if (const toml::node* node = cfg.table().get(section))
                detail::fail<ConfigError>(cfg.where(*node, section), std::string("no [") + section + "] with [instrument] kind = \"files\" (it describes a "
                                          "simulation's truth; the bench's images are the truth here, and darkhole simulate-bench reads its own "
                                          "in [simulated_bench])", "a [" + std::string(section) + "] section");
        const auto outbox = inst_s.folder("outbox"), inbox = inst_s.folder("inbox");
        if (!outbox) inst_s.fail("outbox", "the folder the commands are written to, with kind = \"files\"", "nothing");
        if (!inbox) inst_s.fail("inbox", "the folder the bench's images arrive in, with kind = \"files\"", "nothing");
        instrument.outbox = *outbox;
        instrument.inbox = *inbox;
        instrument.timeout_s = inst_s.number("timeout_s", 60.0, [](double v) { return v > 0 && v <= 1e6; }, "a timeout in (0, 1e6] s");
    } else if (const toml::node* node = cfg.table().get("simulated_bench")) {
        detail::fail<ConfigError>(cfg.where(*node, "simulated_bench"), "[simulated_bench] only with [instrument] kind = \"files\"",
                                  "kind = \"simulated\"");
    }
    all["instrument"] = {{"kind", instrument.kind}};
    if (instrument.files())
        all["instrument"].update({{"outbox", instrument.outbox.string()}, {"inbox", instrument.inbox.string()}, {"timeout_s", instrument.timeout_s}});

    const Section optics(cfg, "optics", {"wavelength_nm", "diameter_m", "pupil_pixels", "bandwidth_nm", "wavelengths", "beam_diameter_m"});
    const double wavelength_m = optics.number("wavelength_nm", sphere::wavelength_m * 1e9, positive, "a positive wavelength in nm") * 1e-9;
    const double bandwidth_nm = optics.number("bandwidth_nm", 0.0, [wavelength_m](double v) { return v >= 0 && v <= 0.5 * wavelength_m * 1e9; },
                                              "a band width in nm from 0 (monochromatic) to half the wavelength");
    // [control] subbands is read here: the band (and so the Jacobian's key) depends on it
    const Section ctl_s(cfg, "control", {"regularization", "modes", "tikhonov", "schedule", "gain", "iterations", "relinearize_every", "model_steps", "model_iterations",
                                         "max_rising", "max_rise_factor", "stroke_limit_nm", "step_limit_nm", "subbands",
                                         "spatial_weights"});
    const int subbands = static_cast<int>(ctl_s.integer("subbands", 1, [bandwidth_nm](auto v) { return v >= 1 && v <= 100 && (v == 1 || bandwidth_nm > 0); },
                                                        "1 to 100 sub-bands (more than 1 only with [optics] bandwidth_nm above 0)"));
    const int wavelengths = static_cast<int>(optics.integer("wavelengths", bandwidth_nm > 0 ? 2 * subbands + 1 : 1,
                                                            [&](auto v) { return bandwidth_nm > 0 ? v >= subbands && v <= 1000 : v == 1; },
                                                            bandwidth_nm > 0 ? "at least one simulated wavelength per sub-band ([control] subbands), at most 1000"
                                                                             : "1 in monochromatic light (bandwidth_nm = 0)"));
    const double diameter_m = optics.number("diameter_m", sphere::diameter_m, positive, "a positive pupil diameter in m");
    const int pupil_pixels = static_cast<int>(optics.integer("pupil_pixels", 256, [](auto v) { return v >= 32 && v <= 4096; },
                                                             "an integer number of pixels across the pupil in [32, 4096]"));
    model["optics"] = {{"wavelength_m", wavelength_m}, {"diameter_m", diameter_m}, {"pupil_pixels", pupil_pixels}};
    if (bandwidth_nm > 0) model["band"] = {{"bandwidth_nm", bandwidth_nm}, {"subbands", subbands}, {"weights", "light of a flat spectrum"}};
    // [dm], or one [[dm]] per DM in command order (the light meets them in the order of their distances); the first
    // is the one in the pupil the Lyot stop's patches follow
    std::vector<const toml::table*> dm_tables = cfg.tables("dm");
    if (dm_tables.empty()) dm_tables.push_back(nullptr);
    std::vector<DmGeometry> dms;
    std::vector<double> distances;
    std::vector<DmControlOptions> dm_control;
    for (std::size_t i = 0; i < dm_tables.size(); ++i) {
        const std::string name = dm_tables.size() == 1 ? "dm" : "dm[" + std::to_string(i + 1) + "]";
        const Section dm_s(cfg, name, dm_tables[i], {"actuators_across", "pitch", "coupling", "support_radius", "active_margin", "dead_actuators",
                                                     "distance_m", "efc_weight", "stroke_limit_nm", "step_limit_nm"});
        DmGeometry g;
        g.actuators_across = static_cast<int>(dm_s.integer("actuators_across", g.actuators_across, [](auto v) { return v >= 2 && v <= 200; },
                                                           "an integer number of actuators across in [2, 200]"));
        g.pitch = dm_s.number("pitch", g.pitch, positive, "a positive actuator pitch in units of D");
        g.coupling = dm_s.number("coupling", g.coupling, [](double v) { return v > 0 && v < 1; }, "an inter-actuator coupling in (0, 1)");
        g.support_radius = dm_s.number("support_radius", g.support_radius, [](double v) { return v >= 1; }, "a support of at least 1 pitch");
        g.active_margin = dm_s.number("active_margin", g.active_margin, non_negative, "a non-negative margin in pitches");
        const int across = g.actuators_across;
        const auto dead = dm_s.pairs("dead_actuators", {}, [across](auto r, auto c) { return r >= 0 && r < across && c >= 0 && c < across; },
                                     "[row, column] pairs on the actuator grid");
        json dead_json = json::array();
        for (auto [row, col] : dead) {
            g.dead.push_back({row * across + col, 0.0});
            dead_json.push_back({row, col});
        }
        const double distance = dm_s.number("distance_m", 0.0, [](double v) { return std::abs(v) <= 100; }, "a distance from the pupil plane in m, at most 100");
        DmControlOptions c;
        c.weight = dm_s.number("efc_weight", 1.0, positive, "a positive weight");
        c.stroke_limit_m = dm_s.number("stroke_limit_nm", 0.0, non_negative, "a non-negative stroke limit in nm (0: [control]'s)") * 1e-9;
        c.step_limit_m = dm_s.number("step_limit_nm", 0.0, non_negative, "a non-negative step limit in nm (0: [control]'s)") * 1e-9;
        json d = {{"actuators_across", across}, {"pitch", g.pitch}, {"coupling", g.coupling}, {"support_radius", g.support_radius},
                  {"active_margin", g.active_margin}, {"dead_actuators", dead_json}};
        if (dm_tables.size() == 1 && distance == 0.0) {
            model["dm"] = d;  // one DM in the pupil: described (and its Jacobian keyed) as before there were several
        } else {
            d["distance_m"] = distance;
            model["dm"].push_back(d);
            all["dm_control"].push_back({{"efc_weight", c.weight}, {"stroke_limit_nm", c.stroke_limit_m * 1e9}, {"step_limit_nm", c.step_limit_m * 1e9}});
        }
        dms.push_back(std::move(g));
        distances.push_back(distance);
        dm_control.push_back(c);
    }
    const bool out_of_pupil = std::any_of(distances.begin(), distances.end(), [](double z) { return z != 0.0; });
    const double beam_diameter_m = optics.number("beam_diameter_m", 0.0, [out_of_pupil](double v) { return out_of_pupil ? v > 0 && v <= 10 : v >= 0 && v <= 10; },
                                                 out_of_pupil ? "a positive beam diameter on the DMs in m (a DM has distance_m other than 0)"
                                                              : "a beam diameter on the DMs in m, at most 10");
    if (out_of_pupil && beam_diameter_m == 0.0)
        optics.fail("beam_diameter_m", "a positive beam diameter on the DMs in m (a DM has distance_m other than 0)", "none");
    // a DM out of the pupil spreads light past the pupil's edge: the array keeps it, for the longest wavelength
    int grid_pixels = pupil_pixels;
    for (double z : distances)
        if (z != 0.0)
            grid_pixels = std::max(grid_pixels, pupil_pixels + 2 * FresnelPropagator::margin_pixels(beam_diameter_m / pupil_pixels,
                                                                                                     wavelength_m + 0.5 * bandwidth_nm * 1e-9, z));
    if (grid_pixels > 8192) optics.fail("beam_diameter_m", "a beam and DM distances whose propagation fits in 8192 pixels", std::to_string(grid_pixels));
    if (out_of_pupil) model["optics"].update({{"beam_diameter_m", beam_diameter_m}, {"pupil_grid_pixels", grid_pixels}});
    const DmGeometry& dm = dms.front();
    const int n = dm.actuators_across;
    const PupilGrid grid(pupil_pixels, diameter_m, grid_pixels);

    const Section pupil_s(cfg, "pupil", {"kind", "file"});
    const std::string pupil_kind = pupil_s.choice("kind", "circular", {"circular", "vlt", "fits"});
    model["pupil"] = {{"kind", pupil_kind}};
    const Image pupil = pupil_map(pupil_s, grid, pupil_kind, model["pupil"]);

    const Section fpm_s(cfg, "fpm", {"kind", "radius_lambda_d", "pixels_per_lambda_d", "charge"});
    const std::string fpm_kind = fpm_s.choice("kind", "opaque_disk", {"opaque_disk", "vortex", "four_quadrant"});
    const bool disk = fpm_kind == "opaque_disk";
    for (const char* key : {"radius_lambda_d", "pixels_per_lambda_d"})
        if (!disk && fpm_s.has(key)) fpm_s.fail(key, "this key only with kind = \"opaque_disk\"", "kind = \"" + fpm_kind + "\"");
    if (fpm_kind != "vortex" && fpm_s.has("charge")) fpm_s.fail("charge", "a charge only with kind = \"vortex\"", "kind = \"" + fpm_kind + "\"");
    const OpaqueDisk fpm(fpm_s.number("radius_lambda_d", sphere::fpm_radius_lambda_d(), positive, "a positive radius in λ/D"),
                         fpm_s.number("pixels_per_lambda_d", OpaqueDisk::default_pixels_per_lambda_d, [](double v) { return v >= 1; },
                                      "a mask sampling of at least 1 pixel per λ/D"));
    const int charge = static_cast<int>(fpm_s.integer("charge", 2, [](auto v) { return v != 0 && std::abs(v) <= VortexMask::max_charge; },
                                                      "a non-zero topological charge within ±64"));
    if (disk) model["fpm"] = {{"kind", fpm_kind}, {"radius_lambda_d", fpm.radius_lambda_d()}, {"pixels_per_lambda_d", fpm.pixels_per_lambda_d()}};
    else if (fpm_kind == "vortex") model["fpm"] = {{"kind", fpm_kind}, {"charge", charge}};
    else model["fpm"] = {{"kind", fpm_kind}};

    const Section apo_s(cfg, "apodizer", {"kind", "design_pupil", "iterations", "file"});
    // an APLC apodizer is designed for the opaque disk: behind a phase mask the default is none
    const std::string apo_kind = apo_s.choice("kind", disk ? "aplc" : "none", {"aplc", "none", "fits"});
    if (apo_kind == "aplc" && !disk)
        apo_s.fail("kind", "\"none\" or \"fits\" with a phase mask (an APLC apodizer is designed for [fpm] kind = \"opaque_disk\")",
                   "\"aplc\" with [fpm] kind = \"" + fpm_kind + "\"");
    model["apodizer"] = {{"kind", apo_kind}};
    Image apodizer;
    if (apo_kind == "none") {
        apodizer = Image::Ones(grid.size(), grid.size());
    } else if (apo_kind == "fits") {
        const fs::path f = apo_s.required_file("file", "(apodizer kind = \"fits\")");
        model["apodizer"]["file_digest"] = file_digest(f);
        apodizer = transmission_map(read_fits_image(f, grid.size(), grid.size()), grid, f.string());
    } else {
        const std::string design = apo_s.choice("design_pupil", "vlt", {"vlt", "circular", "pupil"});
        const int iterations = static_cast<int>(apo_s.integer("iterations", 1, [](auto v) { return v >= 0 && v <= 100000; },
                                                              "a count of power iterations >= 0 (0: the converged prolate)"));
        model["apodizer"]["design_pupil"] = design;
        model["apodizer"]["iterations"] = iterations;
        const Image design_pupil = design == "vlt" ? vlt_pupil(grid) : design == "circular" ? circular_aperture(grid) : pupil;
        apodizer = aplc_apodizer(design_pupil, grid, fpm, {.iterations = iterations}).transmission;
    }

    const Section stop_s(cfg, "lyot_stop", {"outer_diameter", "obstruction_diameter", "spider_width", "dead_actuator_patches",
                                            "patch_diameter", "file"});
    Image stop;
    LyotStopGeometry stop_geometry;
    if (stop_s.has("file")) {
        const fs::path f = *stop_s.file("file");
        model["lyot_stop"] = {{"file_digest", file_digest(f)}};
        stop = transmission_map(read_fits_image(f, grid.size(), grid.size()), grid, f.string());
    } else {
        stop_geometry.outer_diameter = stop_s.number("outer_diameter", 0.96, positive, "a positive fraction of D");
        stop_geometry.obstruction_diameter = stop_s.number("obstruction_diameter", 0.20, non_negative, "a non-negative fraction of D");
        stop_geometry.spider_width = stop_s.number("spider_width", 0.025, non_negative, "a non-negative fraction of D");
        const bool patches = stop_s.boolean("dead_actuator_patches", true);
        const double patch = stop_s.number("patch_diameter", 0.05, positive, "a positive fraction of D");
        if (patches)
            for (const auto& d : dm.dead) {
                const auto [x, y] = actuator_position(dm, d.index);
                stop_geometry.patches.push_back({x, y, patch});
            }
        model["lyot_stop"] = {{"outer_diameter", stop_geometry.outer_diameter}, {"obstruction_diameter", stop_geometry.obstruction_diameter},
                              {"spider_width", stop_geometry.spider_width}, {"dead_actuator_patches", patches}, {"patch_diameter", patch}};
        stop = lyot_stop(grid, stop_geometry);
    }

    const Section det_s(cfg, "detector", {"pixels", "mas_per_pixel"});
    const int pixels = static_cast<int>(det_s.integer("pixels", 128, [](auto v) { return v >= 8 && v <= 4096; },
                                                      "an integer detector size in [8, 4096] pixels"));
    const double mas_per_pixel = det_s.number("mas_per_pixel", sphere::mas_per_pixel, positive, "a positive pixel scale in mas");
    const AngularScale scale(wavelength_m, diameter_m);
    const FocalGrid detector(scale.pixels_per_lambda_d(mas_per_pixel), pixels);
    model["detector"] = {{"pixels", pixels}, {"mas_per_pixel", mas_per_pixel}};

    const Section dh_s(cfg, "dark_hole", {"shape", "side", "inner_edge_lambda_d", "depth_lambda_d", "width_lambda_d", "outer_lambda_d"});
    const std::string shape = dh_s.choice("shape", "half", {"half", "full", "annulus"});
    // below the star, as in the paper (its Fig. 3): the paper's two vertical pokes leave no ill-conditioned bar there
    const std::string side = dh_s.choice("side", "bottom", {"right", "left", "top", "bottom"});
    const double inner = dh_s.number("inner_edge_lambda_d", 2.85, non_negative, "a non-negative separation in λ/D");
    const double depth = dh_s.number("depth_lambda_d", 13.0, positive, "a positive size in λ/D");
    const double width = dh_s.number("width_lambda_d", 31.0, positive, "a positive size in λ/D");
    const double outer = dh_s.number("outer_lambda_d", 15.85, [inner](double v) { return v > inner; }, "an outer radius beyond the inner edge, in λ/D");
    const Side hdh_side = side == "right" ? Side::right : side == "left" ? Side::left : side == "top" ? Side::top : Side::bottom;
    const auto draw_dark_hole = [=](const FocalGrid& g) {
        return shape == "half"   ? half_dark_hole(g, hdh_side, inner, depth, width)
               : shape == "full" ? full_dark_hole(g, width).minus(annulus(g, 0.0, std::max(inner, 1e-9)))
                                 : annulus(g, inner, outer);
    };
    const Region dark_hole = draw_dark_hole(detector);
    if (dark_hole.empty()) dh_s.fail("shape", "a dark hole with at least one detector pixel", "an empty region");
    model["dark_hole"] = {{"shape", shape}, {"side", side}, {"inner_edge_lambda_d", inner}, {"depth_lambda_d", depth},
                          {"width_lambda_d", width}, {"outer_lambda_d", outer}};
    model["method"] = "darkhole 0.1 jacobian, flat DM";

    // The simulated instrument's truth: not part of the model.
    const Section ab_s(cfg, "aberrations", {"kind", "phase_rms_nm", "amplitude_rms", "power_law", "seed", "remove_tip_tilt", "phase_file",
                                            "log_amplitude_file"});
    const std::string ab_kind = ab_s.choice("kind", instrument.files() ? "none" : "generated", {"generated", "fits", "none"});
    Aberrations truth;
    json ab = {{"kind", ab_kind}};
    if (ab_kind == "generated") {
        truth = generated_aberrations(ab_s, grid, pupil, wavelength_m, ab);
    } else if (ab_kind == "fits") {
        if (const auto f = ab_s.file("phase_file")) {
            const Image nm = read_fits_image(*f, grid.size(), grid.size());
            detail::require_finite(nm, f->string());
            truth.phase = nm * (2 * pi * 1e-9 / wavelength_m);
            ab["phase_file_digest"] = file_digest(*f);
        }
        if (const auto f = ab_s.file("log_amplitude_file")) {
            truth.log_amplitude = read_fits_image(*f, grid.size(), grid.size());
            detail::require_finite(truth.log_amplitude, f->string());
            ab["log_amplitude_file_digest"] = file_digest(*f);
        }
        if (truth.phase.size() == 0 && truth.log_amplitude.size() == 0)
            ab_s.fail("phase_file", "a phase_file or a log_amplitude_file for kind = \"fits\"", "neither");
    }

    const Section pr_s(cfg, "probes", {"layout", "count", "height_nm", "ring_radius", "actuators", "adaptive", "adaptive_reference",
                                       "adaptive_min_scale", "dm"});
    const auto probe_dm = static_cast<std::size_t>(pr_s.integer("dm", 1, [&](auto v) { return v >= 1 && v <= static_cast<std::int64_t>(dms.size()); },
                                                                "the number of a DM of [[dm]] (from 1)") - 1);
    const std::string layout = pr_s.choice("layout", "below_obstruction", {"below_obstruction", "ring", "actuators"});
    const int count = static_cast<int>(pr_s.integer("count", 2, [](auto v) { return v >= 2 && v <= 64; }, "a probe count in [2, 64]"));
    const double height_nm = pr_s.number("height_nm", sphere::probe_height_m * 1e9, positive, "a positive probe height in nm");
    const double ring_radius = pr_s.number("ring_radius", 14.0, positive, "a positive ring radius in pitches");
    const DeformableMirror mirror(grid, dms[probe_dm]);
    const int probe_n = dms[probe_dm].actuators_across;
    std::vector<Vector> probes;
    json pr = {{"layout", layout}, {"height_nm", height_nm}};
    if (layout == "below_obstruction") {
        probes = probes_below_obstruction(mirror, stop_geometry.obstruction_diameter, height_nm * 1e-9, count);
        pr["count"] = count;
    } else if (layout == "ring") {
        probes = probes_on_ring(mirror, count, ring_radius, height_nm * 1e-9);
        pr.update({{"count", count}, {"ring_radius", ring_radius}});
    } else {
        const auto at = pr_s.pairs("actuators", {}, [probe_n](auto r, auto c) { return r >= 0 && r < probe_n && c >= 0 && c < probe_n; },
                                   "[row, column] pairs on the actuator grid");
        if (at.size() < 2) pr_s.fail("actuators", "at least 2 [row, column] pairs for layout = \"actuators\"", std::to_string(at.size()));
        std::vector<int> indices;
        for (auto [r, c] : at) indices.push_back(r * probe_n + c);
        probes = actuator_pokes(mirror, indices, height_nm * 1e-9);
        pr["actuators"] = at;
    }
    if (dms.size() > 1) {
        // the probes are commands of every DM: the probing DM's heights in its place, the others flat
        int offset = 0, total = 0;
        for (std::size_t i = 0; i < dms.size(); ++i) {
            if (i < probe_dm) offset += dms[i].actuators_across * dms[i].actuators_across;
            total += dms[i].actuators_across * dms[i].actuators_across;
        }
        for (Vector& p : probes) {
            Vector full = Vector::Zero(total);
            full.segment(offset, p.size()) = p;
            p = std::move(full);
        }
        pr["dm"] = probe_dm + 1;
    }

    ControlSettings control;
    AdaptiveProbes& adaptive = control.pairwise.adaptive;
    adaptive.enabled = pr_s.boolean("adaptive", false);
    adaptive.reference = pr_s.number("adaptive_reference", adaptive.reference, positive, "a positive normalised intensity");
    adaptive.min_scale = pr_s.number("adaptive_min_scale", adaptive.min_scale, [](double v) { return v > 0 && v <= 1; },
                                     "a fraction of the probe height in (0, 1]");
    pr.update({{"adaptive", adaptive.enabled}, {"adaptive_reference", adaptive.reference}, {"adaptive_min_scale", adaptive.min_scale}});
    const Section est_s(cfg, "estimator", {"kind", "mode", "max_condition", "follow_dm", "saturation", "bad_pixel_map", "outlier_factor"});
    control.estimator = est_s.choice("kind", "pairwise", {"pairwise", "perfect"});
    if (instrument.files() && control.estimator == "perfect")
        est_s.fail("kind", "\"pairwise\" with [instrument] kind = \"files\" (the perfect estimator reads a simulation's true field)", "\"perfect\"");
    control.subbands = subbands;
    control.estimator_mode = est_s.choice("mode", "per_subband", {"per_subband", "broadband"});
    if (control.estimator_mode == "broadband" && (bandwidth_nm == 0 || control.estimator == "perfect"))
        est_s.fail("mode", "\"per_subband\" unless [optics] bandwidth_nm is above 0 and kind = \"pairwise\"", "\"broadband\"");
    if (bandwidth_nm > 0 && adaptive.enabled)
        pr_s.fail("adaptive", "false with [optics] bandwidth_nm above 0 (adaptive probes are monochromatic)", "true");
    control.pairwise.max_condition = est_s.number("max_condition", 20.0, [](double v) { return v > 1; }, "a condition number above 1");
    control.pairwise.follow_dm = est_s.boolean("follow_dm", false);
    control.pairwise.saturation = est_s.number("saturation", std::numeric_limits<double>::infinity(), positive,
                                               "a positive saturation level in normalised intensity");
    control.pairwise.outlier_factor = est_s.number("outlier_factor", 0.0, non_negative, "a non-negative factor (0: off)");
    json est = {{"kind", control.estimator}, {"max_condition", control.pairwise.max_condition}, {"follow_dm", control.pairwise.follow_dm},
                {"outlier_factor", control.pairwise.outlier_factor}};
    if (std::isfinite(control.pairwise.saturation)) est["saturation"] = control.pairwise.saturation;
    if (const auto f = est_s.file("bad_pixel_map")) {
        const Image map = read_fits_image(*f, detector.rows(), detector.cols());
        detail::require_finite(map, f->string());
        control.pairwise.bad_pixels = map != 0.0;
        est["bad_pixel_map_digest"] = file_digest(*f);
        est["bad_pixels"] = control.pairwise.bad_pixels.count();
    }

    const std::string reg = ctl_s.choice("regularization", "truncated_svd", {"truncated_svd", "tikhonov"});
    const int modes = static_cast<int>(ctl_s.integer("modes", sphere::modes_half_dark_hole, [](auto v) { return v >= 1; }, "a positive mode count"));
    const double alpha = ctl_s.number("tikhonov", 1e-2, positive, "a positive Tikhonov parameter relative to the largest singular value");
    const std::string schedule = ctl_s.choice("schedule", "fixed", {"fixed", "relax_and_bump"});
    if (reg == "truncated_svd") control.regularization = TruncatedSvd{modes};
    else control.regularization = Tikhonov{alpha};
    if (schedule == "relax_and_bump" && reg != "tikhonov")
        ctl_s.fail("schedule", "\"fixed\" unless regularization = \"tikhonov\"", "\"relax_and_bump\"");
    control.relax_and_bump = schedule == "relax_and_bump";
    control.efc.gain = ctl_s.number("gain", sphere::loop_gain, [](double v) { return v > 0 && v <= 2; }, "a loop gain in (0, 2]");
    control.efc.stroke_limit_m = ctl_s.number("stroke_limit_nm", 0.0, non_negative, "a non-negative stroke in nm (0: none)") * 1e-9;
    control.efc.step_limit_m = ctl_s.number("step_limit_nm", 0.0, non_negative, "a non-negative step in nm (0: none)") * 1e-9;
    if (dms.size() > 1) control.efc.dms = dm_control;
    const auto rings = ctl_s.number_rows("spatial_weights", 3, [](const std::vector<double>& r) { return r[0] >= 0 && r[1] > r[0] && r[2] > 0; },
                                         "[inner λ/D, outer λ/D, weight] rows with 0 <= inner < outer and a positive weight");
    json rings_json = json::array();
    for (const auto& r : rings) control.spatial_weights.push_back({r[0], r[1], r[2]}), rings_json.push_back(r);
    control.max_rise_factor = ctl_s.number("max_rise_factor", 0.0, [](double v) { return v == 0 || v > 1; }, "a factor above 1 (0: off)");
    control.iterations = static_cast<int>(ctl_s.integer("iterations", 10, [](auto v) { return v >= 0 && v <= 100000; }, "a non-negative iteration count"));
    control.relinearize_every = static_cast<int>(ctl_s.integer("relinearize_every", 0, [](auto v) { return v >= 0; }, "a non-negative period (0: never)"));
    control.model_steps = static_cast<int>(ctl_s.integer("model_steps", 1, [](auto v) { return v >= 1 && v <= 20; },
                                                         "1 to 20 steps through the model per correction (1: the linear EFC step)"));
    control.model_iterations = static_cast<int>(ctl_s.integer("model_iterations", 1, [](auto v) { return v >= 1 && v <= 20; },
                                                              "1 to 20 corrections on the model per image (1: one per image)"));
    control.max_rising = static_cast<int>(ctl_s.integer("max_rising", 2, [](auto v) { return v >= 0; }, "a non-negative count (0: off)"));

    const Section noise_s(cfg, "noise", {"photons_per_second", "exposure_s", "read_noise_e", "background_e_per_s", "seed"});
    json noise_json;
    const NoiseOptions noise = noise_options(noise_s, "seed", noise_json);

    // the far side of a bench session's folders, for darkhole simulate-bench
    SimulatedBenchSettings simulated;
    json simulated_json;
    if (instrument.files()) {
        const Section sb_s(cfg, "simulated_bench", {"offset_x_px", "offset_y_px", "rotation_deg", "images", "phase_rms_nm", "amplitude_rms",
                                                    "power_law", "seed", "remove_tip_tilt", "photons_per_second", "exposure_s", "read_noise_e",
                                                    "background_e_per_s", "noise_seed", "counts", "flat_rms", "dark_counts_per_s",
                                                    "bad_pixels", "defects_seed", "nd_transmission", "psf_exposure_s",
                                                    "psf_through_aberrations"});
        simulated.truth = generated_aberrations(sb_s, grid, pupil, wavelength_m, simulated_json);
        simulated.noise = noise_options(sb_s, "noise_seed", simulated_json);
        const auto offset = [](double v) { return std::abs(v) <= 20; };
        simulated.offset_x_px = sb_s.number("offset_x_px", 0.0, offset, "an offset within ±20 pixels");
        simulated.offset_y_px = sb_s.number("offset_y_px", 0.0, offset, "an offset within ±20 pixels");
        simulated.rotation_deg = sb_s.number("rotation_deg", 0.0, [](double v) { return std::abs(v) <= 10; }, "a rotation within ±10 degrees");
        simulated.images = sb_s.integer("images", 0, [](auto v) { return v >= 0; }, "a non-negative count (0: until told to stop)");
        simulated_json.update({{"offset_x_px", simulated.offset_x_px}, {"offset_y_px", simulated.offset_y_px},
                               {"rotation_deg", simulated.rotation_deg}, {"images", simulated.images}});
        simulated.counts = sb_s.boolean("counts", false);
        if (simulated.counts && simulated.noise.peak_photons_per_second == 0)
            sb_s.fail("counts", "photons_per_second above 0 with counts = true (the off-axis peak rate the counts scale with)", "true");
        simulated.flat_rms = sb_s.number("flat_rms", simulated.flat_rms, [](double v) { return v >= 0 && v < 0.3; }, "a flat's rms in [0, 0.3)");
        simulated.dark_counts_per_s = sb_s.number("dark_counts_per_s", simulated.dark_counts_per_s, non_negative, "a non-negative rate in counts per second");
        simulated.bad_pixels = sb_s.integer("bad_pixels", simulated.bad_pixels, [&](auto v) { return v >= 0 && v < pixels * pixels / 10; },
                                            "a count of bad pixels below a tenth of the detector");
        simulated.defects_seed = static_cast<std::uint64_t>(sb_s.integer("defects_seed", 5, [](auto v) { return v >= 0; }, "a non-negative seed"));
        simulated.nd_transmission = sb_s.number("nd_transmission", simulated.nd_transmission, [](double v) { return v > 0 && v <= 1; },
                                                "a neutral-density transmission in (0, 1]");
        simulated.psf_exposure_s = sb_s.number("psf_exposure_s", simulated.psf_exposure_s, positive, "a positive exposure in s");
        simulated.psf_through_aberrations = sb_s.boolean("psf_through_aberrations", true);
        if (simulated.counts)
            simulated_json.update({{"counts", true}, {"flat_rms", simulated.flat_rms}, {"dark_counts_per_s", simulated.dark_counts_per_s},
                                   {"bad_pixels", simulated.bad_pixels}, {"defects_seed", simulated.defects_seed},
                                   {"nd_transmission", simulated.nd_transmission}, {"psf_exposure_s", simulated.psf_exposure_s},
                                   {"psf_through_aberrations", simulated.psf_through_aberrations}});
        if (bandwidth_nm > 0) optics.fail("bandwidth_nm", "0 with [instrument] kind = \"files\" (a bench behind files returns one image per command)",
                                          std::to_string(bandwidth_nm));
    }
    std::optional<LinearCommandMap> command_map;
    if (const toml::node* node = cfg.table().get("command_map")) {
        if (!instrument.files())
            detail::fail<ConfigError>(cfg.where(*node, "command_map"), "[command_map] only with [instrument] kind = \"files\"", "kind = \"simulated\"");
        const Section map_s(cfg, "command_map", {"file", "offset_file"});
        Eigen::Index heights = 0;
        for (const DmGeometry& g : dms) heights += static_cast<Eigen::Index>(g.actuators_across) * g.actuators_across;
        const fs::path f = map_s.required_file("file", "(the matrix from heights to the bench's commands, outputs x heights)");
        LinearCommandMap map = read_command_map(f, heights);
        json m = {{"file", f.string()}, {"file_digest", file_digest(f)}, {"outputs", map.outputs()}, {"heights", heights}};
        if (const auto o = map_s.file("offset_file")) {
            const Image offset = read_fits_image(*o, 1, map.outputs());
            map = LinearCommandMap(map.matrix(), offset.row(0).transpose().matrix());
            m.update({{"offset_file", o->string()}, {"offset_file_digest", file_digest(*o)}});
        }
        command_map = std::move(map);
        all["command_map"] = m;
    }

    std::optional<CalibrationFrames> frames;
    if (const toml::node* node = cfg.table().get("calibration_frames")) {
        if (!instrument.files())
            detail::fail<ConfigError>(cfg.where(*node, "calibration_frames"), "[calibration_frames] only with [instrument] kind = \"files\" "
                                      "(a simulation's images are normalised already)", "kind = \"simulated\"");
        const Section fr_s(cfg, "calibration_frames", {"background_file", "flat_file", "bad_pixel_file", "psf_file", "psf_exposure_s",
                                                       "nd_transmission", "exposure_s"});
        CalibrationFrames f;
        json fj;
        const auto frame = [&](const std::string& key, bool required) {
            const auto path = required ? std::optional(fr_s.required_file(key, "(a frame on the [detector] grid)")) : fr_s.file(key);
            if (!path) return Image();
            FitsData data = read_fits(*path);
            if (data.planes.size() != 1 || data.planes[0].rows() != detector.rows() || data.planes[0].cols() != detector.cols())
                detail::fail<FileError>(path->string(), "one " + std::to_string(detector.rows()) + " x " + std::to_string(detector.cols()) +
                                        " frame on the [detector] grid");
            fj[key] = path->string();
            fj[key + "_digest"] = file_digest(*path);
            if (key == "psf_file") {  // its exposure and neutral density, when the file says them
                if (data.keywords.count("EXPTIME")) f.psf_exposure_s = data.number("EXPTIME");
                if (data.keywords.count("NDTRANS")) f.nd_transmission = data.number("NDTRANS");
            }
            return std::move(data.planes[0]);
        };
        f.background_rate = frame("background_file", true);
        f.flat = frame("flat_file", false);
        f.bad_pixels = frame("bad_pixel_file", false);
        f.psf = frame("psf_file", true);
        f.psf_exposure_s = fr_s.number("psf_exposure_s", f.psf_exposure_s, positive, "a positive exposure of the PSF frame in s (or EXPTIME in its file)");
        f.nd_transmission = fr_s.number("nd_transmission", f.nd_transmission, [](double v) { return v > 0 && v <= 1; },
                                        "the PSF frame's neutral-density transmission in (0, 1] (or NDTRANS in its file)");
        f.exposure_s = fr_s.number("exposure_s", 0.0, positive, "the positive exposure in s of every image the bench sends");
        if (f.psf_exposure_s <= 0) fr_s.fail("psf_exposure_s", "the PSF frame's exposure in s (here, or EXPTIME in its file)", "neither");
        if (f.nd_transmission <= 0) fr_s.fail("nd_transmission", "the PSF frame's neutral-density transmission (here, or NDTRANS in its file)", "neither");
        if (f.exposure_s <= 0) fr_s.fail("exposure_s", "the exposure in s of every image the bench sends", "nothing");
        // every frame is checked now, before anything is written (the peak fraction comes with the model)
        (void)f.calibration(1.0);
        fj.update({{"psf_exposure_s", f.psf_exposure_s}, {"nd_transmission", f.nd_transmission}, {"exposure_s", f.exposure_s}});
        all["calibration_frames"] = fj;
        frames = std::move(f);
    }

    const Section cen_s(cfg, "centring", {"before_loop", "placement_file", "patterns"});
    CentringSettings centring;
    centring.before_loop = cen_s.boolean("before_loop", false);
    centring.placement_file = cen_s.file("placement_file");
    if (centring.before_loop && centring.placement_file)
        cen_s.fail("placement_file", "either a placement file or before_loop = true, not both", "both");
    {
        const DmGeometry& probing = dms[probe_dm];
        const double nyquist = 0.5 * probing.actuators_across;
        // each spot, with the centroid's reach of 1.5 λ/D, must lie on the detector
        const double reach = 0.5 * std::min(detector.rows(), detector.cols()) / detector.pixels_per_lambda_d() - 1.5;
        const auto rows = cen_s.number_rows("patterns", 3, [&](const std::vector<double>& r) {
            return r[0] > 0 && r[0] < nyquist && r[0] < reach && r[1] > 0 && r[1] <= 100 && std::abs(r[2]) <= 360; },
            "[cycles per pupil, amplitude nm, angle degrees] rows: 0 < cycles < " + std::to_string(std::min(nyquist, reach)) +
            " (the DM's Nyquist frequency and the detector's edge less 1.5 λ/D), 0 < amplitude <= 100 nm, |angle| <= 360°");
        for (const auto& r : rows) centring.patterns.push_back({.cycles = r[0], .angle_rad = r[2] * pi / 180, .amplitude_m = r[1] * 1e-9});
        if (centring.patterns.empty()) {
            const double cycles = std::min(10.0, std::floor(std::min(nyquist, reach) - 1));
            if (cycles < 2 && (centring.before_loop || centring.placement_file))
                cen_s.fail("patterns", "a detector and a DM wide enough for satellite spots at 2 λ/D or more", "none fits");
            for (double angle : {0.0, 90.0}) centring.patterns.push_back({.cycles = cycles, .angle_rad = angle * pi / 180, .amplitude_m = 10e-9});
        }
        if (centring.patterns.size() < 2) cen_s.fail("patterns", "at least 2 patterns (their scatter is the measurement's uncertainty)", "1");
    }
    if (centring.registers()) {
        if (bandwidth_nm > 0) cen_s.fail(centring.before_loop ? "before_loop" : "placement_file",
                                         "no centring over a band ([optics] bandwidth_nm = 0: the registration is monochromatic)", "a band");
        if (control.estimator == "perfect")
            cen_s.fail(centring.before_loop ? "before_loop" : "placement_file",
                       "no centring with [estimator] kind = \"perfect\" (it reads the simulation's field on the model's own grid)", "\"perfect\"");
    }
    json cen = {{"before_loop", centring.before_loop}, {"patterns", json::array()}};
    for (const auto& p : centring.patterns) cen["patterns"].push_back({p.cycles, p.amplitude_m * 1e9, p.angle_rad * 180 / pi});
    if (centring.placement_file) cen.update({{"placement_file", centring.placement_file->string()}, {"placement_file_digest", file_digest(*centring.placement_file)}});
    all["centring"] = cen;

    const Section cal_s(cfg, "calibration", {"enabled", "after", "every", "basis", "refinement", "phase_prior_nm", "log_amplitude_prior",
                                             "fit_amplitude", "iterations", "exposures"});
    CalibrationSettings& cal = control.calibration;
    cal.enabled = cal_s.boolean("enabled", false);
    if (cal.enabled && bandwidth_nm > 0 && control.estimator_mode == "broadband")
        cal_s.fail("enabled", "false with [estimator] mode = \"broadband\" (over a band the calibration fits each sub-band camera's images)", "true");
    cal.after = static_cast<int>(cal_s.integer("after", 1, [](auto v) { return v >= 1 && v <= 100000; }, "an iteration in [1, 100000]"));
    cal.every = static_cast<int>(cal_s.integer("every", 3, [](auto v) { return v >= 0 && v <= 100000; }, "a period in [0, 100000] (0: once)"));
    cal.basis = cal_s.choice("basis", "fine", {"fine", "dm", "pixels"});
    cal.refinement = static_cast<int>(cal_s.integer("refinement", 2, [](auto v) { return v >= 1 && v <= 8; }, "1 to 8 functions per actuator pitch"));
    CalibrationOptions& co = cal.options;
    const double phase_prior_nm = cal_s.number("phase_prior_nm", co.phase_rms_rad * wavelength_m / (2 * pi) * 1e9,
                                               [](double v) { return v >= 1e-3 && v <= 1e6; }, "a prior rms in [0.001, 1e6] nm");
    co.phase_rms_rad = phase_prior_nm * 1e-9 * 2 * pi / wavelength_m;
    co.log_amplitude_rms = cal_s.number("log_amplitude_prior", co.log_amplitude_rms, [](double v) { return v >= 1e-6 && v <= 100; },
                                        "a prior rms of the log-amplitude in [1e-6, 100]");
    co.fit_log_amplitude = cal_s.boolean("fit_amplitude", true);
    co.max_iterations = static_cast<int>(cal_s.integer("iterations", co.max_iterations, [](auto v) { return v >= 1 && v <= 100000; },
                                                       "1 to 100000 optimiser iterations"));
    cal.exposures = static_cast<std::size_t>(cal_s.integer("exposures", 64, [](auto v) { return v >= 1 && v <= 10000; },
                                                           "1 to 10000 images kept"));
    if (cal.basis == "pixels") co.prior = CalibrationOptions::Prior::power_law;
    // the images' own noise sets the fit's weights; saturated and bad pixels stay out of it as out of the estimate
    if (noise.peak_photons_per_second > 0) {
        co.peak_photons = noise.peak_photons_per_second * noise.exposure_s;
        co.read_noise_e = noise.read_noise_e;
    }
    co.saturation = control.pairwise.saturation;
    co.bad_pixels = control.pairwise.bad_pixels;

    all["model"] = model;
    all["aberrations"] = ab;
    all["probes"] = pr;
    est["mode"] = control.estimator_mode;
    all["estimator"] = est;
    all["band"] = {{"center_nm", wavelength_m * 1e9}, {"bandwidth_nm", bandwidth_nm}, {"fractional_width", bandwidth_nm * 1e-9 / wavelength_m},
                   {"wavelengths", wavelengths}, {"subbands", subbands}, {"spectrum", "flat (equal photons per unit wavelength)"}};
    all["control"] = {{"subbands", subbands}, {"regularization", reg}, {"modes", modes}, {"tikhonov", alpha}, {"tikhonov_scale", "relative to the largest singular value"},
                      {"schedule", schedule}, {"gain", control.efc.gain}, {"iterations", control.iterations},
                      {"relinearize_every", control.relinearize_every}, {"model_steps", control.model_steps}, {"model_iterations", control.model_iterations}, {"max_rising", control.max_rising},
                      {"max_rise_factor", control.max_rise_factor}, {"stroke_limit_nm", control.efc.stroke_limit_m * 1e9},
                      {"step_limit_nm", control.efc.step_limit_m * 1e9},
                      {"spatial_weights", rings_json}};
    all["calibration"] = {{"enabled", cal.enabled}, {"after", cal.after}, {"every", cal.every}, {"basis", cal.basis},
                          {"refinement", cal.refinement}, {"phase_prior_nm", phase_prior_nm}, {"log_amplitude_prior", co.log_amplitude_rms},
                          {"fit_amplitude", co.fit_log_amplitude}, {"iterations", co.max_iterations}, {"exposures", cal.exposures},
                          {"weights_peak_photons", co.peak_photons}, {"weights_read_noise_e", co.read_noise_e}};
    if (instrument.files()) all["simulated_bench"] = simulated_json;
    else all["noise"] = noise_json;
    all["configuration_file"] = cfg.path().string();
    const std::string hash = hex(fnv1a(cfg.text()));
    all["configuration_hash"] = hash;

    Experiment x{grid, detector, wavelength_m, bandwidth_nm * 1e-9 / wavelength_m, wavelengths, diameter_m, pupil, apodizer, stop, fpm, dm, std::move(truth), dark_hole,
                 std::move(probes), control, noise, std::move(model), std::move(all), hash};
    x.fpm_kind = fpm_kind;
    x.vortex_charge = charge;
    x.instrument = instrument;
    x.simulated_bench = std::move(simulated);
    x.command_map = std::move(command_map);
    x.centring = std::move(centring);
    x.frames = std::move(frames);
    x.draw_dark_hole = draw_dark_hole;
    x.dms = std::move(dms);
    x.dm_distances_m = std::move(distances);
    x.beam_diameter_m = beam_diameter_m;
    x.probe_dm = probe_dm;
    return x;
}

}  // namespace darkhole::program
