#pragma once
// APLC apodizers: the prolate eigenfunction of the pupil and the focal-plane mask (Soummer 2005) or its
// power-iteration approximants.

#include "darkhole/core/mft.hpp"
#include "darkhole/masks/fpm.hpp"
#include "darkhole/masks/shapes.hpp"

namespace darkhole {

/// How an APLC apodizer is generated.
struct AplcOptions {
    /// Power iterations; 0 iterates until the apodizer changes by less than `tolerance` (the prolate).
    /// Few iterations give higher throughput and less rejection.
    int iterations = 0;
    /// With `iterations` 0: the change below which the iteration stops.
    double tolerance = 1e-10;
    /// With `iterations` 0: the iterations at most.
    int max_iterations = 2000;
};

/// The apodizer's transmission (peak 1) and how it was reached.
struct AplcApodizer {
    /// The transmission on the pupil grid, peak 1.
    Image transmission;
    /// Power iterations done.
    int iterations = 0;
    /// Eigenvalue Λ estimate: the fraction of the apodized field the mask's area removes; a pupil-plane
    /// rejection of (1 − Λ) in amplitude for the converged prolate.
    double eigenvalue = 0.0;
    /// The iteration met `tolerance` (with `iterations` 0).
    bool converged = false;
};

/// Generates an APLC apodizer for `pupil` (transmission on `grid`) and the opaque disk `fpm`: power iteration of
/// f ← Re F⁻¹[M·F[P·f]], each iterate scaled to a peak of 1. Where the pupil is opaque the apodizer keeps the
/// smooth value of the iterate, so it can be used with a slightly different pupil.
inline AplcApodizer aplc_apodizer(const Image& pupil, const PupilGrid& grid, const OpaqueDisk& fpm,
                                  const AplcOptions& options = {}) {
    transmission_map(pupil, grid, "aplc_apodizer pupil");
    detail::require(pupil.maxCoeff() > 0, "aplc_apodizer pupil", "a pupil with some transmission");
    detail::require(options.iterations >= 0, "AplcOptions iterations", "a non-negative count", options.iterations);
    detail::require(options.tolerance > 0, "AplcOptions tolerance", "a positive tolerance", options.tolerance);
    detail::require(options.max_iterations >= 1, "AplcOptions max_iterations", "at least 1",
                    options.max_iterations);

    const FocalGrid area_grid = fpm.area_grid();
    const Mft mft(grid, area_grid);
    const Image mask = fpm.area(area_grid);
    const int limit = options.iterations > 0 ? options.iterations : options.max_iterations;

    AplcApodizer result;
    Image f = Image::Ones(grid.size(), grid.size());
    for (int k = 1; k <= limit; ++k) {
        const Field pf = (pupil * f).cast<Complex>();
        const Image next = mft.inverse(mft.forward(pf) * mask).real();
        const double peak = next.maxCoeff();
        detail::require(peak > 0, "aplc_apodizer fpm", "a mask that passes some of the pupil's light");
        // Λ ≈ <P f, K(P f)> / <P f, P f> (Rayleigh quotient, weight P)
        result.eigenvalue = (pupil * f * next).sum() / (pupil * f * f).sum();
        const Image scaled = next / peak;
        const double change = (scaled - f).abs().maxCoeff();
        f = scaled;
        result.iterations = k;
        if (options.iterations == 0 && change < options.tolerance) {
            result.converged = true;
            break;
        }
    }
    if (options.iterations > 0) result.converged = true;
    detail::require(result.converged, "AplcOptions max_iterations",
                    "enough iterations for the prolate to converge (raise max_iterations or set iterations)");
    result.transmission = f.cwiseMax(0.0).cwiseMin(1.0);
    return result;
}

}  // namespace darkhole
