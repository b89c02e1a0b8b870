#pragma once
// The simulated SPHERE bench both sides of the file-exchange examples build: the same settings give the same
// true aberrations, the same noise and the same detector placement.

#include "darkhole/darkhole.hpp"

namespace darkhole::file_bench {

struct BenchSettings {
    int pupil_pixels = 256;
    std::uint64_t seed = 1;
    double photons_per_second = 1e9;
    double read_noise_e = 5.0;
    /// The star's offset on the detector from the array's centre, pixels, and the detector's rotation (degrees,
    /// counter-clockwise): a detector placed as no model assumes until centring measures it.
    double offset_x_px = 0.0, offset_y_px = 0.0, rotation_deg = 0.0;
    /// Remove the true phase's tip and tilt: the star stays on the mask, as SPHERE's tip-tilt loop keeps it.
    bool remove_tip_tilt = false;

    [[nodiscard]] bool misplaced() const { return offset_x_px != 0 || offset_y_px != 0 || rotation_deg != 0; }
};

inline sphere::Bench bench(const BenchSettings& s) { return sphere::bench({.source = sphere::Source::internal, .pupil_pixels = s.pupil_pixels}); }

/// The true optics: the paper's aberrations, seeded (without tip and tilt if the settings say so).
inline OpticalModel<LyotCoronagraph> truth(const sphere::Bench& b, const BenchSettings& s) {
    Aberrations ab = sphere::paper_aberrations(b, s.seed);
    if (s.remove_tip_tilt) ab.phase = without_tip_tilt(b.pupil_grid, b.pupil, ab.phase);
    return b.aplc_model().with_aberrations(std::move(ab));
}

/// Where the true detector sits: the bench's detector with the settings' offset and rotation.
inline DetectorPlacement placement(const sphere::Bench& b, const BenchSettings& s) {
    return DetectorPlacement::of(b.detector).moved(s.offset_x_px, s.offset_y_px, s.rotation_deg * pi / 180);
}

inline NoiseOptions noise(const BenchSettings& s) {
    return {.peak_photons_per_second = s.photons_per_second, .exposure_s = sphere::exposure_s, .read_noise_e = s.read_noise_e,
            .seed = s.seed + 1000};
}

/// Calls `f` with the simulated instrument of these settings: the true optics on a detector placed as they say
/// (the exact transform), or on the bench's own detector (two small MFTs) when it is where the model expects it.
template <class F>
void with_instrument(const BenchSettings& s, F&& f) {
    const sphere::Bench b = bench(s);
    if (s.misplaced()) {
        SimulatedInstrument instrument(on_placed_detector(truth(b, s), placement(b, s), b.detector.rows(), b.detector.cols()), noise(s));
        f(instrument);
    } else {
        SimulatedInstrument instrument(truth(b, s), noise(s));
        f(instrument);
    }
}

}  // namespace darkhole::file_bench
