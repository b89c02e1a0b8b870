#pragma once
// Room `experiment`: an experiment as data. `ExperimentSpec` is composed of the option structs the other rooms
// own (grids, maps, DM geometries, aberrations, pair-wise, EFC, calibration and noise options) plus the few
// settings only an experiment has (which instrument, centring, frames, outputs). Every front-end (the `darkhole`
// program, Python, an instrument's own software) fills one and hands it to `run_experiment` (run.hpp).

#include <nlohmann/json.hpp>

#include <cstdint>
#include <filesystem>
#include <optional>
#include <string>
#include <variant>
#include <vector>

#include "darkhole/darkhole.hpp"
#include "darkhole/experiment/detail/digest.hpp"

namespace darkhole {

/// A configuration error: names the file (or the spec's field), the key and what was expected.
class ConfigError : public Error {
public:
    using Error::Error;
};

/// How the controller's model is calibrated from the loop's own images.
struct CalibrationSettings {
    /// Calibrate the controller's model from the loop's images.
    bool enabled = false;
    /// The first calibration runs after this iteration.
    int after = 1;
    /// Then every this many iterations (0: once).
    int every = 3;
    /// "fine" (Gaussians `refinement` times as dense as the DM's actuators), "dm" (its influence functions) or
    /// "pixels" (one per pupil pixel, with the power-law prior).
    std::string basis = "fine";
    /// The Gaussians' density relative to the actuators, for `basis` "fine".
    int refinement = 2;
    /// The fit's prior, noise weights and search.
    CalibrationOptions options = {};
    /// The latest exposures the fit keeps.
    std::size_t exposures = 64;
    /// Over a band: each sub-band camera modelled at its centre wavelength, or at every simulated wavelength in it.
    SubBandFit sub_band_fit = SubBandFit::centre;
    /// The search runs first on the model with this many pupil pixels merged per side (1: on the model alone), then
    /// `options.refine_iterations` on the model itself. ([calibration] search_pupil_pixels sets it.)
    int coarse_binning = 1;
    /// The coarse search images in single precision (`CalibrationOptions::single_precision`; [calibration]
    /// search_precision).
    bool coarse_single_precision = true;
    /// After each calibration the controller's Jacobian is recomputed on the calibrated model too (else only the
    /// estimator follows it).
    bool relinearize_controller = true;
};

/// The instrument: the simulation in process, or a bench behind two folders (`FileExchangeInstrument`).
struct InstrumentSettings {
    /// "simulated" (in process) or "files" (a bench behind two folders).
    std::string kind = "simulated";
    /// The folder commands are written to.
    std::filesystem::path outbox;
    /// The folder images are read from.
    std::filesystem::path inbox;
    /// How long to wait for each image, seconds.
    double timeout_s = 60.0;
    /// Whether the bench is behind files.
    [[nodiscard]] bool files() const { return kind == "files"; }
};

/// The bench `simulate_bench` plays on the far side of the folders: its true aberrations, its noise, where its
/// detector sits, and how many images it answers before it goes away (0: until told to stop).
struct SimulatedBenchSettings {
    /// The bench's true aberrations.
    Aberrations truth;
    /// The bench's noise.
    NoiseOptions noise;
    /// The bench's drift, stepped once per image it serves (none by default).
    DriftOptions drift = {};
    /// Detector shift along x, pixels.
    double offset_x_px = 0.0;
    /// Detector shift along y, pixels.
    double offset_y_px = 0.0;
    /// Detector rotation, degrees counter-clockwise.
    double rotation_deg = 0.0;
    /// Images answered before the bench goes away (0: until told to stop).
    long images = 0;
    /// Images in detector counts instead of normalised intensity: (I · peak rate · flat + dark) · exposure, the
    /// peak rate being `noise.peak_photons_per_second` (one count per photon), with bad pixels hot or dead; and the
    /// frames a calibration needs.
    bool counts = false;
    /// Flat-field rms (fraction).
    double flat_rms = 0.03;
    /// Dark current, counts per second.
    double dark_counts_per_s = 20.0;
    /// Transmission of the neutral density the PSF frame is taken through.
    double nd_transmission = 1e-3;
    /// Exposure of the PSF frame, seconds.
    double psf_exposure_s = 0.01;
    /// Bad pixels, hot or dead.
    long bad_pixels = 10;
    /// Seed of the flat and the bad pixels.
    std::uint64_t defects_seed = 5;
    /// The off-axis PSF frame through the bench's aberrations (as a bench measures it: normalised intensity is then
    /// relative to the aberrated peak), or without them (the simulation's own reference, for comparisons with it).
    bool psf_through_aberrations = true;
};

/// The bench's images arrive in counts and are calibrated to normalised intensity (`DetectorCalibration`):
/// background rate, flat, bad pixels, and the off-axis PSF through a neutral density.
struct CalibrationFrames {
    /// Background rate, counts per second per pixel.
    Image background_rate;
    /// Flat field (relative gain per pixel).
    Image flat;
    /// Bad-pixel map (non-zero: bad).
    Image bad_pixels;
    /// The off-axis PSF frame, counts.
    Image psf;
    /// Exposure of the PSF frame, seconds.
    double psf_exposure_s = 0.0;
    /// Transmission of the neutral density the PSF frame is taken through.
    double nd_transmission = 0.0;
    /// Exposure of the science images, seconds.
    double exposure_s = 0.0;
    /// Over a band with a camera per sub-band: each camera's frames, in the band's order (the planes of the frame
    /// cubes; a single frame is every camera's); empty for one camera.
    std::vector<CalibrationFrames> cameras = {};
    /// The calibration, the off-axis peak rate measured from `psf` with the brightest-pixel fraction the model
    /// predicts for where the star falls on the pixels.
    [[nodiscard]] DetectorCalibration calibration(double peak_fraction) const {
        return {background_rate, flat, bad_pixels,
                DetectorCalibration::measure_peak(psf, psf_exposure_s, nd_transmission, peak_fraction, background_rate, flat, bad_pixels)};
    }
};

/// Satellite spots find the star on the detector, its sampling and rotation before the loop (or a placement file
/// an earlier centring wrote says them), and the model is registered on that placement.
struct CentringSettings {
    /// Centre before the loop with satellite spots.
    bool before_loop = false;
    /// A placement an earlier centring wrote (placement.json), instead of measuring.
    std::optional<std::filesystem::path> placement_file;
    /// Cosines on the probing DM, all applied at once: ±cycles λ/D along each angle.
    std::vector<CosinePattern> patterns;
    /// The run registers its model on a placement (measured or read).
    [[nodiscard]] bool registers() const { return before_loop || placement_file.has_value(); }
};

/// How the loop is run.
struct ControlSettings {
    /// "pairwise" or "perfect" (the simulation's own field).
    std::string estimator = "pairwise";
    /// Over a band: "per_subband" (a camera per sub-band, pair-wise estimation in each) or "broadband" (one camera,
    /// the probe model summed over the band).
    std::string estimator_mode = "per_subband";
    /// Sub-bands the controller works in (1 in monochromatic light).
    int subbands = 1;
    /// Probes' invertibility threshold, adaptive heights and bad-pixel handling.
    PairwiseOptions pairwise = {};
    /// Truncated SVD (modes) or Tikhonov (α relative to s_max).
    std::variant<TruncatedSvd, Tikhonov> regularization = TruncatedSvd{sphere::modes_half_dark_hole};
    /// A relax-and-bump Tikhonov schedule (`RelaxAndBump`) instead of a fixed α.
    bool relax_and_bump = false;
    /// "efc": `Efc` on the model's Jacobian; "adjoint": `AdjointEfc`, the same Tikhonov step from the model's adjoint,
    /// no Jacobian formed, the stroke and step limits as bounds.
    std::string method = "efc";
    /// The adjoint solver's tolerance and iteration budget.
    AdjointEfcOptions adjoint = {};
    /// Gain, stroke and step limits, per-DM options.
    EfcOptions efc = {};
    /// Rings of the dark hole (in λ/D at the centre wavelength) whose intensity counts more in the EFC cost.
    std::vector<RadialWeight> spatial_weights = {};
    /// Iterations of the loop.
    int iterations = 10;
    /// Re-linearise every this many iterations (0: never).
    int relinearize_every = 0;
    /// Steps through the model per correction (`Efc::correct_through`; 1: the linear EFC step).
    int model_steps = 1;
    /// Corrections on the model per image, each re-linearised (`LoopOptions::model_iterations`; 1: one per image).
    int model_iterations = 1;
    /// The divergence guard: iterations in a row above the best before returning to it (0: off).
    int max_rising = 2;
    /// The divergence guard: a rise by this factor over the best returns to it at once (0: off).
    double max_rise_factor = 0.0;
    /// "ideal": the controller's Jacobian is the model's; "truth": it knows the simulation's aberrations (a diagnostic;
    /// over a band the band's estimator and calibration start from them too).
    std::string jacobian_model = "ideal";
    /// The model calibration.
    CalibrationSettings calibration = {};
};

/// Keeping the dark hole after the loop (`[maintenance]`): the simulated bench drifts, and the dark hole is held for a
/// number of exposures by EFC on an extended Kalman filter's estimate, next to the references (the open loop under the
/// same drift, the perfect estimator, pair-wise re-probing) and, if asked, at other fluxes.
struct MaintenanceSettings {
    /// Hold the dark hole after the loop.
    bool enabled = false;
    /// Images the maintenance runs for.
    long images = 500;
    /// Exposure of each image, seconds.
    double exposure_s = 1.0;
    /// Flux at the off-axis PSF's peak, photons per second.
    double photons_per_second = 1e7;
    /// Read noise, electrons rms.
    double read_noise_e = 0.0;
    /// Seed of the images' noise.
    std::uint64_t seed = 3;
    /// The bench's drift (actuators 0.3 nm per √image by default, seed 7). \hideinitializer
    DriftOptions drift = {.actuator_m_per_sqrt_image = 0.3e-9, .seed = 7};
    /// The maintenance's controller: EFC on the Jacobian at the loop's last command, with this gain.
    double gain = 0.5;
    /// Its Tikhonov α (relative to s_max).
    double tikhonov = 0.1;
    /// The filter's dither and its model's error (`EkfOptions`; by default a dither of 4 × its uncertainty and a 25 %
    /// model error); its drift and noise are the bench's. \hideinitializer
    EkfOptions ekf = {.dither_uncertainty = 4.0, .model_error = 0.25};
    /// The filter starts from a pair-wise estimate at the loop's last command with this relative variance.
    double start_relative_variance = 0.25;
    /// Pair-wise re-probing (a reference): an estimate every this many steps.
    int reprobe_every = 10;
    /// Run the references (open loop, perfect estimator, pair-wise re-probing) besides the EKF.
    bool references = true;
    /// Means are taken over the images after this one.
    long average_from = 100;
    /// Further fluxes (photons per second) at which the EKF, re-probing and the perfect estimator run again.
    std::vector<double> flux_scan = {};
};

/// The dark hole's shape in λ/D, drawn on whichever detector grid the images arrive on.
struct DarkHoleShape {
    /// "half", "full" or "annulus".
    std::string shape = "half";
    /// The side of the star a half dark hole lies on.
    Side side = Side::bottom;
    /// Inner edge (half: distance from the star; full: the FPM's radius), λ/D.
    double inner_edge_lambda_d = 2.85;
    /// Depth of a half dark hole away from the star, λ/D.
    double depth_lambda_d = 13.0;
    /// Width of a half dark hole, or side of a full one, λ/D.
    double width_lambda_d = 31.0;
    /// Outer radius of an annulus, λ/D.
    double outer_lambda_d = 15.85;
    /// The region on grid `g`.
    [[nodiscard]] Region draw(const FocalGrid& g) const {
        if (shape == "half") return half_dark_hole(g, side, inner_edge_lambda_d, depth_lambda_d, width_lambda_d);
        if (shape == "full") return full_dark_hole(g, width_lambda_d).minus(annulus(g, 0.0, std::max(inner_edge_lambda_d, 1e-9)));
        return annulus(g, inner_edge_lambda_d, outer_lambda_d);
    }
};

/// Everything a run needs: the bench (optics, band, DMs, coronagraph and masks), the simulated truth, the dark hole,
/// the probes, the loop's settings and where its images come from.
struct ExperimentSpec {
    /// The pupil grid of every pupil-plane map.
    PupilGrid pupil_grid;
    /// The model's detector grid.
    FocalGrid detector;
    /// The centre wavelength, m.
    double wavelength_m;
    /// The band's width as a fraction of `wavelength_m` (0: monochromatic), and the wavelengths simulated over it.
    double fractional_bandwidth = 0.0;
    /// Wavelengths simulated over the band (1: monochromatic).
    int wavelengths = 1;
    /// The telescope's diameter D, m (sets λ/D on sky).
    double diameter_m;
    /// Entrance pupil transmission on `pupil_grid`.
    Image pupil;
    /// Apodizer transmission on `pupil_grid`.
    Image apodizer;
    /// Lyot stop transmission on `pupil_grid`.
    Image lyot_stop;
    /// The opaque focal-plane mask (for `fpm_kind` "opaque_disk").
    OpaqueDisk fpm;
    /// The first DM's geometry.
    DmGeometry dm;
    /// The simulation's true aberrations (unknown to the controller's model).
    Aberrations truth_aberrations;
    /// The dark hole on `detector` (or on the placed detector once centred).
    Region dark_hole;
    /// The probe commands (heights, m).
    std::vector<Vector> probes;
    /// How the loop runs.
    ControlSettings control;
    /// The simulated instrument's noise.
    NoiseOptions noise;
    /// What the controller's model depends on (the Jacobian cache key is its digest).
    nlohmann::json model_description;
    /// The whole experiment, resolved, for summary.json.
    nlohmann::json description;
    /// Digest of the configuration text with overrides: CFGHASH in every FITS file.
    std::string config_hash;
    /// Every DM in command order (`dm` is the first), its distance from the pupil plane, and the pupil's diameter on
    /// them.
    std::vector<DmGeometry> dms = {};
    /// Each DM's distance from the pupil plane, m (0: in it).
    std::vector<double> dm_distances_m = {};
    /// The pupil's diameter on the DMs, m (needed when a DM is out of the pupil).
    double beam_diameter_m = 0.0;
    /// The DM the probes are applied with (0-based).
    std::size_t probe_dm = 0;
    /// "opaque_disk" (the Lyot coronagraph, `fpm`), or a phase mask ("vortex", "four_quadrant").
    std::string fpm_kind = "opaque_disk";
    /// The vortex's charge (for `fpm_kind` "vortex").
    int vortex_charge = 2;
    /// Where the images come from.
    InstrumentSettings instrument = {};
    /// The bench `simulate_bench` plays.
    SimulatedBenchSettings simulated_bench = {};
    /// Heights to the bench's own commands, applied to every command written to the outbox.
    std::optional<LinearCommandMap> command_map = {};
    /// Centring before the loop.
    CentringSettings centring = {};
    /// Calibration frames: the bench's images arrive in counts.
    std::optional<CalibrationFrames> frames = {};
    /// The dark hole's shape: `dark_hole` is it drawn on `detector` (or on the placed detector once centred).
    DarkHoleShape dark_hole_shape = {};
    /// Over a band: after the loop, image the final command with about twice the wavelengths and report the change.
    bool sampling_check = false;
    /// Holding the dark hole after the loop.
    MaintenanceSettings maintenance = {};
    /// The configuration as text (overrides applied) and its file, written beside the results as config.toml.
    std::string config_text = {};
    /// The configuration file (relative paths are relative to its folder).
    std::filesystem::path config_file = {};
    /// Where the detector sits, once centred or read: `dark_hole` is then on its grid and `registration` resamples
    /// the model there.
    std::optional<DetectorPlacement> placement = {};
    /// The model's resampling on the placed detector.
    std::optional<Registration> registration = {};
    /// Over a band with a camera per sub-band: each sub-band model's resampling on the placed detector, in the band's
    /// order (`sub_band_registrations`).
    std::vector<Registration> sub_band_registrations = {};

    /// The grid the images arrive on: the model's `detector`, or the placed one.
    [[nodiscard]] FocalGrid image_grid() const { return registration ? registration->dark_hole().grid() : detector; }
    /// Registers `model` on the detector `p` describes: the dark hole is drawn again on its grid, and the placement
    /// becomes part of what the Jacobian depends on.
    /// Over a band with a camera per sub-band, `p` is the placement at the centre wavelength, and each sub-band's
    /// model is registered on the detector at its own sampling (`sub_band_registrations`).
    template <class C>
    void place_detector(const DetectorPlacement& p, const OpticalModel<C>& model) {
        // the pixels of the dark hole the model's grid reaches (with the resampling's margin)
        const FocalGrid placed = p.detector_grid(detector.rows(), detector.cols());
        dark_hole = dark_hole_shape.draw(placed) & covered_by(model.focal_grid(), p);
        if (dark_hole.empty())
            detail::fail<ConfigError>("[dark_hole]", "a dark hole with pixels on the placed detector that the model's grid covers", "an empty region");
        registration = Registration::of(model, p, dark_hole);
        sub_band_registrations.clear();
        if (const std::vector<double> ratios = sub_band_ratios(); !ratios.empty())
            sub_band_registrations = Registration::over_band(model.focal_grid(), detail::detector_band_limit(model), p, dark_hole, ratios);
        placement = p;
        model_description["placement"] = {{"star_px", {p.star.x, p.star.y}}, {"pixels_per_lambda_d", p.pixels_per_lambda_d},
                                          {"rotation_rad", p.rotation_rad}};
    }

    /// Over a band with a camera per sub-band: each sub-band model's wavelength over the centre wavelength, in the
    /// band's order; empty otherwise.
    [[nodiscard]] std::vector<double> sub_band_ratios() const {
        std::vector<double> ratios;
        if (sub_band_filter_centres().empty()) return ratios;
        const Band simulated = band();  // kept: a range over a temporary's member would dangle
        for (const SubBand& sub : simulated.sub_bands()) ratios.push_back(sub.center_m / wavelength_m);
        return ratios;
    }
    /// The pixels of the detector placed by `p` whose resampling stencils fall inside `model_grid`, in every sub-band
    /// over a band (each sees both grids at its own sampling).
    [[nodiscard]] Region covered_by(const FocalGrid& model_grid, const DetectorPlacement& p) const {
        const FocalGrid placed = p.detector_grid(detector.rows(), detector.cols());
        Region covered = Registration::coverable_region(model_grid, p, placed);
        for (const double r : sub_band_ratios()) {
            const DetectorPlacement seen = p.at_wavelength_ratio(r);
            covered = covered & Registration::coverable_region(model_grid.at_wavelength_ratio(r), seen, seen.detector_grid(detector.rows(), detector.cols())).on(placed);
        }
        return covered;
    }

    /// The coronagraph: `LyotCoronagraph` for the opaque disk, `PhaseMaskCoronagraph<AnyPhaseMask>` for both phase
    /// masks.
    template <class C>
    [[nodiscard]] C coronagraph() const {
        if constexpr (std::is_same_v<C, LyotCoronagraph>) {
            return {pupil_grid, detector, fpm, lyot_stop};
        } else {
            const AnyPhaseMask mask = fpm_kind == "vortex" ? AnyPhaseMask(VortexMask(vortex_charge)) : AnyPhaseMask(FourQuadrantMask{});
            return {pupil_grid, detector, mask, lyot_stop};
        }
    }
    /// The controller's model: the bench as the controller believes it (no aberrations).
    template <class C>
    [[nodiscard]] OpticalModel<C> model() const {
        C coronagraph = this->coronagraph<C>();
        if (dms.size() <= 1 && (dm_distances_m.empty() || dm_distances_m.front() == 0.0))
            return {std::move(coronagraph), pupil * apodizer, DeformableMirror(pupil_grid, dm), wavelength_m};
        std::vector<PlacedDm> placed;
        for (std::size_t i = 0; i < dms.size(); ++i) placed.push_back({DeformableMirror(pupil_grid, dms[i]), dm_distances_m[i]});
        return {std::move(coronagraph), pupil, apodizer, std::move(placed), beam_diameter_m, wavelength_m};
    }
    /// The same experiment with `factor` × `factor` pupil pixels merged into one in every pupil-plane map (the
    /// coarse model of a calibration's first search).
    [[nodiscard]] ExperimentSpec binned_pupil(int factor) const {
        ExperimentSpec coarse = *this;
        coarse.pupil_grid = pupil_grid.binned(factor);
        for (Image* map : {&coarse.pupil, &coarse.apodizer, &coarse.lyot_stop}) *map = binned(*map, pupil_grid, factor);
        coarse.truth_aberrations = binned(truth_aberrations, pupil_grid, factor);
        return coarse;
    }
    /// λ/D ↔ milliarcseconds at `wavelength_m` through `diameter_m`.
    [[nodiscard]] AngularScale angular_scale() const { return {wavelength_m, diameter_m}; }
    /// Light over a band (`fractional_bandwidth` above 0).
    [[nodiscard]] bool broadband() const { return fractional_bandwidth > 0; }
    /// The simulated band: `control.subbands` sub-bands holding `wavelengths` wavelengths, a flat spectrum.
    [[nodiscard]] Band band() const {
        return broadband() ? Band::with_wavelengths(wavelength_m, fractional_bandwidth, control.subbands, wavelengths) : Band::monochromatic(wavelength_m);
    }
    /// The centre of each sub-band camera's filter [m]: the band cut into `control.subbands` equal sub-bands, bluest
    /// first (what a cube of sub-band images behind files names its planes by); empty for one camera (one wavelength,
    /// or broadband probing). The model images a sub-band at the mean of its simulated wavelengths, which may differ.
    [[nodiscard]] std::vector<double> sub_band_filter_centres() const {
        std::vector<double> centres;
        if (!broadband() || control.estimator_mode == "broadband") return centres;
        // the middles of the equal sub-bands, as the one-sample uniform band models them
        const Band filters = Band::uniform(wavelength_m, fractional_bandwidth, control.subbands);
        for (const SubBand& sub : filters.sub_bands()) centres.push_back(sub.center_m);
        return centres;
    }
    /// Each camera's share of the light in the simulated bench: {1} for one camera (one wavelength, or broadband
    /// probing), else one per sub-band of `band()`.
    [[nodiscard]] std::vector<double> camera_weights() const {
        if (!broadband() || control.estimator_mode == "broadband") return {1.0};
        const Band simulated = band();  // kept: a range over a temporary's member would dangle
        std::vector<double> weights;
        for (const SubBand& s : simulated.sub_bands()) weights.push_back(s.weight());
        return weights;
    }
    /// The basis the calibration fits the aberrations on.
    template <class C>
    [[nodiscard]] CalibrationBasis calibration_basis(const OpticalModel<C>& model) const {
        const std::string& b = control.calibration.basis;
        if (b == "dm") return CalibrationBasis::influence_functions(model.dm(), model.entrance_amplitude());
        if (b == "pixels") return CalibrationBasis::pixels(pupil_grid, model.entrance_amplitude());
        return CalibrationBasis::finer_than(model.dm(), model.entrance_amplitude(), control.calibration.refinement);
    }
    /// The Jacobian cache key: the digest of what the controller's model depends on.
    [[nodiscard]] std::string jacobian_key() const { return detail::hex(detail::fnv1a(model_description.dump())); }
};

}  // namespace darkhole
