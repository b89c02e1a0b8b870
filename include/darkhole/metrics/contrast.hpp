#pragma once
// Normalised-intensity metrics: the mean in a region and the paper's 1σ contrast curve.

#include <cmath>
#include <vector>

#include "darkhole/core/concepts.hpp"
#include "darkhole/masks/dark_hole.hpp"

namespace darkhole {

/// Mean normalised intensity of `image` over the finite pixels of `region` (a camera's NaN or infinite pixels
/// are left out, as in `contrast_curve`).
inline double mean_normalized_intensity(const Image& image, const Region& region) {
    detail::require_shape(image, region.grid().rows(), region.grid().cols(), "mean_normalized_intensity image");
    detail::require(!region.empty(), "mean_normalized_intensity region", "a region with at least one pixel");
    double sum = 0;
    Eigen::Index count = 0;
    for (const Eigen::Index i : region.indices())
        if (std::isfinite(image(i))) sum += image(i), ++count;
    detail::require(count > 0, "mean_normalized_intensity image", "at least one finite pixel in the region");
    return sum / static_cast<double>(count);
}

/// How far a field estimate is from the truth over its usable pixels.
struct EstimationError {
    /// ‖Ê − E‖ / ‖E‖.
    double relative = 0.0;
    /// The complex factor κ minimising ‖κ·Ê − E‖. Pair-wise probing cannot see it: a model that misses the
    /// aberrations where the probes sit scales and rotates the whole estimate by it.
    Complex global_gain = 1.0;
    /// ‖κ·Ê − E‖ / ‖E‖: the error in the estimate's shape.
    double relative_after_global_gain = 0.0;
};

/// Compares an estimate of the field over `region` with the true field `truth` on the region's grid
/// (simulation only).
inline EstimationError estimation_error(const FieldEstimate& estimate, const Field& truth, const Region& region) {
    detail::require_shape(truth, region.grid().rows(), region.grid().cols(), "estimation_error truth");
    detail::require_count(estimate.field.size(), region.count(), "estimation_error estimate", "values (one per pixel of the region)");
    detail::require_count(estimate.valid.size(), region.count(), "estimation_error estimate", "flags (one per pixel of the region)");
    const std::vector<Eigen::Index> pixels = region.indices();
    double error = 0, norm = 0, estimate_norm = 0;
    Complex overlap = 0;
    for (std::size_t p = 0; p < pixels.size(); ++p)
        if (estimate.valid(static_cast<Eigen::Index>(p))) {
            const Complex e = estimate.field(static_cast<Eigen::Index>(p)), t = truth(pixels[p]);
            error += std::norm(e - t);
            norm += std::norm(t);
            estimate_norm += std::norm(e);
            overlap += std::conj(e) * t;
        }
    detail::require(norm > 0, "estimation_error truth", "a non-zero field on the usable pixels");
    EstimationError result;
    result.relative = std::sqrt(error / norm);
    if (estimate_norm > 0) result.global_gain = overlap / estimate_norm;
    double aligned = 0;
    for (std::size_t p = 0; p < pixels.size(); ++p)
        if (estimate.valid(static_cast<Eigen::Index>(p)))
            aligned += std::norm(result.global_gain * estimate.field(static_cast<Eigen::Index>(p)) - truth(pixels[p]));
    result.relative_after_global_gain = std::sqrt(aligned / norm);
    return result;
}

/// A contrast curve: per annulus of separation, the mean and the azimuthal standard deviation (the paper's 1σ
/// contrast) of the normalised intensity over the region's pixels in that annulus.
struct ContrastCurve {
    /// Centre of each annulus, λ/D from the star.
    std::vector<double> separation_lambda_d;
    /// Mean normalised intensity in each annulus.
    std::vector<double> mean;
    /// Azimuthal standard deviation in each annulus (the 1σ contrast).
    std::vector<double> sigma;
    /// The region's pixels in each annulus.
    std::vector<Eigen::Index> pixels;

    /// Separations in milliarcseconds for `mas_per_lambda_d`.
    [[nodiscard]] std::vector<double> separation_mas(double mas_per_lambda_d) const {
        std::vector<double> out;
        for (double s : separation_lambda_d) out.push_back(s * mas_per_lambda_d);
        return out;
    }
};

/// The 1σ contrast curve of `image` inside `region`, in annuli of `width_lambda_d` (centres at the middle of
/// each annulus). Annuli with fewer than `min_pixels` pixels are left out.
inline ContrastCurve contrast_curve(const Image& image, const Region& region, double width_lambda_d = 1.0, int min_pixels = 4) {
    detail::require_shape(image, region.grid().rows(), region.grid().cols(), "contrast_curve image");
    detail::require(std::isfinite(width_lambda_d) && width_lambda_d > 0, "contrast_curve width_lambda_d",
                    "a positive annulus width in λ/D", width_lambda_d);
    detail::require(min_pixels >= 2, "contrast_curve min_pixels", "at least 2", min_pixels);
    const Image r = region.grid().radius();
    const double r_max = region.map().select(r, 0.0).maxCoeff();
    detail::require(r_max / width_lambda_d < 1e6, "contrast_curve width_lambda_d",
                    "an annulus width above 1e-6 of the region's outer radius", width_lambda_d);
    const auto bins = static_cast<std::size_t>(std::floor(r_max / width_lambda_d)) + 1;
    // two passes (mean, then spread) so a nearly uniform annulus does not lose its σ to cancellation
    std::vector<double> sum(bins, 0.0), spread(bins, 0.0);
    std::vector<Eigen::Index> count(bins, 0);
    const auto bin_of = [&](Eigen::Index i) { return static_cast<std::size_t>(std::floor(r(i) / width_lambda_d)); };
    const std::vector<Eigen::Index> pixels = region.indices();
    for (Eigen::Index i : pixels)
        if (std::isfinite(image(i))) sum[bin_of(i)] += image(i), ++count[bin_of(i)];
    for (Eigen::Index i : pixels)
        if (std::isfinite(image(i))) {
            const std::size_t b = bin_of(i);
            spread[b] += std::pow(image(i) - sum[b] / static_cast<double>(count[b]), 2);
        }
    ContrastCurve curve;
    for (std::size_t b = 0; b < bins; ++b) {
        if (count[b] < min_pixels) continue;
        const double n = static_cast<double>(count[b]);
        curve.separation_lambda_d.push_back((static_cast<double>(b) + 0.5) * width_lambda_d);
        curve.mean.push_back(sum[b] / n);
        curve.sigma.push_back(std::sqrt(spread[b] / (n - 1)));
        curve.pixels.push_back(count[b]);
    }
    return curve;
}

}  // namespace darkhole
