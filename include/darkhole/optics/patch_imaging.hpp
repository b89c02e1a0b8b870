#pragma once
// The detector field over a region of pupil-plane fields that vanish outside a small box (a patch), and its
// adjoint: what a Jacobian column (one actuator's influence times the entrance field) and a calibration's probe
// exposure (the probe's change of the entrance field) carry through the coronagraph, at a fraction of a whole
// propagation's cost.

#include <Eigen/Dense>
#include <type_traits>
#include <utility>
#include <vector>

#include "darkhole/core/parallel.hpp"
#include "darkhole/masks/dark_hole.hpp"
#include "darkhole/optics/coronagraph.hpp"
#include "darkhole/optics/optical_model.hpp"

namespace darkhole {

namespace detail {

/// Rows [row0, row0 + rows) and columns [col0, col0 + cols) of a rectangle of a grid.
struct Box {
    Eigen::Index row0, rows, col0, cols;
};

/// The smallest box holding a region.
inline Box bounding_box(const Region& region) {
    Eigen::Index r_min = region.map().rows(), r_max = -1, c_min = region.map().cols(), c_max = -1;
    for (Eigen::Index c = 0; c < region.map().cols(); ++c)
        for (Eigen::Index r = 0; r < region.map().rows(); ++r)
            if (region.map()(r, c)) r_min = std::min(r_min, r), r_max = std::max(r_max, r), c_min = std::min(c_min, c), c_max = std::max(c_max, c);
    require(r_max >= 0, "dark_hole", "a region with at least one pixel");
    return {r_min, r_max - r_min + 1, c_min, c_max - c_min + 1};
}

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

/// The coronagraph policies whose patches `PatchImaging` carries in closed form: the Lyot coronagraph (so the
/// APLC), the perfect one and none. Other policies (the phase masks, a user's own) propagate the whole grid.
template <class C>
inline constexpr bool patch_imaging_policy =
    std::is_same_v<C, LyotCoronagraph> || std::is_same_v<C, PerfectCoronagraph> || std::is_same_v<C, NoCoronagraph>;

/// The detector field over `region` of a pupil-plane field X that vanishes outside a patch, and its adjoint, for
/// the coronagraph it was built for.
///
/// For the Lyot coronagraph the field is D[L·X] − D[L·B⁻¹[M·B[X]]]. The direct term is a transform of the patch
/// alone. The Babinet term is a fixed linear map of X, stored in low-rank form. Each MFT kernel to the mask grid
/// is B = A·Vᴴ (rank r ≈ 20 for SPHERE's 4.3 λ/D mask), so B[X] = A_y·Y·A_xᵀ with the r × r coefficients
/// Y = V_yᴴ·X·conj(V_x). The mask acts on Y as a Hermitian r² × r² matrix N, factored as N ≈ F·Fᴴ by pivoted
/// Cholesky (R ≈ 130 columns), so the Babinet term is P·(Fᴴ·vec Y), with P (region pixels × R) the region's
/// images of F's columns: R multiply-adds per region pixel, in matrix products over batches of patches, where a
/// propagation costs about n²·(2m + detector size). The perfect coronagraph's is the direct term less the
/// projection on its reference; no coronagraph's the direct term alone. Immutable after construction.
template <Coronagraph C>
    requires patch_imaging_policy<C>
class PatchImaging {
    static constexpr bool lyot = std::is_same_v<C, LyotCoronagraph>;
    static constexpr bool perfect = std::is_same_v<C, PerfectCoronagraph>;

public:
    /// Per-thread work space of `direct` and `direct_adjoint` (reused from patch to patch: on a virtual machine,
    /// first touching fresh memory costs more than the products).
    struct Buffers {
        /// Work space of a patch's field.
        Eigen::MatrixXcd x;
        /// Work space of the field through the stop.
        Eigen::MatrixXcd stopped;
        /// Work space of the half-transform.
        Eigen::MatrixXcd half;
        /// Work space of the box of detector pixels.
        Eigen::MatrixXcd box;
    };

    /// Precomputes what `coronagraph` and `region` fix.
    PatchImaging(const C& coronagraph, const Region& region) : coronagraph_(coronagraph), region_(region) {
        detail::require(region.grid() == coronagraph.focal_grid(), "PatchImaging region", "a region on the coronagraph's detector grid");
        detail::require(!region.empty(), "PatchImaging region", "a region with at least one pixel");
        box_ = detail::bounding_box(region);
        dy_ = coronagraph_.detector_mft().kernel_y().middleRows(box_.row0, box_.rows);
        dx_ = coronagraph_.detector_mft().kernel_x().middleRows(box_.col0, box_.cols);
        const Eigen::Index grid_rows = region.grid().rows();
        for (Eigen::Index p : region.indices()) box_pixels_.push_back((p % grid_rows - box_.row0) + box_.rows * (p / grid_rows - box_.col0));
        if constexpr (perfect) {
            const Image& ref = coronagraph_.reference_amplitude();
            reference_image_ = to_region(dy_ * (ref * coronagraph_.lyot_stop()).template cast<Complex>().matrix() * dx_.transpose());
        }
        if constexpr (lyot) build_babinet();
    }

    /// The coronagraph the patches are imaged through.
    [[nodiscard]] const C& coronagraph() const { return coronagraph_; }
    /// The detector region the patches are imaged on.
    [[nodiscard]] const Region& region() const { return region_; }
    /// The region's pixels (the length of a field over it).
    [[nodiscard]] Eigen::Index pixels() const { return static_cast<Eigen::Index>(box_pixels_.size()); }
    /// Lyot coronagraph: the number R of Babinet modes kept (0 for other policies).
    [[nodiscard]] Eigen::Index babinet_modes() const { return modes_to_region_.cols(); }
    /// Lyot coronagraph: the ranks kept of the mask-grid MFT kernels along y and x (0 for other policies).
    [[nodiscard]] std::pair<Eigen::Index, Eigen::Index> mask_kernel_ranks() const { return {vy_h_.rows(), vx_c_.cols()}; }
    /// The number R of Babinet modes and the rank r_y of the mask kernel along y that a `PatchImaging` of
    /// `coronagraph` keeps (0 and 0 for other policies), without building one: what judges its cost.
    [[nodiscard]] static std::pair<Eigen::Index, Eigen::Index> babinet_size(const C& coronagraph) {
        if constexpr (lyot)
            return {babinet_factor(coronagraph).cols(), coronagraph.fpm_kernel_y().v.cols()};
        else
            return {0, 0};
    }
    /// Lyot coronagraph: the length r_y·r_x of a patch's coefficients Y (0 for other policies).
    [[nodiscard]] Eigen::Index coefficient_count() const { return vy_h_.rows() * vx_c_.cols(); }

    /// Writes into `out` (one value per region pixel) the field of `patch` without its Babinet term: the direct
    /// term D[L·X], less (perfect coronagraph) the projection on the reference.
    template <class Out>
    void direct(const FieldPatch& patch, Out&& out, Buffers& b) const {
        const Eigen::Index rows = patch.values.rows(), cols = patch.values.cols();
        b.x = patch.values.matrix();
        b.stopped = (b.x.array() * coronagraph_.lyot_stop().block(patch.row0, patch.col0, rows, cols)).matrix();
        b.half.noalias() = b.stopped * dx_.middleCols(patch.col0, cols).transpose();
        b.box.noalias() = dy_.middleCols(patch.row0, rows) * b.half;
        for (std::size_t p = 0; p < box_pixels_.size(); ++p) out(static_cast<Eigen::Index>(p)) = b.box(box_pixels_[p]);
        if constexpr (perfect) {
            const Complex projection =
                (patch.values * coronagraph_.reference_amplitude().block(patch.row0, patch.col0, rows, cols)).sum() / coronagraph_.reference_norm2();
            out -= projection * reference_image_;
        }
    }

    /// The adjoint of `direct` for patches at `row0, col0` of `rows × cols`: region values `g` back to the patch.
    [[nodiscard]] Field direct_adjoint(const ComplexVector& g, int row0, int col0, Eigen::Index rows, Eigen::Index cols, Buffers& b) const {
        detail::require_count(g.size(), pixels(), "PatchImaging::direct_adjoint g", "values (one per region pixel)");
        b.box = Eigen::MatrixXcd::Zero(box_.rows, box_.cols);
        for (std::size_t p = 0; p < box_pixels_.size(); ++p) b.box(box_pixels_[p]) = g(static_cast<Eigen::Index>(p));
        b.half.noalias() = b.box * dx_.middleCols(col0, cols).conjugate();
        b.x.noalias() = dy_.middleCols(row0, rows).adjoint() * b.half;
        Field out = b.x.array() * coronagraph_.lyot_stop().block(row0, col0, rows, cols);
        if constexpr (perfect)
            out -= (reference_image_.dot(g) / coronagraph_.reference_norm2()) *
                   coronagraph_.reference_amplitude().block(row0, col0, rows, cols).template cast<Complex>();
        return out;
    }

    /// Lyot coronagraph: a patch's coefficients Y = V_yᴴ·X·conj(V_x) (column-major, `coefficient_count()`) into `y`.
    template <class Out>
    void babinet_coefficients(const FieldPatch& patch, Out&& y) const {
        static_assert(lyot, "only the Lyot coronagraph has a Babinet term");
        Eigen::Map<Eigen::MatrixXcd> m(y.data(), vy_h_.rows(), vx_c_.cols());
        m.noalias() = vy_h_.middleCols(patch.row0, patch.values.rows()) * (patch.values.matrix() * vx_c_.middleRows(patch.col0, patch.values.cols()));
    }

    /// Lyot coronagraph: subtracts from `fields` (region pixels × patches) the Babinet terms of the patches whose
    /// coefficients are the columns of `y`.
    /// Called from one thread, it shares the product among threads by blocks of the region's pixels (Eigen's own
    /// threading of this shape measured 7× slower than one thread on the 2-core machine).
    template <class Fields>
    void subtract_babinet(const Eigen::MatrixXcd& y, Fields&& fields) const {
        static_assert(lyot, "only the Lyot coronagraph has a Babinet term");
        if (in_parallel()) {  // one thread's products (the Jacobian's batches)
            const Eigen::MatrixXcd modes = mode_coefficients_ * y;
            fields.noalias() -= modes_to_region_ * modes;
            return;
        }
        // lazyProduct: never Eigen's threaded product, whose blocking depends on the thread count (the same sums on
        // any number of threads)
        const Eigen::MatrixXcd modes = mode_coefficients_.lazyProduct(y);
        const Eigen::Index rows = modes_to_region_.rows(), chunk = (rows + row_blocks - 1) / row_blocks;
#pragma omp parallel for schedule(static)
        for (Eigen::Index b = 0; b < row_blocks; ++b) {
            const Eigen::Index r0 = std::min(rows, b * chunk), count = std::min(chunk, rows - r0);
            if (count > 0) fields.middleRows(r0, count).noalias() -= modes_to_region_.middleRows(r0, count) * modes;
        }
    }

    /// Lyot coronagraph: the adjoint of `subtract_babinet` and `babinet_coefficients` together: the columns of `g`
    /// (region pixels × patches) to the coefficients' adjoints (r_y·r_x × patches), with the minus sign. Shared
    /// among threads as `subtract_babinet` is; the blocks' sums are added in block order, the same on any number
    /// of threads.
    [[nodiscard]] Eigen::MatrixXcd babinet_adjoint(const Eigen::MatrixXcd& g) const {
        static_assert(lyot, "only the Lyot coronagraph has a Babinet term");
        const Eigen::Index rows = modes_to_region_.rows(), chunk = (rows + row_blocks - 1) / row_blocks;
        std::vector<Eigen::MatrixXcd> partial(static_cast<std::size_t>(row_blocks));
#pragma omp parallel for schedule(static)
        for (Eigen::Index b = 0; b < row_blocks; ++b) {
            const Eigen::Index r0 = std::min(rows, b * chunk), count = std::min(chunk, rows - r0);
            partial[static_cast<std::size_t>(b)].noalias() = modes_to_region_.middleRows(r0, count).adjoint() * g.middleRows(r0, count);
        }
        Eigen::MatrixXcd modes = partial.front();
        for (std::size_t b = 1; b < partial.size(); ++b) modes += partial[b];
        return -(mode_coefficients_.adjoint().lazyProduct(modes));
    }

    /// Lyot coronagraph: the adjoint of `babinet_coefficients`, coefficients' adjoints `y` (one column) back to a
    /// patch at `row0, col0` of `rows × cols`, added to `out`.
    template <class Y>
    void add_coefficients_adjoint(const Y& y, int row0, int col0, Eigen::Index rows, Eigen::Index cols, Field& out) const {
        static_assert(lyot, "only the Lyot coronagraph has a Babinet term");
        const Eigen::Map<const Eigen::MatrixXcd> m(y.data(), vy_h_.rows(), vx_c_.cols());
        out.matrix() += vy_h_.middleCols(row0, rows).adjoint() * (m * vx_c_.middleRows(col0, cols).adjoint());
    }

    /// The region's field of `patch`, whole (direct and Babinet terms).
    [[nodiscard]] ComplexVector field(const FieldPatch& patch) const {
        Buffers b;
        ComplexVector out(pixels());
        direct(patch, out, b);
        if constexpr (lyot) {
            Eigen::MatrixXcd y(coefficient_count(), 1);
            babinet_coefficients(patch, y.col(0));
            subtract_babinet(y, out);
        }
        return out;
    }

    /// The adjoint of `field`: region values `g` back to a patch at `row0, col0` of `rows × cols`.
    [[nodiscard]] Field field_adjoint(const ComplexVector& g, int row0, int col0, Eigen::Index rows, Eigen::Index cols) const {
        Buffers b;
        Field out = direct_adjoint(g, row0, col0, rows, cols, b);
        if constexpr (lyot) add_coefficients_adjoint(babinet_adjoint(g).col(0), row0, col0, rows, cols, out);
        return out;
    }

private:
    static constexpr Eigen::Index row_blocks = 16;
    /// Inside a parallel construct, of any number of threads (a caller's batches): products on this thread only.
    static bool in_parallel() {
#ifdef _OPENMP
        return omp_get_level() > 0;
#else
        return false;
#endif
    }

    [[nodiscard]] ComplexVector to_region(const Eigen::MatrixXcd& box) const {
        ComplexVector v(pixels());
        for (std::size_t p = 0; p < box_pixels_.size(); ++p) v(static_cast<Eigen::Index>(p)) = box(box_pixels_[p]);
        return v;
    }

    /// N maps the coefficients Y of B[X] = A_y·Y·A_xᵀ to those of the field back in the Lyot plane,
    /// B⁻¹[M·B[X]] = V_y·Ẑ·V_xᵀ with Ẑ = A_yᴴ·(M·A_y·Y·A_xᵀ)·conj(A_x); N = (A ⊗ A)ᴴ·diag(M)·(A ⊗ A) is Hermitian.
    /// Returns F, N ≈ F·Fᴴ (its columns the Babinet modes).
    static Eigen::MatrixXcd babinet_factor(const C& coronagraph) {
        const detail::LowRankKernel &ky = coronagraph.fpm_kernel_y(), &kx = coronagraph.fpm_kernel_x();
        const Eigen::Index ry = ky.a.cols(), rx = kx.a.cols();
        const Eigen::MatrixXcd mask = coronagraph.fpm_area().template cast<Complex>().matrix();
        const Eigen::MatrixXcd ax_conj = kx.a.conjugate();
        Eigen::MatrixXcd n_map(ry * rx, ry * rx);
#pragma omp parallel for
        for (Eigen::Index col = 0; col < ry * rx; ++col) {
            const Eigen::Index a = col % ry, b = col / ry;
            const Eigen::MatrixXcd z = (mask.array() * (ky.a.col(a) * kx.a.col(b).transpose()).array()).matrix();
            const Eigen::MatrixXcd z_hat = ky.a.adjoint() * z * ax_conj;
            n_map.col(col) = Eigen::Map<const Eigen::VectorXcd>(z_hat.data(), ry * rx);
        }
        return detail::pivoted_cholesky(n_map, detail::babinet_rank_tolerance);
    }

    void build_babinet() {
        const detail::LowRankKernel &ky = coronagraph_.fpm_kernel_y(), &kx = coronagraph_.fpm_kernel_x();
        const Eigen::Index ry = ky.a.cols(), rx = kx.a.cols(), n = coronagraph_.pupil_grid().size();
        vy_h_ = ky.v.adjoint();
        vx_c_ = kx.v.conjugate();
        const Eigen::MatrixXcd factor = babinet_factor(coronagraph_);
        const Eigen::Index modes = factor.cols();
        mode_coefficients_ = factor.adjoint();

        // The region's image of mode j, D[L·V_y·G_j·V_xᵀ] with G_j = F(:, j) as an r_y × r_x matrix, Lyot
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
        modes_to_region_.resize(pixels(), modes);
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
                for (Eigen::Index jm = 0; jm < count; ++jm) {
                    const auto image = images.middleCols(jm * bc, bc);
                    for (std::size_t p = 0; p < box_pixels_.size(); ++p) modes_to_region_(static_cast<Eigen::Index>(p), first + jm) = image(box_pixels_[p]);
                }
            }
        }
    }

    C coronagraph_;
    Region region_;
    detail::Box box_{};
    Eigen::MatrixXcd dy_, dx_;
    std::vector<Eigen::Index> box_pixels_;
    ComplexVector reference_image_;
    Eigen::MatrixXcd vy_h_, vx_c_, mode_coefficients_, modes_to_region_;
};

/// `PatchImaging<C>` for the policies it serves, else `Otherwise` (a type to hold in its place).
template <class C, class Otherwise, bool = patch_imaging_policy<C>>
struct patch_imaging_or {
    /// `Otherwise`.
    using type = Otherwise;
};
template <class C, class Otherwise>
/// `PatchImaging<C>` when `C` is a policy it serves.
struct patch_imaging_or<C, Otherwise, true> {
    /// `PatchImaging<C>`.
    using type = PatchImaging<C>;
};

}  // namespace darkhole
