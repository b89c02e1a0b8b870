#pragma once
// Deformable mirror: a square actuator grid, its influence functions, dead actuators, and the surface it makes.

#include <algorithm>
#include <cmath>
#include <optional>
#include <utility>
#include <vector>

#include "darkhole/core/grid.hpp"

namespace darkhole {

/// An actuator that does not follow its command: its surface stays at `height_m` times its influence.
struct DeadActuator {
    /// The actuator's command index.
    int index = 0;
    /// The height (m) its surface stays at.
    double height_m = 0.0;
};

/// Geometry of a square DM, lengths in units of the pupil diameter D. Defaults: SPHERE's 41×41 HODM, 40
/// actuator pitches across the pupil. An actuator is active if its centre lies within the pupil radius plus
/// `active_margin` pitches (1.05 pitch counts SPHERE's 1377 actuators in the pupil) and it is not dead.
struct DmGeometry {
    /// Actuators along each side.
    int actuators_across = 41;
    /// Actuator pitch, units of D.
    double pitch = 1.0 / 40.0;
    /// x of the actuator grid's centre, units of D.
    double center_x = 0.0;
    /// y of the actuator grid's centre, units of D.
    double center_y = 0.0;
    /// Value of the Gaussian influence function at the neighbouring actuator.
    double coupling = 0.3;
    /// Influence functions are truncated beyond this many pitches from their actuator.
    double support_radius = 3.0;
    /// Actuators whose centre is within the pupil radius plus this many pitches are controlled.
    double active_margin = 1.05;
    /// Actuators that do not follow their command.
    std::vector<DeadActuator> dead = {};
};

/// Position (units of D) of actuator `index` of a DM with `geometry`: row-major, row 0 at the bottom.
inline std::pair<double, double> actuator_position(const DmGeometry& geometry, int index) {
    const int n = geometry.actuators_across;
    const double centre = 0.5 * (n - 1);
    return {(index % n - centre) * geometry.pitch + geometry.center_x, (index / n - centre) * geometry.pitch + geometry.center_y};
}

/// A sampled influence function: `map` centred on its array centre, `samples_per_pitch` samples per pitch.
struct SampledInfluence {
    /// The influence function's samples.
    Image map;
    /// Samples of `map` per actuator pitch.
    double samples_per_pitch = 1.0;
};

/// One actuator's influence on the pupil grid: `values` cover rows [row0, row0 + values.rows()) and columns
/// [col0, col0 + values.cols()).
struct InfluencePatch {
    /// First pupil row the patch covers.
    int row0 = 0;
    /// First pupil column the patch covers.
    int col0 = 0;
    /// The influence on the rows and columns it covers.
    Image values;
};

/// A DM in a pupil plane. Commands are surface heights in metres, one per actuator, row-major over the grid
/// (index = row·actuators_across + column, row 0 at the bottom); entries of dead actuators are ignored.
class DeformableMirror {
public:
    /// A DM with Gaussian influence functions set by `geometry.coupling`.
    DeformableMirror(const PupilGrid& grid, DmGeometry geometry) : grid_(grid), geometry_(std::move(geometry)) {
        validate();
        detail::require(std::isfinite(geometry_.coupling) && geometry_.coupling > 0 && geometry_.coupling < 1,
                        "DmGeometry coupling", "a coupling in (0, 1)", geometry_.coupling);
        const double sigma2 = -0.5 / std::log(geometry_.coupling);  // in pitch², so h(1 pitch) = coupling
        build_patches([&](double dx, double dy) { return std::exp(-(dx * dx + dy * dy) / (2.0 * sigma2)); });
    }

    /// A DM whose influence function is the sampled map (bilinear interpolation between samples).
    DeformableMirror(const PupilGrid& grid, DmGeometry geometry, const SampledInfluence& influence)
        : grid_(grid), geometry_(std::move(geometry)) {
        validate();
        detail::require(influence.map.rows() >= 2 && influence.map.cols() >= 2, "SampledInfluence map",
                        "at least 2x2 samples", influence.map.rows(), "x", influence.map.cols());
        detail::require_finite(influence.map, "SampledInfluence map");
        detail::require(std::isfinite(influence.samples_per_pitch) && influence.samples_per_pitch > 0,
                        "SampledInfluence samples_per_pitch", "a positive sampling", influence.samples_per_pitch);
        const Image& m = influence.map;
        const double cy = 0.5 * static_cast<double>(m.rows() - 1), cx = 0.5 * static_cast<double>(m.cols() - 1);
        build_patches([&](double dx, double dy) {
            const double fx = cx + dx * influence.samples_per_pitch, fy = cy + dy * influence.samples_per_pitch;
            if (fx < 0 || fy < 0 || fx > m.cols() - 1 || fy > m.rows() - 1) return 0.0;
            const auto x0 = std::min<Eigen::Index>(static_cast<Eigen::Index>(fx), m.cols() - 2);
            const auto y0 = std::min<Eigen::Index>(static_cast<Eigen::Index>(fy), m.rows() - 2);
            const double tx = fx - x0, ty = fy - y0;
            return (1 - ty) * ((1 - tx) * m(y0, x0) + tx * m(y0, x0 + 1)) +
                   ty * ((1 - tx) * m(y0 + 1, x0) + tx * m(y0 + 1, x0 + 1));
        });
    }

    /// The pupil grid the surfaces are sampled on.
    [[nodiscard]] const PupilGrid& grid() const { return grid_; }
    /// The DM's geometry.
    [[nodiscard]] const DmGeometry& geometry() const { return geometry_; }
    /// Actuators along each side.
    [[nodiscard]] int actuators_across() const { return geometry_.actuators_across; }
    /// All actuators, active or not: the length of a command vector.
    [[nodiscard]] int actuator_count() const { return geometry_.actuators_across * geometry_.actuators_across; }
    /// Indices of the actuators in the pupil that follow their command, ascending.
    [[nodiscard]] const std::vector<int>& active_actuators() const { return active_; }
    /// Indices of the actuators whose centre lies in the pupil, dead ones included.
    [[nodiscard]] const std::vector<int>& actuators_in_pupil() const { return in_pupil_; }
    /// Whether actuator `index` is dead.
    [[nodiscard]] bool is_dead(int index) const { return dead_height_[static_cast<std::size_t>(index)].has_value(); }
    /// x position of actuator `index`, units of D.
    [[nodiscard]] double actuator_x(int index) const { return actuator_position(geometry_, index).first; }
    /// y position of actuator `index`, units of D.
    [[nodiscard]] double actuator_y(int index) const { return actuator_position(geometry_, index).second; }
    /// Index of the actuator at grid `row` and `column`.
    [[nodiscard]] int index(int row, int column) const {
        detail::require(row >= 0 && row < actuators_across() && column >= 0 && column < actuators_across(),
                        "DeformableMirror::index row/column", "positions inside the actuator grid", row, ", ",
                        column);
        return row * actuators_across() + column;
    }
    /// Influence of actuator `index` for a unit command (1 m).
    [[nodiscard]] const InfluencePatch& influence(int index) const {
        require_index(index, "DeformableMirror::influence index");
        return patches_[static_cast<std::size_t>(index)];
    }

    /// Surface height map (m) on the pupil grid for `command` (m, one entry per actuator).
    [[nodiscard]] Image surface(const Vector& command) const {
        detail::require_count<Eigen::Index>(command.size(), actuator_count(), "DeformableMirror::surface command", "heights (one per actuator)");
        detail::require(command.allFinite(), "DeformableMirror::surface command", "finite heights in metres");
        Image s = Image::Zero(grid_.size(), grid_.size());
        for (int k = 0; k < actuator_count(); ++k) {
            const auto& dead = dead_height_[static_cast<std::size_t>(k)];
            const double a = dead ? *dead : command(k);
            if (a == 0.0) continue;
            const auto& p = patches_[static_cast<std::size_t>(k)];
            s.block(p.row0, p.col0, p.values.rows(), p.values.cols()) += a * p.values;
        }
        return s;
    }

    /// The surface (m) that heights of the active actuators alone make (`active_actuators()` order, the others and
    /// the dead heights left out): the linear part of `surface`, what a change of the command changes.
    [[nodiscard]] Image active_surface(const Vector& active_heights) const {
        detail::require_count<Eigen::Index>(active_heights.size(), static_cast<Eigen::Index>(active_.size()),
                                            "DeformableMirror::active_surface active_heights", "heights (one per active actuator)");
        Image s = Image::Zero(grid_.size(), grid_.size());
        for (std::size_t i = 0; i < active_.size(); ++i) {
            const double a = active_heights(static_cast<Eigen::Index>(i));
            if (a == 0.0) continue;
            const auto& p = patches_[static_cast<std::size_t>(active_[i])];
            s.block(p.row0, p.col0, p.values.rows(), p.values.cols()) += a * p.values;
        }
        return s;
    }
    /// The transpose of `active_surface`: each active actuator's influence summed against `map` on the pupil grid.
    [[nodiscard]] Vector active_surface_transpose(const Image& map) const {
        detail::require_shape(map, grid_.size(), grid_.size(), "DeformableMirror::active_surface_transpose map");
        Vector out(static_cast<Eigen::Index>(active_.size()));
        for (std::size_t i = 0; i < active_.size(); ++i) {
            const auto& p = patches_[static_cast<std::size_t>(active_[i])];
            out(static_cast<Eigen::Index>(i)) = (map.block(p.row0, p.col0, p.values.rows(), p.values.cols()) * p.values).sum();
        }
        return out;
    }

    /// A full command from heights of the active actuators only (others 0), in `active_actuators()` order.
    [[nodiscard]] Vector expand(const Vector& active_command) const {
        detail::require_count<Eigen::Index>(active_command.size(), static_cast<Eigen::Index>(active_.size()),
                                            "DeformableMirror::expand active_command", "heights (one per active actuator)");
        Vector full = Vector::Zero(actuator_count());
        for (std::size_t i = 0; i < active_.size(); ++i) full(active_[i]) = active_command(static_cast<Eigen::Index>(i));
        return full;
    }
    /// The heights of the active actuators taken from a full command.
    [[nodiscard]] Vector restrict(const Vector& command) const {
        detail::require_count<Eigen::Index>(command.size(), actuator_count(), "DeformableMirror::restrict command", "heights (one per actuator)");
        Vector active(static_cast<Eigen::Index>(active_.size()));
        for (std::size_t i = 0; i < active_.size(); ++i) active(static_cast<Eigen::Index>(i)) = command(active_[i]);
        return active;
    }

private:
    void require_index(int index, std::string_view argument) const {
        detail::require(index >= 0 && index < actuator_count(), argument, "an actuator index in [0, actuator_count)", index,
                        " (actuator_count ", actuator_count(), ")");
    }

    void validate() {
        const auto& g = geometry_;
        detail::require(g.actuators_across >= 1 && g.actuators_across <= 1000, "DmGeometry actuators_across",
                        "between 1 and 1000", g.actuators_across);
        detail::require(std::isfinite(g.pitch) && g.pitch > 0 && g.pitch * g.actuators_across <= 10.0,
                        "DmGeometry pitch", "a positive pitch in units of D (grid at most 10 D wide)", g.pitch);
        detail::require(std::isfinite(g.center_x) && std::isfinite(g.center_y), "DmGeometry center",
                        "finite coordinates");
        detail::require(std::isfinite(g.support_radius) && g.support_radius > 0, "DmGeometry support_radius",
                        "a positive radius in pitches", g.support_radius);
        detail::require(std::isfinite(g.active_margin), "DmGeometry active_margin", "a finite margin in pitches");
        dead_height_.assign(static_cast<std::size_t>(actuator_count()), std::nullopt);
        for (const auto& d : g.dead) {
            require_index(d.index, "DmGeometry dead index");
            detail::require(std::isfinite(d.height_m), "DmGeometry dead height_m", "a finite height");
            dead_height_[static_cast<std::size_t>(d.index)] = d.height_m;
        }
        const double limit = 0.5 + g.active_margin * g.pitch;
        for (int k = 0; k < actuator_count(); ++k) {
            if (std::hypot(actuator_x(k), actuator_y(k)) > limit) continue;
            in_pupil_.push_back(k);
            if (!is_dead(k)) active_.push_back(k);
        }
    }

    /// Samples `influence(dx, dy)` (offsets in pitches) around every actuator within the support radius.
    template <class Influence>
    void build_patches(Influence influence) {
        const Axis axis = grid_.axis();
        const double reach = geometry_.support_radius * geometry_.pitch;
        patches_.resize(static_cast<std::size_t>(actuator_count()));
        for (int k = 0; k < actuator_count(); ++k) {
            const double xa = actuator_x(k), ya = actuator_y(k);
            const auto first = [&](double c) {
                return std::clamp(static_cast<int>(std::ceil((c - reach - axis.coordinate(0)) / axis.step)), 0,
                                  grid_.size());
            };
            const auto last = [&](double c) {
                return std::clamp(static_cast<int>(std::floor((c + reach - axis.coordinate(0)) / axis.step)) + 1,
                                  0, grid_.size());
            };
            auto& p = patches_[static_cast<std::size_t>(k)];
            p.col0 = first(xa);
            p.row0 = first(ya);
            p.values = Image::Zero(std::max(0, last(ya) - p.row0), std::max(0, last(xa) - p.col0));
            for (Eigen::Index c = 0; c < p.values.cols(); ++c)
                for (Eigen::Index r = 0; r < p.values.rows(); ++r) {
                    const double dx = (axis.coordinate(p.col0 + c) - xa) / geometry_.pitch;
                    const double dy = (axis.coordinate(p.row0 + r) - ya) / geometry_.pitch;
                    if (dx * dx + dy * dy <= geometry_.support_radius * geometry_.support_radius)
                        p.values(r, c) = influence(dx, dy);
                }
        }
    }

    PupilGrid grid_;
    DmGeometry geometry_;
    std::vector<std::optional<double>> dead_height_;
    std::vector<int> in_pupil_;
    std::vector<int> active_;
    std::vector<InfluencePatch> patches_;
};

}  // namespace darkhole
