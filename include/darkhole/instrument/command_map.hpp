#pragma once
// Command maps: the loop produces actuator heights, and an instrument may take something else. SPHERE applies a
// dark-hole command as reference slopes of its Shack–Hartmann, 1377 heights → 2480 slopes through the day's
// interaction matrix; any such linear map plugs in here.

#include <string>
#include <utility>

#include "darkhole/core/concepts.hpp"
#include "darkhole/core/types.hpp"

namespace darkhole {

/// mapped = matrix · heights + offset: `matrix` is outputs × heights (one column per actuator).
class LinearCommandMap {
public:
    /// The map `matrix` · heights + `offset` (empty: zero), finite, one offset per output.
    explicit LinearCommandMap(Eigen::MatrixXd matrix, Vector offset = {}) : matrix_(std::move(matrix)), offset_(std::move(offset)) {
        detail::require(matrix_.rows() >= 1 && matrix_.cols() >= 1, "LinearCommandMap matrix", "at least one output and one height",
                        matrix_.rows(), "x", matrix_.cols());
        detail::require(matrix_.allFinite(), "LinearCommandMap matrix", "finite entries");
        if (offset_.size() == 0) offset_ = Vector::Zero(matrix_.rows());
        detail::require_count<Eigen::Index>(offset_.size(), matrix_.rows(), "LinearCommandMap offset", "values (one per output)");
        detail::require(offset_.allFinite(), "LinearCommandMap offset", "finite values");
    }

    /// The number of heights it takes (columns).
    [[nodiscard]] Eigen::Index heights() const { return matrix_.cols(); }
    /// The number of commands it gives (rows).
    [[nodiscard]] Eigen::Index outputs() const { return matrix_.rows(); }
    /// The matrix, outputs × heights.
    [[nodiscard]] const Eigen::MatrixXd& matrix() const { return matrix_; }
    /// The offset, one per output.
    [[nodiscard]] const Vector& offset() const { return offset_; }

    /// The instrument's command for `heights`.
    [[nodiscard]] Vector operator()(const Vector& heights) const {
        detail::require_count<Eigen::Index>(heights.size(), matrix_.cols(), "LinearCommandMap heights", "heights (one per actuator)");
        detail::require(heights.allFinite(), "LinearCommandMap heights", "finite heights");
        return matrix_ * heights + offset_;
    }

private:
    Eigen::MatrixXd matrix_;
    Vector offset_;
};

/// Hardware that exposes an image for a command in its own units (slopes, voltages, …).
template <class D>
concept MappedDevice = requires(D& device, const Vector& mapped) {
    { device.image(mapped) } -> std::convertible_to<Image>;
    { device.focal_grid() } -> std::convertible_to<FocalGrid>;
};

/// An `Instrument` over a device that takes mapped commands: the loop's heights go through the map first.
template <MappedDevice D>
class MappedInstrument : public detail::WrapsDevice<D> {
public:
    /// The instrument over `device` (not owned), each command mapped by `map` before it is sent.
    MappedInstrument(D& device, LinearCommandMap map) : detail::WrapsDevice<D>(device), map_(std::move(map)) {}

    /// The device's image after the heights, mapped, are applied.
    [[nodiscard]] Image image(const Vector& heights) { return this->device_->image(map_(heights)); }
    /// The device's detector grid.
    [[nodiscard]] FocalGrid focal_grid() const { return this->device_->focal_grid(); }
    /// The map in use.
    [[nodiscard]] const LinearCommandMap& map() const { return map_; }

private:
    LinearCommandMap map_;
};

}  // namespace darkhole
