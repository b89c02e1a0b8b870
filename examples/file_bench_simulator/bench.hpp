#pragma once
// The simulated SPHERE bench both sides of the file-exchange examples build: the same settings give the same
// true aberrations and the same noise.

#include "darkhole/darkhole.hpp"

namespace darkhole::file_bench {

struct BenchSettings {
    int pupil_pixels = 256;
    std::uint64_t seed = 1;
    double photons_per_second = 1e9;
    double read_noise_e = 5.0;
};

inline sphere::Bench bench(const BenchSettings& s) { return sphere::bench({.source = sphere::Source::internal, .pupil_pixels = s.pupil_pixels}); }

/// The true optics: the paper's aberrations, seeded.
inline OpticalModel<LyotCoronagraph> truth(const sphere::Bench& b, const BenchSettings& s) {
    return b.aplc_model().with_aberrations(sphere::paper_aberrations(b, s.seed));
}

inline NoiseOptions noise(const BenchSettings& s) {
    return {.peak_photons_per_second = s.photons_per_second, .exposure_s = sphere::exposure_s, .read_noise_e = s.read_noise_e,
            .seed = s.seed + 1000};
}

}  // namespace darkhole::file_bench
