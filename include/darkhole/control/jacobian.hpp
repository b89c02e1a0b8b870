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
#include "darkhole/optics/registration.hpp"

namespace darkhole {

/// A Jacobian with the bookkeeping to use it: rows follow `Region::indices()` of the dark hole, columns the
/// active actuators (`actuators`, command indices: DM 0's, then DM 1's, ...), entries in normalised field per
/// metre of surface.
struct Jacobian {
    Eigen::MatrixXcd matrix;
    std::vector<int> actuators;
    /// The length of a command (every actuator of every DM).
    int actuator_count = 0;
    std::vector<Eigen::Index> pixels;
    /// The DM command it was linearised around.
    Vector command;
    /// The first column of each DM's columns, in DM order (one DM: {0}).
    std::vector<Eigen::Index> dm_columns = {0};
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

namespace detail {

/// Pivoted Cholesky factor of a Hermitian positive semi-definite matrix, a ≈ F·Fᴴ, stopped once the largest
/// diagonal entry left is below `tolerance` times the first pivot. The entries left bound the error (their sum
/// is the trace of the remainder), and for a spectrum that falls as fast as the Babinet term's the rank is
/// close to that of an eigen-decomposition, at a small fraction of its cost.
inline Eigen::MatrixXcd pivoted_cholesky(const Eigen::MatrixXcd& a, double tolerance) {
    const Eigen::Index n = a.rows();
    Eigen::VectorXd left = a.diagonal().real();
    const double first = left.maxCoeff();
    Eigen::MatrixXcd f(n, n);
    Eigen::Index rank = 0;
    while (rank < n) {
        Eigen::Index pivot = 0;
        const double d = left.maxCoeff(&pivot);
        if (!(d > tolerance * first)) break;
        f.col(rank) = (a.col(pivot) - f.leftCols(rank) * f.row(pivot).head(rank).adjoint()) / std::sqrt(d);
        left -= f.col(rank).cwiseAbs2();
        left(pivot) = 0;
        ++rank;
    }
    return f.leftCols(std::max<Eigen::Index>(rank, 1));
}

inline bool same_map(const Image& a, const Image& b) {
    return a.rows() == b.rows() && a.cols() == b.cols() && (a == b).all();
}

}  // namespace detail

/// The part of a Jacobian that depends only on the coronagraph and the dark hole, not on the DM state or the
/// aberrations: build it once and re-linearise with it as often as the loop needs.
///
/// For the Lyot coronagraph ∂E/∂a_k = i·(4π/λ)·(D[L·X_k] − D[L·B⁻¹[M·B[X_k]]]), X_k = W·h_k the entrance field
/// W times actuator k's influence h_k. The direct term is a transform of the influence patch alone. The Babinet
/// term is a fixed linear map of X_k, and the plan stores it in low-rank form. Each MFT kernel to the mask grid
/// is B = A·Vᴴ (rank r ≈ 20 for SPHERE's 4.3 λ/D mask), so B[X] = A_y·Y·A_xᵀ with the r × r coefficients
/// Y = V_yᴴ·X·conj(V_x). The mask acts on Y as a Hermitian r² × r² matrix N, factored as N ≈ F·Fᴴ by pivoted
/// Cholesky (R ≈ 130 columns), so the Babinet term of column k is P·(Fᴴ·vec Y_k), with P (dark-hole pixels × R)
/// the dark-hole images of F's columns. Per actuator that is R multiply-adds per dark-hole pixel, in matrix
/// products over batches of actuators, where a propagation costs about n²·(2m + detector size).
/// Other coronagraph policies use their own exact forms (the perfect one is a projection, none is the direct
/// term), and any further policy (the phase masks, a user's own) takes the general path, one propagation per
/// actuator over threads (`jacobian_by_propagation`). Immutable after construction: share it freely.
template <Coronagraph C>
class JacobianPlan {
    static constexpr bool lyot = std::is_same_v<C, LyotCoronagraph>;
    static constexpr bool perfect = std::is_same_v<C, PerfectCoronagraph>;
    static constexpr bool none = std::is_same_v<C, NoCoronagraph>;

public:
    /// Precomputes what `model`'s coronagraph and `dark_hole` fix.
    JacobianPlan(const OpticalModel<C>& model, const Region& dark_hole) : coronagraph_(model.coronagraph()), dark_hole_(dark_hole) {
        detail::require(dark_hole.grid() == model.focal_grid(), "dark_hole", "a region on the model's detector grid");
        detail::require(!dark_hole.empty(), "dark_hole", "a region with at least one pixel");
        if constexpr (lyot || perfect || none) {
            box_ = detail::bounding_box(dark_hole);
            dy_ = coronagraph_.detector_mft().kernel_y().middleRows(box_.row0, box_.rows);
            dx_ = coronagraph_.detector_mft().kernel_x().middleRows(box_.col0, box_.cols);
            const Eigen::Index grid_rows = dark_hole.grid().rows();
            for (Eigen::Index p : dark_hole.indices()) box_pixels_.push_back((p % grid_rows - box_.row0) + box_.rows * (p / grid_rows - box_.col0));
        }
        if constexpr (perfect) {
            const Image& ref = coronagraph_.reference_amplitude();
            reference_image_ = to_dark_hole(dy_ * (ref * coronagraph_.lyot_stop()).template cast<Complex>().matrix() * dx_.transpose());
        }
        if constexpr (lyot) build_babinet();
    }

    /// The dark hole the plan is for.
    [[nodiscard]] const Region& dark_hole() const { return dark_hole_; }
    /// Lyot coronagraph: the number R of Babinet modes kept (0 for other policies).
    [[nodiscard]] Eigen::Index babinet_modes() const { return modes_to_dark_hole_.cols(); }
    /// Lyot coronagraph: the ranks kept of the mask-grid MFT kernels along y and x (0 for other policies).
    [[nodiscard]] std::pair<Eigen::Index, Eigen::Index> mask_kernel_ranks() const { return {vy_h_.rows(), vx_c_.cols()}; }

    /// The Jacobian of `model` (with this plan's coronagraph; any aberrations) around `command`. `progress`, if
    /// given, hears of each finished batch of columns.
    [[nodiscard]] Jacobian operator()(const OpticalModel<C>& model, const Vector& command, const JacobianProgress& progress = {}) const {
        require_model(model);
        detail::require_jacobian_inputs(model, dark_hole_, command);
        if constexpr (!(lyot || perfect || none)) {
            return jacobian_by_propagation(model, dark_hole_, command, progress);
        } else {
            Jacobian j = detail::empty_jacobian(model, dark_hole_, command);
            const detail::ColumnFields<C> column_field(model, j, command);
            const Complex factor = Complex(0.0, 4.0 * pi / model.wavelength_m()) * model.field_scale();
            const auto actuators = static_cast<Eigen::Index>(j.actuators.size());
            const Eigen::Index coefficients = lyot ? vy_h_.rows() * vx_c_.cols() : 0;
            // Batches of columns, in parallel: the direct term and (Lyot) the coefficients Y_k of each patch, then
            // the Babinet term of the batch in two matrix products. Each thread reuses its buffers from batch to
            // batch: on a virtual machine, first touching fresh memory costs more than the products.
            constexpr Eigen::Index batch = 128;
            const Eigen::Index batches = (actuators + batch - 1) / batch;
            std::atomic<Eigen::Index> done{0};
#pragma omp parallel
            {
                Eigen::MatrixXcd x, stopped, half, box(box_.rows, box_.cols), y_batch(coefficients, batch), modes;
#pragma omp for schedule(dynamic)
                for (Eigen::Index batch_index = 0; batch_index < batches; ++batch_index) {
                    const Eigen::Index first = batch_index * batch, count = std::min(batch, actuators - first);
                    for (Eigen::Index b = 0; b < count; ++b) {
                        const FieldPatch patch = column_field(first + b);
                        const Eigen::Index rows = patch.values.rows(), cols = patch.values.cols();
                        x = patch.values.matrix();
                        stopped = (x.array() * coronagraph_.lyot_stop().block(patch.row0, patch.col0, rows, cols)).matrix();
                        half.noalias() = stopped * dx_.middleCols(patch.col0, cols).transpose();
                        box.noalias() = dy_.middleCols(patch.row0, rows) * half;
                        auto column = j.matrix.col(first + b);
                        gather_dark_hole(box, column);
                        if constexpr (perfect) {
                            const Complex projection =
                                (x.array() * coronagraph_.reference_amplitude().block(patch.row0, patch.col0, rows, cols)).sum() /
                                coronagraph_.reference_norm2();
                            column -= projection * reference_image_;
                        }
                        if constexpr (lyot) {
                            Eigen::Map<Eigen::MatrixXcd> y(y_batch.col(b).data(), vy_h_.rows(), vx_c_.cols());
                            y.noalias() = vy_h_.middleCols(patch.row0, rows) * (x * vx_c_.middleRows(patch.col0, cols));
                        }
                    }
                    auto columns = j.matrix.middleCols(first, count);
                    if constexpr (lyot) {
                        modes.noalias() = mode_coefficients_ * y_batch.leftCols(count);
                        columns.noalias() -= modes_to_dark_hole_ * modes;
                    }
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
    void require_model(const OpticalModel<C>& model) const {
        const C& c = model.coronagraph();
        bool same = c.pupil_grid() == coronagraph_.pupil_grid() && c.focal_grid() == coronagraph_.focal_grid() &&
                    detail::same_map(c.lyot_stop(), coronagraph_.lyot_stop());
        if constexpr (lyot) same = same && detail::same_map(c.fpm_area(), coronagraph_.fpm_area()) &&
                                   c.fpm().pixels_per_lambda_d() == coronagraph_.fpm().pixels_per_lambda_d();
        if constexpr (perfect) same = same && detail::same_map(c.reference_amplitude(), coronagraph_.reference_amplitude());
        detail::require(same, "JacobianPlan model", "a model with the coronagraph the plan was built for");
    }

    /// Writes the dark-hole pixels of a box-sized image into `out`, in `Region::indices()` order.
    template <class Out>
    void gather_dark_hole(const Eigen::MatrixXcd& box, Out&& out) const {
        for (std::size_t p = 0; p < box_pixels_.size(); ++p) out(static_cast<Eigen::Index>(p)) = box(box_pixels_[p]);
    }
    [[nodiscard]] Eigen::VectorXcd to_dark_hole(const Eigen::MatrixXcd& box) const {
        Eigen::VectorXcd v(static_cast<Eigen::Index>(box_pixels_.size()));
        gather_dark_hole(box, v);
        return v;
    }

    void build_babinet() {
        const detail::LowRankKernel &ky = coronagraph_.fpm_kernel_y(), &kx = coronagraph_.fpm_kernel_x();
        const Eigen::Index ry = ky.a.cols(), rx = kx.a.cols(), n = coronagraph_.pupil_grid().size();
        vy_h_ = ky.v.adjoint();
        vx_c_ = kx.v.conjugate();

        // N maps the coefficients Y of B[X] = A_y·Y·A_xᵀ to those of the field back in the Lyot plane,
        // B⁻¹[M·B[X]] = V_y·Ẑ·V_xᵀ with Ẑ = A_yᴴ·(M·A_y·Y·A_xᵀ)·conj(A_x); N = (A ⊗ A)ᴴ·diag(M)·(A ⊗ A) is Hermitian.
        const Eigen::MatrixXcd mask = coronagraph_.fpm_area().template cast<Complex>().matrix();
        const Eigen::MatrixXcd ax_conj = kx.a.conjugate();
        Eigen::MatrixXcd n_map(ry * rx, ry * rx);
#pragma omp parallel for
        for (Eigen::Index col = 0; col < ry * rx; ++col) {
            const Eigen::Index a = col % ry, b = col / ry;
            const Eigen::MatrixXcd z = (mask.array() * (ky.a.col(a) * kx.a.col(b).transpose()).array()).matrix();
            const Eigen::MatrixXcd z_hat = ky.a.adjoint() * z * ax_conj;
            n_map.col(col) = Eigen::Map<const Eigen::VectorXcd>(z_hat.data(), ry * rx);
        }
        const Eigen::MatrixXcd factor = detail::pivoted_cholesky(n_map, detail::babinet_rank_tolerance);
        const Eigen::Index modes = factor.cols();
        mode_coefficients_ = factor.adjoint();

        // The dark-hole image of mode j, D[L·V_y·G_j·V_xᵀ] with G_j = F(:, j) as an r_y × r_x matrix, Lyot
        // row by row: row y of the Lyot field is (V_y(y, :)·G_j)·V_xᵀ, and with K_y = V_xᵀ·diag(L(y, :))·D_xᵀ its
        // stopped transform along x is (V_y(y, :)·G_j)·K_y. The transform along y is then one product with D_y.
        Eigen::MatrixXcd g_by_row(ry, rx * modes);  // column d + r_x·j = G_j(:, d)
        for (Eigen::Index jm = 0; jm < modes; ++jm)
            g_by_row.middleCols(jm * rx, rx) = Eigen::Map<const Eigen::MatrixXcd>(factor.col(jm).data(), ry, rx);
        const Image& stop = coronagraph_.lyot_stop();
        std::vector<Eigen::Index> open_rows;
        for (Eigen::Index y = 0; y < n; ++y)
            if ((stop.row(y) != 0).any()) open_rows.push_back(y);
        const auto open = static_cast<Eigen::Index>(open_rows.size());
        std::vector<Eigen::MatrixXcd> k_t(open_rows.size());  // K_yᵀ, bc × r_x, for the rows the stop opens
        Eigen::MatrixXcd dy_open(box_.rows, open);
#pragma omp parallel for
        for (Eigen::Index i = 0; i < open; ++i) {
            const Eigen::Index y = open_rows[static_cast<std::size_t>(i)];
            const Eigen::MatrixXcd stopped_v = stop.row(y).transpose().template cast<Complex>().matrix().asDiagonal() * kx.v;
            k_t[static_cast<std::size_t>(i)].noalias() = dx_ * stopped_v;
            dy_open.col(i) = dy_.col(y);
        }
        // A few modes at a time keep the Lyot-plane buffers in the caches (measured fastest from 2 to 8).
        modes_to_dark_hole_.resize(static_cast<Eigen::Index>(box_pixels_.size()), modes);
        constexpr Eigen::Index chunk = 8;
        const Eigen::Index bc = box_.cols;
#pragma omp parallel
        {
            Eigen::MatrixXcd stopped_rows(open, bc * chunk), images(box_.rows, bc * chunk);  // row y, column q + bc·j
            Eigen::RowVectorXcd row(rx * chunk);
#pragma omp for schedule(dynamic)
            for (Eigen::Index first = 0; first < modes; first += chunk) {
                const Eigen::Index count = std::min(chunk, modes - first);
                for (Eigen::Index i = 0; i < open; ++i) {
                    // column d + r_x·j: (V_y(y, :)·G_j)(d)
                    row.leftCols(rx * count).noalias() = ky.v.row(open_rows[static_cast<std::size_t>(i)]) * g_by_row.middleCols(first * rx, rx * count);
                    const Eigen::MatrixXcd hy = k_t[static_cast<std::size_t>(i)] * Eigen::Map<const Eigen::MatrixXcd>(row.data(), rx, count);
                    stopped_rows.row(i).head(bc * count) = Eigen::Map<const Eigen::RowVectorXcd>(hy.data(), bc * count);
                }
                images.leftCols(bc * count).noalias() = dy_open * stopped_rows.leftCols(bc * count);
                for (Eigen::Index jm = 0; jm < count; ++jm)
                    gather_dark_hole(images.middleCols(jm * bc, bc), modes_to_dark_hole_.col(first + jm));
            }
        }
    }

    C coronagraph_;
    Region dark_hole_;
    detail::Box box_{};
    Eigen::MatrixXcd dy_, dx_;
    std::vector<Eigen::Index> box_pixels_;
    Eigen::VectorXcd reference_image_;
    Eigen::MatrixXcd vy_h_, vx_c_, mode_coefficients_, modes_to_dark_hole_;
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
