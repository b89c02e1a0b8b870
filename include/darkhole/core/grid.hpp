#pragma once
// Sampling grids of the pupil plane (units of the pupil diameter D) and the focal plane (units of λ/D).

#include <cmath>
#include <string>

#include "darkhole/core/types.hpp"

namespace darkhole {

/// One sampled axis: sample i sits at (i − (size−1)/2)·step + offset, so an even axis has its origin between
/// its two central samples.
struct Axis {
    /// Number of samples.
    Eigen::Index size = 0;
    /// Distance between samples.
    double step = 1.0;
    /// Coordinate of the axis's centre.
    double offset = 0.0;

    /// Coordinate of sample `i`.
    [[nodiscard]] double coordinate(Eigen::Index i) const {
        return (static_cast<double>(i) - 0.5 * static_cast<double>(size - 1)) * step + offset;
    }
    /// All coordinates, in sample order.
    [[nodiscard]] Eigen::ArrayXd coordinates() const {
        Eigen::ArrayXd c(size);
        for (Eigen::Index i = 0; i < size; ++i) c(i) = coordinate(i);
        return c;
    }
};

/// Pupil-plane grid: `pixels_across` samples across the pupil diameter, in a square array of `size` pixels
/// (size ≥ pixels_across leaves a margin). Coordinates are in units of the diameter D.
class PupilGrid {
public:
    /// The largest array side accepted (a 16384² complex field is already 4 GiB).
    static constexpr int max_pixels = 16384;

    /// A grid of `pixels_across` samples over a pupil of `diameter_m` metres, in an array of `size` pixels (0:
    /// `pixels_across`).
    PupilGrid(int pixels_across, double diameter_m, int size = 0)
        : pixels_across_(pixels_across), size_(size == 0 ? pixels_across : size), diameter_m_(diameter_m) {
        detail::require(pixels_across >= 2 && pixels_across <= max_pixels, "PupilGrid pixels_across",
                        "2 to " + std::to_string(max_pixels) + " pixels", pixels_across);
        detail::require(size == 0 || (size >= pixels_across && size <= max_pixels), "PupilGrid size",
                        "0 (same as pixels_across) or pixels_across to " + std::to_string(max_pixels), size);
        detail::require(std::isfinite(diameter_m) && diameter_m > 0, "PupilGrid diameter_m",
                        "a positive finite diameter in metres", diameter_m);
    }

    /// Samples across the pupil diameter.
    [[nodiscard]] int pixels_across() const { return pixels_across_; }
    /// Side of the square array (at least `pixels_across`).
    [[nodiscard]] int size() const { return size_; }
    /// Pupil diameter D in metres.
    [[nodiscard]] double diameter_m() const { return diameter_m_; }
    /// Pixel pitch in units of D.
    [[nodiscard]] double pixel_size() const { return 1.0 / pixels_across_; }
    /// The x (column) axis in units of D; the y (row) axis is the same.
    [[nodiscard]] Axis axis() const { return {size_, pixel_size(), 0.0}; }

    /// Map of the x coordinate of every pixel (units of D).
    [[nodiscard]] Image x() const { return axis().coordinates().transpose().replicate(size_, 1); }
    /// Map of the y coordinate of every pixel (units of D).
    [[nodiscard]] Image y() const { return axis().coordinates().replicate(1, size_); }

    /// The same pupil and array with `factor` × `factor` pixels merged into one (e.g. a coarser model for a first
    /// search): both the pixels across and the array side must be multiples of `factor`.
    [[nodiscard]] PupilGrid binned(int factor) const {
        detail::require(factor >= 1 && pixels_across_ % factor == 0 && size_ % factor == 0 && pixels_across_ / factor >= 2, "PupilGrid::binned factor",
                        "a factor >= 1 that divides both the pixels across the pupil (" + std::to_string(pixels_across_) + ") and the array side (" +
                            std::to_string(size_) + ")",
                        factor);
        return {pixels_across_ / factor, diameter_m_, size_ / factor};
    }

    /// Grids are equal when their sampling, size and diameter are.
    friend bool operator==(const PupilGrid&, const PupilGrid&) = default;

private:
    int pixels_across_;
    int size_;
    double diameter_m_;
};

namespace detail {

/// Throws unless `ratio` is a wavelength ratio the optics can be rescaled by: finite, in [0.1, 10].
inline void require_wavelength_ratio(double ratio, std::string_view argument) {
    require(std::isfinite(ratio) && ratio >= 0.1 && ratio <= 10, argument, "a wavelength ratio in [0.1, 10]", ratio);
}

}  // namespace detail

/// `map` on `grid` averaged over blocks of `factor` × `factor` pixels: the map on `grid.binned(factor)` (a
/// transmission keeps its mean, hence the light it passes).
inline Image binned(const Image& map, const PupilGrid& grid, int factor) {
    const PupilGrid coarse = grid.binned(factor);
    detail::require_shape(map, grid.size(), grid.size(), "binned map");
    const int n = coarse.size();
    Image out(n, n);
    for (int c = 0; c < n; ++c)
        for (int r = 0; r < n; ++r) out(r, c) = map.block(r * factor, c * factor, factor, factor).mean();
    return out;
}

/// Focal-plane grid in units of λ/D: `rows` × `cols` pixels at `pixels_per_lambda_d`, its centre at
/// (`center_x`, `center_y`) λ/D from the optical axis.
class FocalGrid {
public:
    /// A `rows` × `cols` grid at `pixels_per_lambda_d`, centred (`center_x`, `center_y`) λ/D from the optical axis.
    FocalGrid(double pixels_per_lambda_d, int rows, int cols, double center_x = 0.0, double center_y = 0.0)
        : pixels_per_lambda_d_(pixels_per_lambda_d), rows_(rows), cols_(cols), center_x_(center_x),
          center_y_(center_y) {
        detail::require(std::isfinite(pixels_per_lambda_d) && pixels_per_lambda_d > 0,
                        "FocalGrid pixels_per_lambda_d", "a positive finite sampling", pixels_per_lambda_d);
        detail::require(rows >= 1 && cols >= 1 && rows <= PupilGrid::max_pixels && cols <= PupilGrid::max_pixels,
                        "FocalGrid rows/cols", "1 to " + std::to_string(PupilGrid::max_pixels) + " pixels each", rows, "x", cols);
        detail::require(std::isfinite(center_x) && std::isfinite(center_y), "FocalGrid center",
                        "finite coordinates in λ/D");
    }
    /// A square grid of `size` pixels centred on the optical axis.
    FocalGrid(double pixels_per_lambda_d, int size) : FocalGrid(pixels_per_lambda_d, size, size) {}

    /// The smallest even square grid, centred on the axis, that spans `extent_lambda_d` (full width).
    static FocalGrid covering(double pixels_per_lambda_d, double extent_lambda_d) {
        detail::require(std::isfinite(extent_lambda_d) && extent_lambda_d > 0, "FocalGrid extent_lambda_d",
                        "a positive finite extent", extent_lambda_d);
        detail::require(std::isfinite(pixels_per_lambda_d) && pixels_per_lambda_d > 0,
                        "FocalGrid pixels_per_lambda_d", "a positive finite sampling", pixels_per_lambda_d);
        int n = static_cast<int>(std::ceil(extent_lambda_d * pixels_per_lambda_d - 1e-9));
        n += n % 2;
        return FocalGrid(pixels_per_lambda_d, n);
    }

    /// Sampling: pixels per λ/D.
    [[nodiscard]] double pixels_per_lambda_d() const { return pixels_per_lambda_d_; }
    /// Rows (y).
    [[nodiscard]] int rows() const { return rows_; }
    /// Columns (x).
    [[nodiscard]] int cols() const { return cols_; }
    /// Pixel size in λ/D.
    [[nodiscard]] double pixel_size() const { return 1.0 / pixels_per_lambda_d_; }
    /// x of the grid's centre, λ/D from the optical axis.
    [[nodiscard]] double center_x() const { return center_x_; }
    /// y of the grid's centre, λ/D from the optical axis.
    [[nodiscard]] double center_y() const { return center_y_; }
    /// The axis along the columns (x, λ/D).
    [[nodiscard]] Axis x_axis() const { return {cols_, pixel_size(), center_x_}; }
    /// The axis along the rows (y, λ/D).
    [[nodiscard]] Axis y_axis() const { return {rows_, pixel_size(), center_y_}; }

    /// Map of the x coordinate of every pixel (λ/D).
    [[nodiscard]] Image x() const { return x_axis().coordinates().transpose().replicate(rows_, 1); }
    /// Map of the y coordinate of every pixel (λ/D).
    [[nodiscard]] Image y() const { return y_axis().coordinates().replicate(1, cols_); }
    /// Map of the separation from the optical axis of every pixel (λ/D).
    [[nodiscard]] Image radius() const { return (x().square() + y().square()).sqrt(); }

    /// The same pixels at `ratio` times the wavelength this grid is sampled for: a pixel is a fixed angle, so it
    /// spans `ratio` times fewer λ/D (more pixels per λ/D), and the centre, in λ/D, moves in by `ratio`.
    [[nodiscard]] FocalGrid at_wavelength_ratio(double ratio) const {
        detail::require_wavelength_ratio(ratio, "FocalGrid::at_wavelength_ratio ratio");
        return FocalGrid(pixels_per_lambda_d_ * ratio, rows_, cols_, center_x_ / ratio, center_y_ / ratio);
    }

    /// Grids are equal when their sampling, size and centre are.
    friend bool operator==(const FocalGrid&, const FocalGrid&) = default;

private:
    double pixels_per_lambda_d_;
    int rows_;
    int cols_;
    double center_x_;
    double center_y_;
};

/// A position on a detector, in pixels: `x` along columns, `y` along rows, (0, 0) at the centre of pixel (0, 0).
struct PixelPosition {
    /// Along the columns, pixels.
    double x = 0.0;
    /// Along the rows, pixels.
    double y = 0.0;
};

/// A focal-plane position in λ/D from the optical axis: `x` along the optics' x axis, `y` along its y axis.
struct FocalPosition {
    /// Along the optics' x axis, λ/D.
    double x = 0.0;
    /// Along the optics' y axis, λ/D.
    double y = 0.0;
};

/// Where a detector's pixels sit on the optics' focal plane: the pixel the optical axis (the star) falls on, the
/// sampling, and the rotation of the detector against the optics' axes, counter-clockwise (a direction at angle α
/// in the optics appears at α + `rotation_rad` on the detector), as satellite spots measure them.
struct DetectorPlacement {
    /// The pixel the star (the optical axis) falls on.
    PixelPosition star;
    /// The detector's sampling, pixels per λ/D.
    double pixels_per_lambda_d = 1.0;
    /// The detector's rotation against the optics' axes, radians, counter-clockwise.
    double rotation_rad = 0.0;

    /// The placement of a detector that is exactly `grid`: its axis pixel and sampling, no rotation.
    static DetectorPlacement of(const FocalGrid& grid) {
        const double ppl = grid.pixels_per_lambda_d();
        return {{0.5 * (grid.cols() - 1) - grid.center_x() * ppl, 0.5 * (grid.rows() - 1) - grid.center_y() * ppl}, ppl, 0.0};
    }

    /// This placement with the star `dx_px`, `dy_px` further along columns and rows and the detector turned
    /// `turn_rad` further (counter-clockwise).
    [[nodiscard]] DetectorPlacement moved(double dx_px, double dy_px, double turn_rad) const {
        return {{star.x + dx_px, star.y + dy_px}, pixels_per_lambda_d, rotation_rad + turn_rad};
    }

    /// The same detector seen at `ratio` times the wavelength: the star's pixel and the rotation kept, `ratio` times
    /// more pixels per λ/D (the pixels are fixed on the sky, λ/D grows with λ).
    [[nodiscard]] DetectorPlacement at_wavelength_ratio(double ratio) const {
        detail::require_wavelength_ratio(ratio, "DetectorPlacement::at_wavelength_ratio ratio");
        return {star, pixels_per_lambda_d * ratio, rotation_rad};
    }

    /// Throws unless every number is finite and the sampling positive.
    void validate() const {
        detail::require(std::isfinite(star.x) && std::isfinite(star.y), "DetectorPlacement star", "finite pixel coordinates");
        detail::require(std::isfinite(pixels_per_lambda_d) && pixels_per_lambda_d > 0, "DetectorPlacement pixels_per_lambda_d",
                        "a positive finite sampling", pixels_per_lambda_d);
        detail::require(std::isfinite(rotation_rad) && std::abs(rotation_rad) <= pi, "DetectorPlacement rotation_rad",
                        "an angle within ±π", rotation_rad);
    }

    /// The optics' focal-plane position (λ/D) that detector position (`col`, `row`) sees.
    [[nodiscard]] FocalPosition lambda_d(double col, double row) const {
        const double dx = (col - star.x) / pixels_per_lambda_d, dy = (row - star.y) / pixels_per_lambda_d;
        const double c = std::cos(rotation_rad), s = std::sin(rotation_rad);
        return {c * dx + s * dy, -s * dx + c * dy};
    }

    /// A `rows` × `cols` grid with this sampling whose axis pixel is the star's, in the detector's own axes: the
    /// grid that images from this detector, and dark holes drawn on them, live on.
    [[nodiscard]] FocalGrid detector_grid(int rows, int cols) const {
        validate();
        return {pixels_per_lambda_d, rows, cols, (0.5 * (cols - 1) - star.x) / pixels_per_lambda_d,
                (0.5 * (rows - 1) - star.y) / pixels_per_lambda_d};
    }
};

/// Converts angles between λ/D and milliarcseconds for one wavelength and pupil diameter.
class AngularScale {
public:
    /// The scale at `wavelength_m` through a pupil of `diameter_m` (both positive, metres).
    AngularScale(double wavelength_m, double diameter_m) : wavelength_m_(wavelength_m), diameter_m_(diameter_m) {
        detail::require(std::isfinite(wavelength_m) && wavelength_m > 0, "AngularScale wavelength_m",
                        "a positive wavelength in metres", wavelength_m);
        detail::require(std::isfinite(diameter_m) && diameter_m > 0, "AngularScale diameter_m",
                        "a positive diameter in metres", diameter_m);
    }
    /// Milliarcseconds in a radian.
    static constexpr double mas_per_radian = 180.0 / pi * 3600.0 * 1000.0;

    /// λ/D in milliarcseconds.
    [[nodiscard]] double mas_per_lambda_d() const { return wavelength_m_ / diameter_m_ * mas_per_radian; }
    /// An angle in λ/D, in milliarcseconds.
    [[nodiscard]] double to_mas(double lambda_d) const { return lambda_d * mas_per_lambda_d(); }
    /// An angle in milliarcseconds, in λ/D.
    [[nodiscard]] double to_lambda_d(double mas) const { return mas / mas_per_lambda_d(); }
    /// Detector sampling in pixels per λ/D for a pixel scale in mas per pixel.
    [[nodiscard]] double pixels_per_lambda_d(double mas_per_pixel) const {
        detail::require(std::isfinite(mas_per_pixel) && mas_per_pixel > 0, "AngularScale mas_per_pixel",
                        "a positive pixel scale", mas_per_pixel);
        return mas_per_lambda_d() / mas_per_pixel;
    }
    /// The wavelength, m.
    [[nodiscard]] double wavelength_m() const { return wavelength_m_; }
    /// The pupil diameter, m.
    [[nodiscard]] double diameter_m() const { return diameter_m_; }

private:
    double wavelength_m_;
    double diameter_m_;
};

}  // namespace darkhole
