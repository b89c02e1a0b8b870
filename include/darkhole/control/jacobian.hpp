#pragma once
// The Jacobian G of an optical model: the change of the normalised detector field in the dark hole per metre
// of surface on each active actuator, around any DM state.

#include <Eigen/Dense>
#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <type_traits>
#include <utility>
#include <vector>

#include "darkhole/core/parallel.hpp"
#include "darkhole/masks/dark_hole.hpp"
#include "darkhole/optics/optical_model.hpp"
#include "darkhole/optics/patch_imaging.hpp"
#include "darkhole/optics/registration.hpp"

namespace darkhole {

/// A Jacobian with the bookkeeping to use it: rows follow `Region::indices()` of the dark hole, columns the
/// active actuators (`actuators`, command indices: DM 0's, then DM 1's, ...), entries in normalised field per
/// metre of surface.
struct Jacobian {
    /// ∂E/∂a: one row per dark-hole pixel, one column per active actuator (normalised field per metre).
    Eigen::MatrixXcd matrix;
    /// The command index of each column.
    std::vector<int> actuators;
    /// The length of a command (every actuator of every DM).
    int actuator_count = 0;
    /// The pixel index (column-major, on the focal grid) of each row.
    std::vector<Eigen::Index> pixels;
    /// The DM command it was linearised around.
    Vector command;
    /// The first column of each DM's columns, in DM order (one DM: {0}).
    std::vector<Eigen::Index> dm_columns = {0};
};

/// Told how many of the Jacobian's columns are done, of how many; called from one thread at a time.
using JacobianProgress = std::function<void(Eigen::Index done, Eigen::Index total)>;

namespace detail {

template <Coronagraph C>
void require_jacobian_inputs(const OpticalModel<C>& model, const Region& dark_hole, const Vector& command) {
    require(dark_hole.grid() == model.focal_grid(), "dark_hole", "a region on the model's detector grid");
    require(!dark_hole.empty(), "dark_hole", "a region with at least one pixel");
    require_count<Eigen::Index>(command.size(), model.actuator_count(), "jacobian command", "heights (one per actuator)");
}

inline Jacobian empty_jacobian(const DeformableMirror& dm, const Region& dark_hole, const Vector& command) {
    Jacobian j;
    j.actuators = dm.active_actuators();
    j.actuator_count = dm.actuator_count();
    j.pixels = dark_hole.indices();
    j.command = command;
    j.matrix.resize(static_cast<Eigen::Index>(j.pixels.size()), static_cast<Eigen::Index>(j.actuators.size()));
    advise_huge_pages(j.matrix.data(), static_cast<std::size_t>(j.matrix.size()) * sizeof(Complex));
    return j;
}

/// An unfilled Jacobian with the columns of every DM of `model`.
template <Coronagraph C>
Jacobian empty_jacobian(const OpticalModel<C>& model, const Region& dark_hole, const Vector& command) {
    Jacobian j = empty_jacobian(model.dm(), dark_hole, command);
    if (model.dm_count() == 1) return j;
    j.actuators = model.active_actuators();
    j.actuator_count = model.actuator_count();
    j.dm_columns.clear();
    Eigen::Index column = 0;
    for (std::size_t i = 0; i < model.dm_count(); ++i) {
        j.dm_columns.push_back(column);
        column += static_cast<Eigen::Index>(model.dm(i).active_actuators().size());
    }
    j.matrix.resize(static_cast<Eigen::Index>(j.pixels.size()), static_cast<Eigen::Index>(j.actuators.size()));
    advise_huge_pages(j.matrix.data(), static_cast<std::size_t>(j.matrix.size()) * sizeof(Complex));
    return j;
}

/// The change of the field entering the coronagraph per metre on the Jacobian's column `k` (divided by i·4π/λ)
/// as a patch: the influence times the entrance field for DMs in the pupil, `actuator_patch` otherwise.
template <Coronagraph C>
struct ColumnFields {
    const OpticalModel<C>& model;
    const Jacobian& j;
    Field entrance;
    std::optional<DmPlaneFields> through;

    ColumnFields(const OpticalModel<C>& m, const Jacobian& jacobian, const Vector& command) : model(m), j(jacobian) {
        if (model.dms_in_pupil()) entrance = model.entrance_field(command);
        else through = model.dm_plane_fields(command);
    }
    [[nodiscard]] FieldPatch operator()(Eigen::Index k) const {
        const int index = j.actuators[static_cast<std::size_t>(k)];
        if (through) return model.actuator_patch(*through, index);
        std::size_t d = 0;
        while (d + 1 < model.dm_count() && index >= model.command_offset(d + 1)) ++d;
        const auto& patch = model.dm(d).influence(index - model.command_offset(d));
        return {patch.row0, patch.col0,
                entrance.block(patch.row0, patch.col0, patch.values.rows(), patch.values.cols()) * patch.values};
    }
};

}  // namespace detail

/// The Jacobian by one full propagation of the perturbed entrance field per actuator (through the planes of
/// out-of-pupil DMs on the whole grid), the actuators shared among threads. Any coronagraph: the general path of
/// `JacobianPlan` for policies without a structure of their own, and the reference the fast paths are checked
/// against. `progress`, if given, hears of each finished column.
template <Coronagraph C>
Jacobian jacobian_by_propagation(const OpticalModel<C>& model, const Region& dark_hole, const Vector& command,
                                 const JacobianProgress& progress = {}) {
    detail::require_jacobian_inputs(model, dark_hole, command);
    Jacobian j = detail::empty_jacobian(model, dark_hole, command);
    const Complex factor = Complex(0.0, 4.0 * pi / model.wavelength_m()) * model.field_scale();
    const int n = model.pupil_grid().size();
    const detail::ColumnFields<C> columns(model, j, command);
    const auto actuators = static_cast<Eigen::Index>(j.actuators.size());
    std::atomic<Eigen::Index> done{0};
#pragma omp parallel
    {
        Field x;
#pragma omp for schedule(dynamic)
        for (Eigen::Index k = 0; k < actuators; ++k) {
            if (columns.through) {
                x = model.actuator_field(*columns.through, j.actuators[static_cast<std::size_t>(k)]);  // the whole grid
            } else {
                const FieldPatch patch = columns(k);
                x = Field::Zero(n, n);
                x.block(patch.row0, patch.col0, patch.values.rows(), patch.values.cols()) = patch.values;
            }
            const Field e = model.coronagraph().detector_field(x);
            for (std::size_t p = 0; p < j.pixels.size(); ++p) j.matrix(static_cast<Eigen::Index>(p), k) = factor * e(j.pixels[p]);
            ++done;
            if (progress) {
#pragma omp critical(darkhole_jacobian_progress)
                progress(done.load(), actuators);
            }
        }
    }
    return j;
}

/// The part of a Jacobian that depends only on the coronagraph and the dark hole, not on the DM state or the
/// aberrations: build it once and re-linearise with it as often as the loop needs.
///
/// ∂E/∂a_k = i·(4π/λ)·C[X_k], X_k = W·h_k the entrance field W times actuator k's influence h_k: a patch, which
/// `PatchImaging` carries to the dark hole in closed form for the Lyot, perfect and no coronagraph (the direct
/// term of each patch, then the Babinet term of a batch of actuators in two matrix products). Any further policy
/// (the phase masks, a user's own) takes the general path, one propagation per actuator over threads
/// (`jacobian_by_propagation`). Immutable after construction: share it freely.
template <Coronagraph C>
class JacobianPlan {
    static constexpr bool closed_form = patch_imaging_policy<C>;
    static constexpr bool lyot = std::is_same_v<C, LyotCoronagraph>;
    struct General {};  // the general path keeps nothing

public:
    /// Precomputes what `model`'s coronagraph and `dark_hole` fix.
    JacobianPlan(const OpticalModel<C>& model, const Region& dark_hole) : coronagraph_(model.coronagraph()), dark_hole_(dark_hole), imaging_(make_imaging(model, dark_hole)) {}

    /// The dark hole the plan is for.
    [[nodiscard]] const Region& dark_hole() const { return dark_hole_; }
    /// Lyot coronagraph: the number R of Babinet modes kept (0 for other policies).
    [[nodiscard]] Eigen::Index babinet_modes() const {
        if constexpr (closed_form) return imaging_.babinet_modes();
        else return 0;
    }
    /// Lyot coronagraph: the ranks kept of the mask-grid MFT kernels along y and x (0 for other policies).
    [[nodiscard]] std::pair<Eigen::Index, Eigen::Index> mask_kernel_ranks() const {
        if constexpr (closed_form) return imaging_.mask_kernel_ranks();
        else return {0, 0};
    }

    /// The Jacobian of `model` (with this plan's coronagraph; any aberrations) around `command`. `progress`, if
    /// given, hears of each finished batch of columns.
    [[nodiscard]] Jacobian operator()(const OpticalModel<C>& model, const Vector& command, const JacobianProgress& progress = {}) const {
        require_model(model);
        detail::require_jacobian_inputs(model, dark_hole_, command);
        if constexpr (!closed_form) {
            return jacobian_by_propagation(model, dark_hole_, command, progress);
        } else {
            Jacobian j = detail::empty_jacobian(model, dark_hole_, command);
            const detail::ColumnFields<C> column_field(model, j, command);
            const Complex factor = Complex(0.0, 4.0 * pi / model.wavelength_m()) * model.field_scale();
            const auto actuators = static_cast<Eigen::Index>(j.actuators.size());
            // Batches of columns, in parallel: the direct term and (Lyot) the coefficients Y_k of each patch, then
            // the Babinet term of the batch in two matrix products. Each thread reuses its buffers from batch to
            // batch: on a virtual machine, first touching fresh memory costs more than the products.
            constexpr Eigen::Index batch = 128;
            const Eigen::Index batches = (actuators + batch - 1) / batch;
            std::atomic<Eigen::Index> done{0};
#pragma omp parallel
            {
                typename PatchImaging<C>::Buffers buffers;
                Eigen::MatrixXcd y_batch(imaging_.coefficient_count(), batch);
#pragma omp for schedule(dynamic)
                for (Eigen::Index batch_index = 0; batch_index < batches; ++batch_index) {
                    const Eigen::Index first = batch_index * batch, count = std::min(batch, actuators - first);
                    for (Eigen::Index b = 0; b < count; ++b) {
                        const FieldPatch patch = column_field(first + b);
                        imaging_.direct(patch, j.matrix.col(first + b), buffers);
                        if constexpr (lyot) imaging_.babinet_coefficients(patch, y_batch.col(b));
                    }
                    auto columns = j.matrix.middleCols(first, count);
                    if constexpr (lyot) imaging_.subtract_babinet(y_batch.leftCols(count), columns);
                    columns *= factor;
                    done += count;
                    if (progress) {
#pragma omp critical(darkhole_jacobian_progress)
                        progress(done.load(), actuators);  // loaded inside: the counts a callback sees never go down
                    }
                }
            }
            return j;
        }
    }

private:
    static auto make_imaging(const OpticalModel<C>& model, const Region& dark_hole) {
        detail::require(dark_hole.grid() == model.focal_grid(), "dark_hole", "a region on the model's detector grid");
        detail::require(!dark_hole.empty(), "dark_hole", "a region with at least one pixel");
        if constexpr (closed_form) return PatchImaging<C>(model.coronagraph(), dark_hole);
        else return General{};
    }

    void require_model(const OpticalModel<C>& model) const {
        const C& c = model.coronagraph();
        bool same = c.pupil_grid() == coronagraph_.pupil_grid() && c.focal_grid() == coronagraph_.focal_grid() &&
                    detail::same_map(c.lyot_stop(), coronagraph_.lyot_stop());
        if constexpr (lyot) same = same && detail::same_map(c.fpm_area(), coronagraph_.fpm_area()) &&
                                   c.fpm().pixels_per_lambda_d() == coronagraph_.fpm().pixels_per_lambda_d();
        if constexpr (std::is_same_v<C, PerfectCoronagraph>) same = same && detail::same_map(c.reference_amplitude(), coronagraph_.reference_amplitude());
        detail::require(same, "JacobianPlan model", "a model with the coronagraph the plan was built for");
    }

    C coronagraph_;
    Region dark_hole_;
    typename patch_imaging_or<C, General>::type imaging_;
};

/// The Jacobian of `model` over `dark_hole` around `command`, ∂E/∂a_k = i·(4π/λ)·C[W·h_k] with W the entrance
/// field: a `JacobianPlan` built and used once. Keep a plan to re-linearise without rebuilding it.
template <Coronagraph C>
Jacobian jacobian(const OpticalModel<C>& model, const Region& dark_hole, const Vector& command, const JacobianProgress& progress = {}) {
    detail::require_jacobian_inputs(model, dark_hole, command);
    return JacobianPlan<C>(model, dark_hole)(model, command, progress);
}

/// A hook for `LoopOptions::jacobian`: Jacobians of `model` over `dark_hole` around each command it is given,
/// all from one `JacobianPlan`, built the first time it is called (a loop that never re-linearises never pays
/// for it). `model` must outlive the hook.
template <Coronagraph C>
std::function<Jacobian(const Vector&)> relinearization(const OpticalModel<C>& model, const Region& dark_hole) {
    auto plan = std::make_shared<std::optional<JacobianPlan<C>>>();
    return [&model, dark_hole, plan](const Vector& command) {
        if (!*plan) plan->emplace(model, dark_hole);
        return (**plan)(model, command);
    };
}

/// A hook for `LoopOptions::model_field` (`Efc::correct_through`): `model`'s field at `dark_hole`'s pixels for each
/// command, in the rows of its Jacobian. `model` must outlive the hook.
template <Coronagraph C>
std::function<ComplexVector(const Vector&)> model_field(const OpticalModel<C>& model, const Region& dark_hole) {
    detail::require(dark_hole.grid() == model.focal_grid(), "model_field dark_hole", "a region on the model's focal grid");
    return [&model, pixels = dark_hole.indices()](const Vector& command) {
        const Field f = model.detector_field(command);
        ComplexVector out(static_cast<Eigen::Index>(pixels.size()));
        for (std::size_t p = 0; p < pixels.size(); ++p) out(static_cast<Eigen::Index>(p)) = f(pixels[p]);
        return out;
    };
}

/// A Jacobian over the model region of `registration`, resampled at its detector's dark-hole pixels: rows
/// follow `registration.dark_hole().indices()`.
inline Jacobian registered(const Registration& registration, Jacobian on_model) {
    detail::require(on_model.pixels == registration.model_region().indices(), "registered jacobian",
                    "a Jacobian over the registration's model region");
    on_model.matrix = registration.resample_rows(on_model.matrix);
    on_model.pixels = registration.dark_hole().indices();
    return on_model;
}

/// The Jacobian of `model` at the detector pixels of `registration`'s dark hole, around `command`.
template <Coronagraph C>
Jacobian jacobian(const OpticalModel<C>& model, const Registration& registration, const Vector& command, const JacobianProgress& progress = {}) {
    return registered(registration, jacobian(model, registration.model_region(), command, progress));
}

/// `relinearization` for a model registered on a detector: each Jacobian is resampled at its dark-hole pixels.
template <Coronagraph C>
std::function<Jacobian(const Vector&)> relinearization(const OpticalModel<C>& model, const Registration& registration) {
    auto on_model = relinearization(model, registration.model_region());
    return [on_model, registration](const Vector& command) { return registered(registration, on_model(command)); };
}

/// `model_field` for a model registered on a detector: the field resampled at the detector's dark-hole pixels, in
/// the rows of the registered Jacobian. `model` must outlive the hook.
template <Coronagraph C>
std::function<ComplexVector(const Vector&)> model_field(const OpticalModel<C>& model, const Registration& registration) {
    detail::require(registration.model_region().grid() == model.focal_grid(), "model_field registration",
                    "a registration of the model's focal grid");
    return [&model, registration](const Vector& command) { return registration.resample(model.detector_field(command)); };
}

}  // namespace darkhole
