#pragma once
// The reference case: VLT/SPHERE IRDIS in H3 with the APO1-ALC2 APLC and the 41×41 HODM
// (Potier et al. 2020, A&A 638, A117). Examples and benchmarks default to it.

#include <cstdint>
#include <vector>

#include "darkhole/masks/masks.hpp"
#include "darkhole/optics/optical_model.hpp"

namespace darkhole::sphere {

inline constexpr double wavelength_m = 1667e-9;  // H3
inline constexpr double bandwidth_m = 54e-9;
inline constexpr double diameter_m = 8.0;
inline constexpr double mas_per_pixel = 12.25;  // IRDIS
inline constexpr double fpm_diameter_mas = 185.0;  // ALC2
inline constexpr double exposure_s = 0.83;  // internal source
inline constexpr double ncpa_rms_m = 70e-9;  // ZELDA measurement
inline constexpr double amplitude_rms = 0.08;
inline constexpr double probe_height_m = 400e-9;
inline constexpr double loop_gain = 0.5;
inline constexpr int modes_half_dark_hole = 700;
inline constexpr int modes_full_dark_hole = 800;

/// λ/D ↔ mas at H3 on the 8 m pupil (≈ 43 mas per λ/D).
inline AngularScale angular_scale() { return {wavelength_m, diameter_m}; }
/// ALC2 radius, 92.5 mas ≈ 2.15 λ/D.
inline double fpm_radius_lambda_d() { return angular_scale().to_lambda_d(0.5 * fpm_diameter_mas); }
/// IRDIS sampling at H3, ≈ 3.5 pixels per λ/D.
inline double detector_pixels_per_lambda_d() { return angular_scale().pixels_per_lambda_d(mas_per_pixel); }

/// Light source: the internal source sees a plain circular aperture, the sky the VLT pupil.
enum class Source { internal, on_sky };

/// Six dead HODM actuators (row, column on the 41×41 grid). SPHERE has at least six; their published map is
/// not in the paper, so these positions are illustrative: replace them with your DM's own map.
inline std::vector<DeadActuator> dead_actuators() {
    const std::pair<int, int> at[] = {{8, 14}, {11, 29}, {19, 6}, {27, 34}, {32, 12}, {35, 24}};
    std::vector<DeadActuator> dead;
    for (auto [row, col] : at) dead.push_back({row * 41 + col, 0.0});
    return dead;
}

/// How the SPHERE bench is sampled and which source lights it.
struct BenchOptions {
    Source source = Source::internal;
    int pupil_pixels = 256;
    /// Detector array size: 128 pixels span ±18 λ/D, enough for the 31 λ/D full dark hole.
    int detector_pixels = 128;
    /// One power iteration gives the 58 % off-axis throughput the paper quotes for APO1-ALC2.
    int apodizer_iterations = 1;
    bool dead_actuators = true;
};

/// All the pieces of the SPHERE bench.
struct Bench {
    PupilGrid pupil_grid;
    FocalGrid detector;
    /// The entrance pupil: the VLT's on sky, a clear disk for the internal source.
    Image pupil;
    Image apodizer;
    Image lyot_stop;
    OpaqueDisk fpm;
    DmGeometry dm;

    /// The APLC optical model of this bench (no aberrations: add them with `with_aberrations`).
    [[nodiscard]] OpticalModel<LyotCoronagraph> aplc_model() const {
        return {LyotCoronagraph(pupil_grid, detector, fpm, lyot_stop), pupil * apodizer,
                DeformableMirror(pupil_grid, dm), wavelength_m};
    }
};

/// The SPHERE bench: VLT-designed APLC apodizer, ALC2, the stop with its six dead-actuator patches, HODM.
inline Bench bench(const BenchOptions& options = {}) {
    const PupilGrid grid(options.pupil_pixels, diameter_m);
    const Image vlt = vlt_pupil(grid);
    const OpaqueDisk fpm(fpm_radius_lambda_d());
    // The apodizer is a physical plate designed for the telescope pupil; the internal source sees it too.
    const AplcApodizer apodizer = aplc_apodizer(vlt, grid, fpm, {.iterations = options.apodizer_iterations});
    DmGeometry dm;
    LyotStopGeometry stop;
    if (options.dead_actuators) {
        dm.dead = dead_actuators();
        for (const auto& d : dm.dead) {
            const auto [x, y] = actuator_position(dm, d.index);
            stop.patches.push_back({x, y, 0.05});
        }
    }
    return Bench{grid,
                 FocalGrid(detector_pixels_per_lambda_d(), options.detector_pixels),
                 options.source == Source::on_sky ? vlt : circular_aperture(grid),
                 apodizer.transmission,
                 lyot_stop(grid, stop),
                 fpm,
                 dm};
}

/// The paper's simulated aberrations: 70 nm rms phase and 8 % rms amplitude, power-law PSDs, seeded.
inline Aberrations paper_aberrations(const Bench& bench, std::uint64_t seed = 1) {
    return {.log_amplitude = amplitude_aberration(bench.pupil_grid, bench.pupil, amplitude_rms, {.seed = seed + 1}),
            .phase = phase_aberration(bench.pupil_grid, bench.pupil, ncpa_rms_m, wavelength_m, {.seed = seed})};
}

}  // namespace darkhole::sphere
