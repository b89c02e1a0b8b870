#pragma once
// Matrix Fourier transform (Soummer et al. 2007, Opt. Express 15, 15935): a Fourier transform between any
// pupil sampling and any focal sampling as two matrix products.

#include <Eigen/Dense>
#include <algorithm>

#include "darkhole/core/grid.hpp"

namespace darkhole {

/// Fourier transform between a pupil-plane sampling (units of D) and a focal-plane sampling (units of λ/D).
/// Scaled by √(dx·du) per axis so that energy is conserved (Parseval) when the focal grid spans the whole
/// field 1/dx; kernels are built once, each transform is two matrix products.
class Mft {
public:
    /// The transform from samples on (`pupil_x`, `pupil_y`) to samples on (`focal_x`, `focal_y`).
    Mft(const Axis& pupil_x, const Axis& pupil_y, const Axis& focal_x, const Axis& focal_y)
        : pupil_x_(pupil_x), pupil_y_(pupil_y), focal_x_(focal_x), focal_y_(focal_y),
          kernel_x_(kernel(pupil_x, focal_x)), kernel_y_(kernel(pupil_y, focal_y)) {}
    /// The transform from a pupil grid to a focal grid.
    Mft(const PupilGrid& pupil, const FocalGrid& focal)
        : Mft(pupil.axis(), pupil.axis(), focal.x_axis(), focal.y_axis()) {}

    /// Pupil field (rows = pupil y, cols = pupil x) to focal field (rows = focal y, cols = focal x).
    [[nodiscard]] Field forward(const Field& pupil) const {
        detail::require_shape(pupil, pupil_y_.size, pupil_x_.size, "Mft::forward pupil field");
        return (kernel_y_ * pupil.matrix() * kernel_x_.transpose()).array();
    }
    /// Focal field back to the pupil sampling (the adjoint of `forward`).
    [[nodiscard]] Field inverse(const Field& focal) const {
        detail::require_shape(focal, focal_y_.size, focal_x_.size, "Mft::inverse focal field");
        return (kernel_y_.adjoint() * focal.matrix() * kernel_x_.conjugate()).array();
    }

    /// Focal-x × pupil-x kernel; `forward` is kernel_y · E · kernel_xᵀ.
    [[nodiscard]] const Eigen::MatrixXcd& kernel_x() const { return kernel_x_; }
    /// Focal-y × pupil-y kernel.
    [[nodiscard]] const Eigen::MatrixXcd& kernel_y() const { return kernel_y_; }

    /// One kernel: entry (u, x) = √(dx·du)·exp(−2πi·x·u).
    static Eigen::MatrixXcd kernel(const Axis& pupil, const Axis& focal) {
        detail::require(pupil.size >= 1 && focal.size >= 1, "Mft axes", "at least one sample each");
        detail::require(pupil.step > 0 && focal.step > 0, "Mft axis steps", "positive sample steps");
        const Eigen::ArrayXd x = pupil.coordinates();
        const Eigen::ArrayXd u = focal.coordinates();
        const double scale = std::sqrt(pupil.step * focal.step);
        Eigen::MatrixXcd k(focal.size, pupil.size);
        for (Eigen::Index j = 0; j < pupil.size; ++j)
            for (Eigen::Index i = 0; i < focal.size; ++i) k(i, j) = std::polar(scale, -2.0 * pi * x(j) * u(i));
        return k;
    }

private:
    Axis pupil_x_, pupil_y_, focal_x_, focal_y_;
    Eigen::MatrixXcd kernel_x_;
    Eigen::MatrixXcd kernel_y_;
};

namespace detail {

/// Singular values of a mask-grid MFT kernel below this fraction of the largest are dropped from its low-rank
/// form (and pivots of the Jacobian plan's mask matrix likewise): measured against the full kernels on the SPHERE
/// case, propagations and Jacobians then differ by a few 1e-15 of their norm.
inline constexpr double babinet_rank_tolerance = 1e-13;

/// How many leading values of a non-increasing list exceed `tolerance` times the first.
inline Eigen::Index leading_count(const Eigen::VectorXd& values, double tolerance) {
    Eigen::Index r = 0;
    while (r < values.size() && values(r) > tolerance * values(0)) ++r;
    return std::max<Eigen::Index>(r, 1);
}

/// One MFT kernel B (mask samples × pupil samples) as A·Vᴴ with A = U·S: only its leading singular vectors. A
/// pupil field seen through a mask a few λ/D across has few degrees of freedom along each axis (20 of 71 for
/// SPHERE's 4.3 λ/D mask).
struct LowRankKernel {
    Eigen::MatrixXcd a;  ///< mask samples × rank
    Eigen::MatrixXcd v;  ///< pupil samples × rank
    explicit LowRankKernel(const Eigen::MatrixXcd& b) {
        Eigen::JacobiSVD<Eigen::MatrixXcd> svd(b, Eigen::ComputeThinU | Eigen::ComputeThinV);
        const Eigen::Index r = leading_count(svd.singularValues(), babinet_rank_tolerance);
        a = svd.matrixU().leftCols(r) * svd.singularValues().head(r).asDiagonal();
        v = svd.matrixV().leftCols(r);
    }
};

}  // namespace detail

}  // namespace darkhole
