#pragma once
// A coronagraph imaged on a detector that is shifted, scaled and rotated against the optics (a
// `DetectorPlacement`): the exact Fourier sum from every open pixel of the Lyot stop to every detector pixel.
// A rotation makes the transform non-separable, so it is not two small MFTs but one matrix product through the
// open pupil pixels; simulations use it as the truth a registered model is compared with.

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <utility>
#include <vector>

#include "darkhole/optics/optical_model.hpp"

namespace darkhole {

/// The coronagraph `C` with its detector placed by `placement`, `rows` × `cols` pixels. With the pixel offset
/// (dx, dy) from the star, a pupil sample at (x, y) adds exp(−2πi·(dx·a + dy·b)) with (a, b) = R(θ)·(x, y) / sampling,
/// so the detector field is Z_y · diag(v) · Z_x, v the stopped Lyot-plane field on the open pixels: exact for any
/// rotation, at rows·cols multiply-adds per open pixel.
template <Coronagraph C>
class PlacedDetector {
public:
    /// `coronagraph`'s optics imaged on a `rows` × `cols` detector placed as `placement` says.
    PlacedDetector(C coronagraph, const DetectorPlacement& placement, int rows, int cols)
        : coronagraph_(std::move(coronagraph)), placement_(placement), detector_(placement.detector_grid(rows, cols)) {
        const PupilGrid& pupil = coronagraph_.pupil_grid();
        const Eigen::ArrayXd x = pupil.axis().coordinates();
        const Image& stop = coronagraph_.lyot_stop();
        for (Eigen::Index i = 0; i < stop.size(); ++i)
            if (stop(i) != 0) open_.push_back(i);
        detail::require(!open_.empty(), "PlacedDetector coronagraph", "a Lyot stop that lets some light through");
        const auto open = static_cast<Eigen::Index>(open_.size());
        constexpr double max_elements = 1 << 29;  // 8 GiB of kernels: beyond it, bad_alloc would be all a user saw
        detail::require(static_cast<double>(rows + cols) * static_cast<double>(open) <= max_elements, "PlacedDetector rows/cols",
                        "a detector whose kernels (rows + cols) x open Lyot pixels fit in 8 GiB", rows, " x ", cols, " with ", open, " open pixels");
        const double c = std::cos(placement.rotation_rad), s = std::sin(placement.rotation_rad), ppl = placement.pixels_per_lambda_d;
        z_y_.resize(rows, open);
        z_x_.resize(open, cols);
        stop_open_.resize(open);
        for (Eigen::Index p = 0; p < open; ++p) {
            const Eigen::Index i = open_[static_cast<std::size_t>(p)], n = stop.rows();
            const double px = x(i / n), py = x(i % n);
            const double a = (c * px - s * py) / ppl, b = (s * px + c * py) / ppl;
            for (Eigen::Index r = 0; r < rows; ++r) z_y_(r, p) = std::polar(1.0, -2 * pi * (static_cast<double>(r) - placement.star.y) * b);
            for (Eigen::Index q = 0; q < cols; ++q) z_x_(p, q) = std::polar(1.0, -2 * pi * (static_cast<double>(q) - placement.star.x) * a);
            stop_open_(p) = stop(i);
        }
        // the MFT's energy-conserving scale, √(dx·du) per axis
        scale_ = pupil.pixel_size() * detector_.pixel_size();
    }

    /// The coronagraph behind the detector.
    [[nodiscard]] const C& coronagraph() const { return coronagraph_; }
    /// Where the detector sits.
    [[nodiscard]] const DetectorPlacement& placement() const { return placement_; }
    /// The pupil grid.
    [[nodiscard]] const PupilGrid& pupil_grid() const { return coronagraph_.pupil_grid(); }
    /// The detector's pixels in its own axes (sampling and star position; the rotation is the placement's).
    [[nodiscard]] const FocalGrid& focal_grid() const { return detector_; }
    /// The Lyot stop.
    [[nodiscard]] const Image& lyot_stop() const { return coronagraph_.lyot_stop(); }

    /// The same optics and detector at `ratio` times the wavelength (the detector's pixels fixed on the sky): a
    /// placed detector over a band.
    [[nodiscard]] PlacedDetector at_wavelength_ratio(double ratio) const
        requires ChromaticCoronagraph<C>
    {
        return {coronagraph_.at_wavelength_ratio(ratio), placement_.at_wavelength_ratio(ratio), static_cast<int>(detector_.rows()),
                static_cast<int>(detector_.cols())};
    }

    /// The Lyot-plane field before the stop.
    [[nodiscard]] Field lyot_plane_field(const Field& entrance) const { return coronagraph_.lyot_plane_field(entrance); }
    /// The field on the placed detector.
    [[nodiscard]] Field detector_field(const Field& entrance) const { return image_lyot_plane(lyot_plane_field(entrance)); }
    /// The off-axis PSF's field on the placed detector (no mask), for the normalisation.
    [[nodiscard]] Field off_axis_field(const Field& entrance) const {
        detail::require_shape(entrance, pupil_grid().size(), pupil_grid().size(), "coronagraph entrance field");
        return image_lyot_plane(entrance);
    }

private:
    [[nodiscard]] Field image_lyot_plane(const Field& lyot_plane) const {
        // Blocks of open pixels keep the scaled copy of Z_x small.
        constexpr Eigen::Index block = 2048;
        const auto open = static_cast<Eigen::Index>(open_.size());
        Eigen::MatrixXcd image = Eigen::MatrixXcd::Zero(z_y_.rows(), z_x_.cols()), scaled;
        for (Eigen::Index first = 0; first < open; first += block) {
            const Eigen::Index count = std::min(block, open - first);
            Eigen::VectorXcd v(count);
            for (Eigen::Index p = 0; p < count; ++p) v(p) = lyot_plane(open_[static_cast<std::size_t>(first + p)]) * stop_open_(first + p);
            scaled.noalias() = v.asDiagonal() * z_x_.middleRows(first, count);
            image.noalias() += z_y_.middleCols(first, count) * scaled;
        }
        return image.array() * scale_;
    }

    C coronagraph_;
    DetectorPlacement placement_;
    FocalGrid detector_;
    std::vector<Eigen::Index> open_;
    Eigen::MatrixXcd z_y_, z_x_;
    Eigen::VectorXd stop_open_;
    double scale_ = 1.0;
};

/// `model` with its detector, `rows` × `cols` pixels, placed by `placement` (same optics, DMs in and out of the pupil,
/// and aberrations).
template <Coronagraph C>
OpticalModel<PlacedDetector<C>> on_placed_detector(const OpticalModel<C>& model, const DetectorPlacement& placement, int rows, int cols) {
    return model.with_coronagraph(PlacedDetector<C>(model.coronagraph(), placement, rows, cols));
}

}  // namespace darkhole
