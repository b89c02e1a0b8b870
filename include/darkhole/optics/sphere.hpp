#pragma once
// The reference case: VLT/SPHERE IRDIS in H3 with the APO1-ALC2 APLC and the 41×41 HODM
// (Potier et al. 2020, A&A 638, A117). Examples and benchmarks default to it.

#include <cstdint>
#include <vector>

#include "darkhole/masks/masks.hpp"
#include "darkhole/optics/optical_model.hpp"

namespace darkhole::sphere {

/// IRDIS H3, the paper's wavelength, m.
inline constexpr double wavelength_m = 1667e-9;  // H3
/// H3's bandwidth, m.
inline constexpr double bandwidth_m = 54e-9;
/// The VLT's diameter, m.
inline constexpr double diameter_m = 8.0;
/// IRDIS pixel scale, mas per pixel.
inline constexpr double mas_per_pixel = 12.25;  // IRDIS
/// ALC2's diameter, mas.
inline constexpr double fpm_diameter_mas = 185.0;  // ALC2
/// Exposure on the internal source, seconds.
inline constexpr double exposure_s = 0.83;  // internal source
/// Non-common-path aberrations, rms m (ZELDA's measurement).
inline constexpr double ncpa_rms_m = 70e-9;  // ZELDA measurement
/// Amplitude aberrations, rms fraction.
inline constexpr double amplitude_rms = 0.08;
/// The paper's probe height, m.
inline constexpr double probe_height_m = 400e-9;
/// The paper's loop gain.
inline constexpr double loop_gain = 0.5;
/// EFC modes for the half dark hole.
inline constexpr int modes_half_dark_hole = 700;
/// EFC modes for the full dark hole.
inline constexpr int modes_full_dark_hole = 800;
// A SPHERE+-like second DM (not SPHERE's own optics): a 41 × 41 DM like the HODM, out of the pupil, on a beam of
// 40 mm. Out of the pupil by z, a DM's phase at spatial frequency f (cycles per metre on the DM) comes back to the
// pupil as amplitude in proportion to sin(πλz·f²) (the Talbot effect), so with the pupil DM it corrects amplitude
// on both sides of the star. With D = 40 mm that is 0.79·z rad per metre at the dark hole's outer edge (15.5
// cycles per pupil) and 0.030·z at its inner edge (3 cycles): the inner dark hole wants z large. 0.6 m converts
// 0.47 rad at the edge and 0.018 at 3 cycles; measured (full dark hole, deep preset, 20 iterations): 6.0e-7 at
// 0.15 m, 2.4e-8 at 0.3 m, 5.9e-9 at 0.6 m, 5.3e-9 at 1 m, where the array must widen by 36 pixels a side. After
// the pupil rather than before it (−0.6 m, met before the HODM, as on benches whose out-of-pupil DM comes first):
// every Jacobian column is then cheap (no HODM column goes to the second DM and back), but the same run stops at
// 7.3e-8 (6.6e-8 with the perfect estimator after 14 iterations), so the default stays after the pupil.
/// The pupil's diameter on a second DM, m.
inline constexpr double second_dm_beam_diameter_m = 0.040;
/// A second DM's distance from the pupil, m.
inline constexpr double second_dm_distance_m = 0.6;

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
    /// Internal source or on sky.
    Source source = Source::internal;
    /// Samples across the pupil.
    int pupil_pixels = 256;
    /// Detector array size: 128 pixels span ±18 λ/D, enough for the 31 λ/D full dark hole.
    int detector_pixels = 128;
    /// One power iteration gives the 58 % off-axis throughput the paper quotes for APO1-ALC2.
    int apodizer_iterations = 1;
    /// Include the HODM's dead actuators (illustrative positions).
    bool dead_actuators = true;
    /// Array side of the pupil grid (0: `pupil_pixels`): a DM out of the pupil spreads light beyond the pupil's
    /// edge, which the model keeps only inside the array (see `pupil_grid_for_second_dm`).
    int pupil_grid_pixels = 0;
};

/// The pupil-grid side that keeps what a DM `distance_m` from the pupil spreads beyond the pupil's edge: the pupil
/// plus the propagation's lateral walk (`FresnelPropagator::margin_pixels`) on each side at `longest_wavelength_m`.
inline int pupil_grid_for_second_dm(int pupil_pixels, double distance_m, double beam_diameter_m, double longest_wavelength_m) {
    const int walk = FresnelPropagator::margin_pixels(beam_diameter_m / pupil_pixels, longest_wavelength_m, distance_m);
    return pupil_pixels + 2 * walk;
}

/// All the pieces of the SPHERE bench.
struct Bench {
    /// The pupil grid.
    PupilGrid pupil_grid;
    /// IRDIS's detector grid.
    FocalGrid detector;
    /// The entrance pupil: the VLT's on sky, a clear disk for the internal source.
    Image pupil;
    /// The APO1 apodizer's transmission.
    Image apodizer;
    /// The Lyot stop's transmission.
    Image lyot_stop;
    /// ALC2.
    OpaqueDisk fpm;
    /// The 41 × 41 HODM.
    DmGeometry dm;

    /// The APLC optical model of this bench (no aberrations: add them with `with_aberrations`).
    [[nodiscard]] OpticalModel<LyotCoronagraph> aplc_model() const {
        return {LyotCoronagraph(pupil_grid, detector, fpm, lyot_stop), pupil * apodizer,
                DeformableMirror(pupil_grid, dm), wavelength_m};
    }
    /// The APLC model with two DMs: the HODM in the pupil (DM 1, the command's first 41 × 41 heights) and a second
    /// 41 × 41 DM of the same geometry without dead actuators `distance_m` from it (DM 2; negative: before the pupil,
    /// met first), the pupil `beam_diameter_m` wide on both; the apodizer follows them, in the pupil plane before the mask.
    [[nodiscard]] OpticalModel<LyotCoronagraph> two_dm_model(double distance_m = second_dm_distance_m,
                                                             double beam_diameter_m = second_dm_beam_diameter_m) const {
        DmGeometry second = dm;
        second.dead.clear();
        return {LyotCoronagraph(pupil_grid, detector, fpm, lyot_stop), pupil, apodizer,
                {PlacedDm{DeformableMirror(pupil_grid, dm), 0.0}, PlacedDm{DeformableMirror(pupil_grid, second), distance_m}},
                beam_diameter_m, wavelength_m};
    }
};

/// The SPHERE bench: VLT-designed APLC apodizer, ALC2, the stop with its six dead-actuator patches, HODM.
inline Bench bench(const BenchOptions& options = {}) {
    const PupilGrid grid(options.pupil_pixels, diameter_m, options.pupil_grid_pixels);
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

/// The paper's simulated aberrations: 70 nm rms phase and 8 % rms amplitude, power-law PSDs, seeded. On a grid
/// wider than the pupil (`BenchOptions::pupil_grid_pixels`) the screens are drawn on the pupil-sized grid and
/// placed at its centre, so the same seed gives the same aberrations whatever room the array leaves around it.
inline Aberrations paper_aberrations(const Bench& bench, std::uint64_t seed = 1) {
    const PupilGrid& grid = bench.pupil_grid;
    const int across = grid.pixels_across(), at = (grid.size() - across) / 2;
    const PupilGrid drawn(across, grid.diameter_m());
    const Image pupil = bench.pupil.block(at, at, across, across);
    const auto placed = [&](const Image& map) {
        Image out = Image::Zero(grid.size(), grid.size());
        out.block(at, at, across, across) = map;
        return out;
    };
    return {.log_amplitude = placed(amplitude_aberration(drawn, pupil, amplitude_rms, {.seed = seed + 1})),
            .phase = placed(phase_aberration(drawn, pupil, ncpa_rms_m, wavelength_m, {.seed = seed}))};
}

}  // namespace darkhole::sphere
