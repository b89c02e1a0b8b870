#pragma once
// The Jacobian G of an optical model: the change of the normalised detector field in the dark hole per metre
// of surface on each active actuator, around any DM state.

#include <Eigen/Dense>
#include <atomic>
#include <cstdint>
#include <functional>
#include <type_traits>
#include <vector>
#ifdef __linux__
#include <sys/mman.h>
#endif

#include "darkhole/masks/dark_hole.hpp"
#include "darkhole/optics/optical_model.hpp"

namespace darkhole {

/// A Jacobian with the bookkeeping to use it: rows follow `Region::indices()` of the dark hole, columns the
/// DM's active actuators (`actuators`), entries in normalised field per metre of surface.
struct Jacobian {
    Eigen::MatrixXcd matrix;
    std::vector<int> actuators;
    int actuator_count = 0;
    std::vector<Eigen::Index> pixels;
    /// The DM command it was linearised around.
    Vector command;
};

/// Told how many of the Jacobian's columns are done, of how many; called from one thread at a time.
using JacobianProgress = std::function<void(Eigen::Index done, Eigen::Index total)>;

namespace detail {

/// Rows [row0, row0 + rows) and columns [col0, col0 + cols) of the smallest box holding a region.
struct Box {
    Eigen::Index row0, rows, col0, cols;
};
inline Box bounding_box(const Region& region) {
    Eigen::Index r_min = region.map().rows(), r_max = -1, c_min = region.map().cols(), c_max = -1;
    for (Eigen::Index c = 0; c < region.map().cols(); ++c)
        for (Eigen::Index r = 0; r < region.map().rows(); ++r)
            if (region.map()(r, c)) r_min = std::min(r_min, r), r_max = std::max(r_max, r), c_min = std::min(c_min, c), c_max = std::max(c_max, c);
    require(r_max >= 0, "dark_hole", "a region with at least one pixel");
    return {r_min, r_max - r_min + 1, c_min, c_max - c_min + 1};
}

template <Coronagraph C>
void require_jacobian_inputs(const OpticalModel<C>& model, const Region& dark_hole, const Vector& command) {
    require(dark_hole.grid() == model.focal_grid(), "dark_hole", "a region on the model's detector grid");
    require(!dark_hole.empty(), "dark_hole", "a region with at least one pixel");
    require_count<Eigen::Index>(command.size(), model.dm().actuator_count(), "jacobian command", "heights (one per actuator)");
}

/// Asks Linux to back a large buffer with 2 MiB pages where it can: a SPHERE Jacobian is 100 MiB, and touching
/// it first page by page (4 KiB) costs tens of thousands of page faults. A hint only; elsewhere a no-op.
inline void advise_huge_pages([[maybe_unused]] void* data, [[maybe_unused]] std::size_t bytes) {
#ifdef __linux__
    constexpr std::uintptr_t huge = 2u << 20;
    const auto begin = (reinterpret_cast<std::uintptr_t>(data) + huge - 1) & ~(huge - 1);
    const auto end = (reinterpret_cast<std::uintptr_t>(data) + bytes) & ~(huge - 1);
    if (end > begin) ::madvise(reinterpret_cast<void*>(begin), end - begin, MADV_HUGEPAGE);
#endif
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

/// Copies the region's pixels of a box-sized field into column `k`, times `factor`.
inline void store_column(Jacobian& j, Eigen::Index k, const Eigen::MatrixXcd& box_field, const Box& box, Eigen::Index grid_rows,
                         Complex factor) {
    for (std::size_t p = 0; p < j.pixels.size(); ++p) {
        const Eigen::Index r = j.pixels[p] % grid_rows - box.row0, c = j.pixels[p] / grid_rows - box.col0;
        j.matrix(static_cast<Eigen::Index>(p), k) = factor * box_field(r, c);
    }
}

}  // namespace detail

/// Reference Jacobian: one full propagation of the perturbed entrance field per actuator. Any coronagraph;
/// slow, kept to check `jacobian` against.
template <Coronagraph C>
Jacobian jacobian_by_propagation(const OpticalModel<C>& model, const Region& dark_hole, const Vector& command) {
    detail::require_jacobian_inputs(model, dark_hole, command);
    const DeformableMirror& dm = model.dm();
    Jacobian j = detail::empty_jacobian(dm, dark_hole, command);
    const Field w = model.entrance_field(command);
    const Complex factor = Complex(0.0, 4.0 * pi / model.wavelength_m()) * model.field_scale();
    const int n = model.pupil_grid().size();
    for (std::size_t k = 0; k < j.actuators.size(); ++k) {
        const auto& patch = dm.influence(j.actuators[k]);
        Field x = Field::Zero(n, n);
        x.block(patch.row0, patch.col0, patch.values.rows(), patch.values.cols()) =
            w.block(patch.row0, patch.col0, patch.values.rows(), patch.values.cols()) * patch.values;
        const Field e = model.coronagraph().detector_field(x);
        for (std::size_t p = 0; p < j.pixels.size(); ++p)
            j.matrix(static_cast<Eigen::Index>(p), static_cast<Eigen::Index>(k)) = factor * e(j.pixels[p]);
    }
    return j;
}

/// The Jacobian of `model` over `dark_hole` around `command`: ∂E/∂a_k = i·(4π/λ)·C[W·h_k], W the entrance field.
/// It works on each actuator's influence patch only: the Lyot stop's direct term is a cropped transform of the
/// patch, and the Babinet term goes through the small mask grid and a per-row kernel precomputed for the
/// dark hole's box, in batched matrix products. Other coronagraph policies fall back to propagation.
/// `progress`, if given, hears of each finished batch of columns.
template <Coronagraph C>
Jacobian jacobian(const OpticalModel<C>& model, const Region& dark_hole, const Vector& command,
                  const JacobianProgress& progress = {}) {
    constexpr bool lyot = std::is_same_v<C, LyotCoronagraph>;
    constexpr bool perfect = std::is_same_v<C, PerfectCoronagraph>;
    constexpr bool none = std::is_same_v<C, NoCoronagraph>;
    if constexpr (!(lyot || perfect || none)) {
        Jacobian j = jacobian_by_propagation(model, dark_hole, command);
        if (progress) progress(j.matrix.cols(), j.matrix.cols());
        return j;
    } else {
        detail::require_jacobian_inputs(model, dark_hole, command);
        const DeformableMirror& dm = model.dm();
        const auto& coronagraph = model.coronagraph();
        Jacobian j = detail::empty_jacobian(dm, dark_hole, command);
        const detail::Box box = detail::bounding_box(dark_hole);
        const Eigen::Index grid_rows = model.focal_grid().rows();
        const Field w = model.entrance_field(command);
        const Image& stop = coronagraph.lyot_stop();
        const Complex factor = Complex(0.0, 4.0 * pi / model.wavelength_m()) * model.field_scale();
        const Eigen::MatrixXcd dy = coronagraph.detector_mft().kernel_y().middleRows(box.row0, box.rows);
        const Eigen::MatrixXcd dx = coronagraph.detector_mft().kernel_x().middleRows(box.col0, box.cols);
        const Eigen::Index n = model.pupil_grid().size();

        // The detector field of a patch of the Lyot plane: a transform of the patch only.
        const auto direct = [&](const InfluencePatch& patch, const Eigen::MatrixXcd& lyot_patch) -> Eigen::MatrixXcd {
            return dy.middleCols(patch.row0, patch.values.rows()) * lyot_patch *
                   dx.middleCols(patch.col0, patch.values.cols()).transpose();
        };
        const auto patch_field = [&](const InfluencePatch& patch) -> Eigen::MatrixXcd {
            return (w.block(patch.row0, patch.col0, patch.values.rows(), patch.values.cols()) * patch.values).matrix();
        };
        const auto stopped = [&](const InfluencePatch& patch, const Eigen::MatrixXcd& x) -> Eigen::MatrixXcd {
            return (x.array() * stop.block(patch.row0, patch.col0, patch.values.rows(), patch.values.cols())).matrix();
        };

        if constexpr (none) {
            for (std::size_t k = 0; k < j.actuators.size(); ++k) {
                const auto& patch = dm.influence(j.actuators[k]);
                detail::store_column(j, static_cast<Eigen::Index>(k), direct(patch, stopped(patch, patch_field(patch))), box,
                                     grid_rows, factor);
            }
        } else if constexpr (perfect) {
            // C[X] = D[L·X] − (⟨R, X⟩/‖R‖²)·D[L·R]: the projection is a sum over the patch.
            const Image& ref = coronagraph.reference_amplitude();
            const Eigen::MatrixXcd ref_image = dy * (ref * stop).cast<Complex>().matrix() * dx.transpose();
            for (std::size_t k = 0; k < j.actuators.size(); ++k) {
                const auto& patch = dm.influence(j.actuators[k]);
                const Eigen::MatrixXcd x = patch_field(patch);
                const Complex projection =
                    (x.array() * ref.block(patch.row0, patch.col0, patch.values.rows(), patch.values.cols())).sum() /
                    coronagraph.reference_norm2();
                detail::store_column(j, static_cast<Eigen::Index>(k), direct(patch, stopped(patch, x)) - projection * ref_image,
                                     box, grid_rows, factor);
            }
        } else {
            const Eigen::MatrixXcd& by = coronagraph.fpm_mft().kernel_y();
            const Eigen::MatrixXcd& bx = coronagraph.fpm_mft().kernel_x();
            const Eigen::MatrixXcd by_conj = by.conjugate();
            const Image& fpm_area = coronagraph.fpm_area();
            const Eigen::MatrixXcd mask = fpm_area.cast<Complex>().matrix();
            const Eigen::Index m = bx.rows();
            // Row kernels K_y(j, c) = Σ_x conj(Bx(j, x))·L(y, x)·Dx(c, x): D[L·B⁻¹[Z]] = Σ_y Dy(:, y)·(U(y, :)·K_y)
            // with U = Byᴴ·Z, so the Lyot stop is applied without forming any full pupil-plane field. Everything
            // indexed by the Lyot-plane row y is kept transposed (Uᵀ, K_yᵀ, Hᵀ) so that row y is a contiguous column.
            std::vector<Eigen::MatrixXcd> row_kernel_t(static_cast<std::size_t>(n));
            const Eigen::MatrixXcd bx_conj = bx.conjugate();
#pragma omp parallel for
            for (Eigen::Index y = 0; y < n; ++y)
                row_kernel_t[static_cast<std::size_t>(y)] =
                    (bx_conj * (stop.row(y).transpose().cast<Complex>().matrix().asDiagonal() * dx.transpose())).transpose();

            // Batches of actuators turn the per-row products into matrix products; batches run in parallel
            // (each writes its own columns).
            constexpr Eigen::Index batch = 64;
            const auto actuators = static_cast<Eigen::Index>(j.actuators.size());
            const Eigen::Index batches = (actuators + batch - 1) / batch;
            std::atomic<Eigen::Index> done{0};
#pragma omp parallel
            {
            // Buffers are allocated once per thread: fresh large blocks cost a page fault per 4 KiB on first touch,
            // which on a virtual machine costs more than the products themselves.
            std::vector<Eigen::MatrixXcd> x(static_cast<std::size_t>(batch)), u_t(static_cast<std::size_t>(batch), Eigen::MatrixXcd(m, n));
            std::vector<Eigen::MatrixXcd> h_t(static_cast<std::size_t>(batch), Eigen::MatrixXcd(box.cols, n));
            Eigen::MatrixXcd rows_t(m, batch), hy_t(box.cols, batch), z(m, m), column_box(box.rows, box.cols);
#pragma omp for schedule(dynamic)
            for (Eigen::Index batch_index = 0; batch_index < batches; ++batch_index) {
                const Eigen::Index first = batch_index * batch;
                const Eigen::Index count = std::min(batch, actuators - first);
                const auto patch_of = [&](Eigen::Index b) -> const InfluencePatch& {
                    return dm.influence(j.actuators[static_cast<std::size_t>(first + b)]);
                };
                for (Eigen::Index b = 0; b < count; ++b) {
                    const auto& patch = patch_of(b);
                    x[static_cast<std::size_t>(b)] = patch_field(patch);
                    z.noalias() = by.middleCols(patch.row0, patch.values.rows()) * x[static_cast<std::size_t>(b)] *
                                  bx.middleCols(patch.col0, patch.values.cols()).transpose();
                    z.array() *= mask.array();
                    u_t[static_cast<std::size_t>(b)].noalias() = z.transpose() * by_conj;  // (Byᴴ·Z)ᵀ
                }
                const auto rows_b = rows_t.leftCols(count);
                auto hy_b = hy_t.leftCols(count);
                for (Eigen::Index y = 0; y < n; ++y) {
                    for (Eigen::Index b = 0; b < count; ++b) rows_t.col(b) = u_t[static_cast<std::size_t>(b)].col(y);
                    hy_b.noalias() = row_kernel_t[static_cast<std::size_t>(y)] * rows_b;
                    for (Eigen::Index b = 0; b < count; ++b) h_t[static_cast<std::size_t>(b)].col(y) = hy_t.col(b);
                }
                for (Eigen::Index b = 0; b < count; ++b) {
                    const auto& patch = patch_of(b);
                    column_box.noalias() = direct(patch, stopped(patch, x[static_cast<std::size_t>(b)]));
                    column_box.noalias() -= dy * h_t[static_cast<std::size_t>(b)].transpose();
                    detail::store_column(j, first + b, column_box, box, grid_rows, factor);
                }
                done += count;
                if (progress) {
#pragma omp critical(darkhole_jacobian_progress)
                    progress(done.load(), actuators);  // loaded inside: the counts a callback sees never go down
                }
            }
            }
        }
        if (progress && !lyot) progress(j.matrix.cols(), j.matrix.cols());
        return j;
    }
}

}  // namespace darkhole
