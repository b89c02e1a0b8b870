#pragma once
// Centring with satellite spots (the paper's Sect. 4.1): a cosine on the DM makes two spots symmetric about the
// star; their mid-point is the star's position on the detector, their separation the pixel scale, and their
// direction against the pattern's the rotation between DM and detector.

#include <Eigen/Dense>
#include <cmath>
#include <complex>
#include <limits>
#include <numeric>
#include <vector>

#include "darkhole/core/concepts.hpp"
#include "darkhole/dm/deformable_mirror.hpp"

namespace darkhole {

/// A cosine on the DM: `cycles` periods across the pupil diameter along direction `angle_rad` (from the DM's x
/// axis), `amplitude_m` of surface. Its two spots sit at ±cycles λ/D along that direction.
struct CosinePattern {
    /// Periods across the pupil diameter (the spots' distance from the star, λ/D).
    double cycles = 10.0;
    /// Direction from the DM's x axis, radians.
    double angle_rad = 0.0;
    /// Surface amplitude, m.
    double amplitude_m = 10e-9;
    /// The cosine's phase, radians.
    double phase_rad = 0.0;
};

/// The actuator heights of `pattern` on `dm` (dead actuators left at zero: they do not move).
inline Vector cosine_command(const DeformableMirror& dm, const CosinePattern& pattern) {
    detail::require(std::isfinite(pattern.cycles) && pattern.cycles > 0 && pattern.cycles < 0.5 * dm.geometry().actuators_across,
                    "CosinePattern cycles", "a frequency between 0 and the DM's Nyquist frequency (actuators across / 2)",
                    pattern.cycles);
    detail::require(std::isfinite(pattern.angle_rad) && std::isfinite(pattern.phase_rad), "CosinePattern angle_rad",
                    "finite angles");
    detail::require(std::isfinite(pattern.amplitude_m) && std::abs(pattern.amplitude_m) < 1e-5, "CosinePattern amplitude_m",
                    "a surface amplitude below 10 µm", pattern.amplitude_m);
    Vector command = Vector::Zero(dm.actuator_count());
    const double cx = std::cos(pattern.angle_rad), sy = std::sin(pattern.angle_rad);
    for (int k : dm.active_actuators())
        command(k) = pattern.amplitude_m *
                     std::cos(2.0 * pi * pattern.cycles * (dm.actuator_x(k) * cx + dm.actuator_y(k) * sy) + pattern.phase_rad);
    return command;
}

/// The spots alone: (I(+pattern) + I(−pattern))/2 − I(0) on top of `command`. The cross terms between the spots'
/// field and the star's (±, linear in the pattern) cancel, leaving the spots' own intensity.
template <Instrument I>
Image satellite_spot_image(I& instrument, const Vector& command, const Vector& pattern) {
    detail::require_count<Eigen::Index>(pattern.size(), command.size(), "satellite_spot_image pattern", "heights (one per actuator)");
    const Image plus = instrument.image(command + pattern);
    const Image minus = instrument.image(command - pattern);
    const Image flat = instrument.image(command);
    return 0.5 * (plus + minus) - flat;
}

/// What the spots tell: the star's position, the pixel scale and the rotation of the detector against the DM
/// (angle of the spots on the detector minus the pattern's, counter-clockwise).
struct SpotMeasurement {
    /// The star's position on the detector, pixels.
    PixelPosition centre;
    /// The detector's sampling, pixels per λ/D.
    double pixels_per_lambda_d = 0.0;
    /// The detector's rotation against the DM, radians counter-clockwise.
    double rotation_rad = 0.0;
    /// The two spots of each pattern, in the order the patterns were given (+ direction first).
    std::vector<PixelPosition> spots;
    /// Standard errors of the three from the patterns' scatter (each pattern measures all three on its own): the
    /// sample deviation over √(patterns); NaN with a single pattern, which has no scatter to tell.
    PixelPosition centre_uncertainty;
    /// Standard error of `pixels_per_lambda_d`.
    double pixels_per_lambda_d_uncertainty = 0.0;
    /// Standard error of `rotation_rad`, radians.
    double rotation_uncertainty_rad = 0.0;

    /// The detector's placement these numbers make, for `Registration`.
    [[nodiscard]] DetectorPlacement placement() const { return {centre, pixels_per_lambda_d, rotation_rad}; }
};

/// Where a spot's Gaussian-weighted centroid settles, starting from `guess`: the weight (width `sigma_px`) follows
/// the estimate until it stops moving, so the fixed point is the spot's centre of symmetry, free of the pixel
/// grid's bias a plain centroid in a fixed box has.
inline PixelPosition windowed_centroid(const Image& image, PixelPosition guess, double sigma_px) {
    PixelPosition p = guess;
    const double reach = 3.0 * sigma_px;
    for (int iteration = 0; iteration < 100; ++iteration) {
        double sum = 0, sx = 0, sy = 0;
        const auto c0 = static_cast<Eigen::Index>(std::max(0.0, std::floor(p.x - reach)));
        const auto c1 = static_cast<Eigen::Index>(std::min<double>(image.cols() - 1, std::ceil(p.x + reach)));
        const auto r0 = static_cast<Eigen::Index>(std::max(0.0, std::floor(p.y - reach)));
        const auto r1 = static_cast<Eigen::Index>(std::min<double>(image.rows() - 1, std::ceil(p.y + reach)));
        for (Eigen::Index c = c0; c <= c1; ++c)
            for (Eigen::Index r = r0; r <= r1; ++r) {
                const double dx = static_cast<double>(c) - p.x, dy = static_cast<double>(r) - p.y;
                const double w = std::exp(-(dx * dx + dy * dy) / (2 * sigma_px * sigma_px)) * image(r, c);
                if (!std::isfinite(w)) continue;
                sum += w, sx += w * static_cast<double>(c), sy += w * static_cast<double>(r);
            }
        detail::require(sum > 0, "satellite spot image", "a bright spot near each expected position (no positive signal found)", sum);
        const PixelPosition next{sx / sum, sy / sum};
        const double moved = std::hypot(next.x - p.x, next.y - p.y);
        p = next;
        detail::require(std::hypot(p.x - guess.x, p.y - guess.y) < 2 * reach, "satellite spot image",
                        "a spot within a few pixels of its expected position (the centroid ran away)");
        if (moved < 1e-6) break;
    }
    return p;
}

namespace detail {

/// The n × n matrix that moves a periodic signal of n samples, band-limited below Nyquist, by `shift` samples
/// (a phase ramp between a DFT and its inverse; the Nyquist bin, ambiguous in sign, is left out), or with
/// `derivative` that of its derivative with respect to `shift`.
inline Eigen::MatrixXcd fourier_shift_matrix(Eigen::Index n, double shift, bool derivative = false) {
    // circulant: entry (i, j) depends on i − j alone
    const auto nd = static_cast<double>(n);
    Eigen::VectorXcd kernel(n);
    for (Eigen::Index d = 0; d < n; ++d) {
        std::complex<double> sum = 0;
        for (Eigen::Index k = 0; k < n; ++k) {
            if (2 * k == n) continue;
            const double f = static_cast<double>(k <= (n - 1) / 2 ? k : k - n) / nd;
            const std::complex<double> term = std::polar(1.0, 2 * pi * f * (static_cast<double>(d) - shift));
            sum += derivative ? term * std::complex<double>(0, -2 * pi * f) : term;
        }
        kernel(d) = sum / nd;
    }
    Eigen::MatrixXcd m(n, n);
    for (Eigen::Index j = 0; j < n; ++j)
        for (Eigen::Index i = 0; i < n; ++i) m(i, j) = kernel((i - j + n) % n);
    return m;
}

/// `image` moved by (dx, dy) pixels, band-limited, and its derivatives along x and y, from one shift matrix and its
/// derivative per axis.
struct ShiftedImage {
    Image value, d_dx, d_dy;
    ShiftedImage(const Image& image, double dx, double dy) {
        const Eigen::MatrixXcd rows = fourier_shift_matrix(image.rows(), dy), rows_d = fourier_shift_matrix(image.rows(), dy, true);
        const Eigen::MatrixXcd cols = fourier_shift_matrix(image.cols(), dx), cols_d = fourier_shift_matrix(image.cols(), dx, true);
        const Eigen::MatrixXcd along_rows = rows * image.matrix().cast<std::complex<double>>();
        value = (along_rows * cols.transpose()).real().array();
        d_dx = (along_rows * cols_d.transpose()).real().array();
        d_dy = (rows_d * image.matrix().cast<std::complex<double>>() * cols.transpose()).real().array();
    }
};

/// Where the spot near `start` sits, from a least-squares fit of `model_spot` (the model's own spot image,
/// whose spot sits at `model_position`) moved and scaled, over the pixels within `radius_px` of `start`
/// (Gauss–Newton on the shift and the scale; non-finite pixels left out).
inline PixelPosition fitted_spot(const Image& spots, const Image& model_spot, PixelPosition model_position, PixelPosition start,
                                 double radius_px) {
    std::vector<Eigen::Index> window;
    for (Eigen::Index c = 0; c < spots.cols(); ++c)
        for (Eigen::Index r = 0; r < spots.rows(); ++r)
            if (std::hypot(static_cast<double>(c) - start.x, static_cast<double>(r) - start.y) <= radius_px && std::isfinite(spots(r, c)))
                window.push_back(r + c * spots.rows());
    require(window.size() >= 9, "satellite spot image", "finite pixels around each expected spot to fit the model's spot to");
    double dx = start.x - model_position.x, dy = start.y - model_position.y, gain = 1;
    for (int iteration = 0; iteration < 30; ++iteration) {
        const ShiftedImage shifted(model_spot, dx, dy);
        const Image &t = shifted.value, &tx = shifted.d_dx, &ty = shifted.d_dy;
        const auto n = static_cast<Eigen::Index>(window.size());
        Eigen::MatrixXd jac(n, 3);
        Eigen::VectorXd residual(n);
        for (Eigen::Index p = 0; p < n; ++p) {
            const Eigen::Index i = window[static_cast<std::size_t>(p)];
            residual(p) = spots(i) - gain * t(i);
            jac(p, 0) = gain * tx(i), jac(p, 1) = gain * ty(i), jac(p, 2) = t(i);
        }
        const Eigen::Vector3d step = jac.colPivHouseholderQr().solve(residual);
        require(step.allFinite(), "satellite spot image", "a spot the model's spot can be fitted to (the fit found no direction)");
        dx += step(0), dy += step(1), gain += step(2);
        require(std::hypot(dx + model_position.x - start.x, dy + model_position.y - start.y) < radius_px, "satellite spot image",
                "a spot like the model's near its expected position (the fit ran away)");
        if (std::hypot(step(0), step(1)) < 1e-7) break;
    }
    return {model_position.x + dx, model_position.y + dy};
}

}  // namespace detail

/// Measures the star's position from a spot image of `patterns` (see `satellite_spot_image`) on `grid`, the
/// detector sampling the model assumes (its centre is the first guess of the star's position). Each spot is
/// found by a windowed centroid of width ≈ λ/D / 2, then, given `model_spots` (the model's own spot image of the
/// same patterns on `grid`), by a least-squares fit of the model's spot moved there: the model's spots carry what
/// a centroid would mistake for an offset (dead actuators, spiders, the apodizer), so the fit reads the model's
/// own optics back exactly. The centre is the mean of the spots' mid-points.
inline SpotMeasurement measure_satellite_spots(const Image& spots, const FocalGrid& grid, const std::vector<CosinePattern>& patterns,
                                               const Image* model_spots = nullptr) {
    detail::require_shape(spots, grid.rows(), grid.cols(), "measure_satellite_spots spots");
    detail::require(!patterns.empty(), "measure_satellite_spots patterns", "at least one cosine pattern");
    if (model_spots) {
        detail::require_shape(*model_spots, grid.rows(), grid.cols(), "measure_satellite_spots model_spots");
        detail::require_finite(*model_spots, "measure_satellite_spots model_spots");
    }
    const double ppl = grid.pixels_per_lambda_d();
    // Pixel of the optical axis on the assumed grid.
    const PixelPosition axis{0.5 * (grid.cols() - 1) - grid.center_x() * ppl, 0.5 * (grid.rows() - 1) - grid.center_y() * ppl};
    SpotMeasurement m;
    std::vector<double> xs, ys, scales, rotations;  // one of each per pattern
    for (const auto& pattern : patterns) {
        detail::require(std::isfinite(pattern.cycles) && pattern.cycles > 0, "CosinePattern cycles", "a positive frequency", pattern.cycles);
        const double r = pattern.cycles * ppl, ux = std::cos(pattern.angle_rad), uy = std::sin(pattern.angle_rad);
        const PixelPosition expected_plus{axis.x + r * ux, axis.y + r * uy}, expected_minus{axis.x - r * ux, axis.y - r * uy};
        PixelPosition plus = windowed_centroid(spots, expected_plus, 0.5 * ppl);
        PixelPosition minus = windowed_centroid(spots, expected_minus, 0.5 * ppl);
        if (model_spots) {
            // the model's spot in the model's spot image, over the core and first ring (1.5 λ/D)
            plus = detail::fitted_spot(spots, *model_spots, expected_plus, plus, 1.5 * ppl);
            minus = detail::fitted_spot(spots, *model_spots, expected_minus, minus, 1.5 * ppl);
        }
        m.spots.push_back(plus);
        m.spots.push_back(minus);
        xs.push_back(0.5 * (plus.x + minus.x));
        ys.push_back(0.5 * (plus.y + minus.y));
        const double dx = plus.x - minus.x, dy = plus.y - minus.y;
        scales.push_back(std::hypot(dx, dy) / (2 * pattern.cycles));
        rotations.push_back(std::remainder(std::atan2(dy, dx) - pattern.angle_rad, 2 * pi));
    }
    // mean and standard error of the mean
    const auto n = static_cast<double>(patterns.size());
    const auto mean = [n](const std::vector<double>& v) { return std::accumulate(v.begin(), v.end(), 0.0) / n; };
    const auto standard_error = [&](const std::vector<double>& v) {
        if (v.size() < 2) return std::numeric_limits<double>::quiet_NaN();
        const double mu = mean(v);
        double sum = 0;
        for (double value : v) sum += (value - mu) * (value - mu);
        return std::sqrt(sum / (n - 1) / n);
    };
    m.centre = {mean(xs), mean(ys)};
    m.pixels_per_lambda_d = mean(scales);
    m.rotation_rad = mean(rotations);
    m.centre_uncertainty = {standard_error(xs), standard_error(ys)};
    m.pixels_per_lambda_d_uncertainty = standard_error(scales);
    m.rotation_uncertainty_rad = standard_error(rotations);
    return m;
}

}  // namespace darkhole
