#pragma once
// An instrument given as functions: what a binding (Python), a plug-in or a bench's own code hands the loop and the
// experiment room when the instrument is not a C++ class of its own. One type for every such instrument, so that the
// experiment's templates are compiled for it once.

#include <cmath>
#include <cstddef>
#include <functional>
#include <string>
#include <utility>
#include <vector>

#include "darkhole/core/error.hpp"
#include "darkhole/core/grid.hpp"
#include "darkhole/core/types.hpp"

namespace darkhole {

/// An instrument given as functions. `take` returns one exposure's images for a DM command: one image from one
/// camera, or one per sub-band (in the band's order) from a camera per sub-band; `image` is their sum weighted by
/// each camera's share of the light, so it is an `Instrument` and, with several cameras, a `SubBandInstrument`.
/// `count` (optional) says how many exposures the bench has taken and `resume` (optional) continues its count, as a
/// resumed run needs for its noise; without them the instrument counts the exposures it asked for.
class FunctionInstrument {
public:
    /// One exposure's images for a command.
    using Take = std::function<std::vector<Image>(const Vector&)>;

    /// `weights`: each camera's share of the light, one per image `take` returns ({1}: one camera).
    FunctionInstrument(FocalGrid grid, Take take, std::vector<double> weights = {1.0})
        : grid_(std::move(grid)), take_(std::move(take)), weights_(std::move(weights)) {
        detail::require(static_cast<bool>(take_), "FunctionInstrument take", "a function");
        detail::require(!weights_.empty(), "FunctionInstrument weights", "one weight per camera, at least one");
        for (const double w : weights_) detail::require(std::isfinite(w) && w >= 0, "FunctionInstrument weights", "finite, non-negative weights", w);
    }

    /// The exposure count the bench keeps, if it says it (else the instrument counts).
    std::function<long()> count;
    /// Continues the bench's count after `images` exposures (a resumed run), if it can.
    std::function<void(long)> resume;

    /// The detector grid.
    [[nodiscard]] const FocalGrid& focal_grid() const { return grid_; }
    /// Images per exposure: 1, or one per sub-band.
    [[nodiscard]] std::size_t cameras() const { return weights_.size(); }
    /// Each camera's share of the light.
    [[nodiscard]] const std::vector<double>& weights() const { return weights_; }

    /// One exposure for `command`: each camera's image, checked against the grid.
    [[nodiscard]] std::vector<Image> images(const Vector& command) {
        std::vector<Image> out = take_(command);
        ++taken_;
        detail::require_count(out.size(), weights_.size(), "FunctionInstrument images", "images (one per camera)");
        for (const Image& image : out) detail::require_shape(image, grid_.rows(), grid_.cols(), "FunctionInstrument image");
        return out;
    }
    /// One exposure's image of all the light: the one camera's, or the cameras' weighted by their light (their images
    /// kept for `last_sub_band_images`).
    [[nodiscard]] Image image(const Vector& command) {
        std::vector<Image> per_camera = images(command);
        if (per_camera.size() == 1) return std::move(per_camera.front());
        Image sum = Image::Zero(grid_.rows(), grid_.cols());
        for (std::size_t b = 0; b < per_camera.size(); ++b) sum += weights_[b] * per_camera[b];
        last_ = std::move(per_camera);
        return sum;
    }
    /// With a camera per sub-band, the images `image` last summed; empty with one camera.
    [[nodiscard]] const std::vector<Image>& last_sub_band_images() const { return last_; }

    /// Exposures taken so far.
    [[nodiscard]] long images_taken() const { return count ? count() : taken_; }
    /// Continues as if `images` exposures had been taken.
    void resume_after(long images) {
        detail::require(images >= 0, "FunctionInstrument::resume_after images", "a non-negative count", images);
        taken_ = images;
        if (resume) resume(images);
    }

private:
    FocalGrid grid_;
    Take take_;
    std::vector<double> weights_;
    std::vector<Image> last_;
    long taken_ = 0;
};

}  // namespace darkhole
