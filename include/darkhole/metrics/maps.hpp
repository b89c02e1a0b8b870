#pragma once
// Pupil-plane maps compared in a band of spatial frequencies: how well a calibration found the aberrations the
// detector can see (outside the focal-plane mask, inside its field).

#include <cmath>
#include <limits>

#include "darkhole/core/mft.hpp"
#include "darkhole/masks/shapes.hpp"

namespace darkhole {

/// The part of `map` at spatial frequencies f_min ≤ |f| ≤ f_max (cycles per pupil diameter) over `aperture` (a
/// transmission map, e.g. the open part of the Lyot stop): the map less its piston over the aperture, times the
/// aperture, filtered through the Fourier transform of the array padded to twice its size.
inline Image band_pass(const Image& map, const PupilGrid& grid, const Image& aperture, double f_min, double f_max) {
    transmission_map(aperture, grid, "band_pass aperture");
    detail::require_shape(map, grid.size(), grid.size(), "band_pass map");
    detail::require_finite(map, "band_pass map");
    detail::require(std::isfinite(f_min) && std::isfinite(f_max) && f_min >= 0 && f_min < f_max && f_max <= 0.5 * grid.pixels_across(),
                    "band_pass f_min/f_max", "0 <= f_min < f_max <= the pupil sampling's Nyquist frequency", f_min, ", ", f_max);
    const double w = aperture.sum();
    detail::require(w > 0, "band_pass aperture", "an aperture with some transmission");
    const Image centred = (map - (map * aperture).sum() / w) * aperture;
    // The MFT onto frequencies spaced by 1/(2·array width) is the padded DFT at those frequencies, and its
    // adjoint over the kept ones is the filter's inverse transform (the MFT's scaling makes the pair exact).
    const double step = 1.0 / (2.0 * grid.size() * grid.pixel_size());
    const int half = static_cast<int>(std::ceil(f_max / step)) + 1;
    const FocalGrid frequencies(1.0 / step, 2 * half + 1);
    const Mft mft(grid, frequencies);
    Field spectrum = mft.forward(centred.cast<Complex>());
    const Image f = frequencies.radius();
    for (Eigen::Index i = 0; i < spectrum.size(); ++i)
        if (f(i) < f_min || f(i) > f_max) spectrum(i) = 0;
    return mft.inverse(spectrum).real();
}

/// The rms of `map` weighted by `aperture`.
inline double aperture_rms(const Image& map, const Image& aperture) {
    detail::require_shape(map, aperture.rows(), aperture.cols(), "aperture_rms map");
    const double w = aperture.sum();
    detail::require(w > 0, "aperture_rms aperture", "an aperture with some transmission");
    return std::sqrt((map.square() * aperture).sum() / w);
}

/// An estimated map against the true one in a band: both rms over the aperture, and their ratio.
struct MapComparison {
    /// rms of the true map over the aperture, in the band.
    double true_rms = 0.0;
    /// rms of the estimated map minus the true one, in the band.
    double error_rms = 0.0;
    /// error_rms / true_rms.
    double relative_error = 0.0;
};

/// `estimate` against `truth` at spatial frequencies f_min ≤ |f| ≤ f_max over `aperture` (see `band_pass`).
inline MapComparison compare_in_band(const Image& estimate, const Image& truth, const PupilGrid& grid, const Image& aperture, double f_min,
                                     double f_max) {
    const Image t = band_pass(truth, grid, aperture, f_min, f_max);
    const Image e = band_pass(estimate, grid, aperture, f_min, f_max);
    MapComparison c;
    c.true_rms = aperture_rms(t, aperture);
    c.error_rms = aperture_rms(e - t, aperture);
    c.relative_error = c.true_rms > 0 ? c.error_rms / c.true_rms : std::numeric_limits<double>::infinity();
    return c;
}

}  // namespace darkhole
