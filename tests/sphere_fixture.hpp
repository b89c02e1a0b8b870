#pragma once
// A reduced SPHERE bench for tests: the paper's optics at a coarser pupil sampling and a smaller detector.

#include "darkhole/darkhole.hpp"

namespace darkhole::test {

inline sphere::Bench small_sphere(sphere::Source source = sphere::Source::internal, int pupil_pixels = 96,
                                  int detector_pixels = 64) {
    return sphere::bench({.source = source, .pupil_pixels = pupil_pixels, .detector_pixels = detector_pixels});
}

/// The bench's APLC model at `wavelength_m` built from the physics, not through `at_wavelength`: the detector sampled
/// λ/λ₀ finer in λ/D, the mask λ/λ₀ smaller, the phase of `maps` (given at λ₀) scaled by λ₀/λ.
inline OpticalModel<LyotCoronagraph> aplc_model_by_hand(const sphere::Bench& bench, double wavelength_m, const Aberrations& maps) {
    const double ratio = wavelength_m / sphere::wavelength_m;
    const FocalGrid detector(bench.detector.pixels_per_lambda_d() * ratio, bench.detector.rows());
    return {LyotCoronagraph(bench.pupil_grid, detector, OpaqueDisk(bench.fpm.radius_lambda_d() / ratio), bench.lyot_stop),
            bench.pupil * bench.apodizer, DeformableMirror(bench.pupil_grid, bench.dm), wavelength_m,
            {.log_amplitude = maps.log_amplitude, .phase = maps.phase / ratio}};
}

/// A half dark hole that fits the small detector: 2.85 to 8.85 λ/D, ±6 λ/D.
inline Region small_half_dark_hole(const FocalGrid& grid) { return half_dark_hole(grid, Side::right, 2.85, 6.0, 12.0); }

/// The reduced bench with the paper's aberrations and its half dark hole dug by 6 EFC steps (Tikhonov 1e-3) on the
/// perfect estimate from the flat DM: where maintenance starts.
struct DugDarkHole {
    sphere::Bench bench = small_sphere();
    OpticalModel<LyotCoronagraph> model = bench.aplc_model();
    Region dark_hole = small_half_dark_hole(model.focal_grid());
    OpticalModel<LyotCoronagraph> truth = model.with_aberrations(sphere::paper_aberrations(bench));
    Vector command = [this] {
        SimulatedInstrument settle(truth);
        PerfectEstimator perfect(dark_hole);
        Efc<Tikhonov> efc(jacobian(model, dark_hole, model.flat_command()), Tikhonov{1e-3});
        Vector c = model.flat_command();
        for (int k = 0; k < 6; ++k) c = efc.correct(perfect.estimate(settle, c), c).command;
        return c;
    }();
};

}  // namespace darkhole::test
