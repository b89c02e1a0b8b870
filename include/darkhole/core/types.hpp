#pragma once
// Array aliases shared by every room: row index = y (up), column index = x (right).

#include <Eigen/Core>
#include <complex>
#include <string_view>

#include "darkhole/core/error.hpp"

namespace darkhole {

/// A complex number (double precision).
using Complex = std::complex<double>;
/// A complex field sampled on a grid (pupil or focal plane).
using Field = Eigen::ArrayXXcd;
/// A real image or transmission map.
using Image = Eigen::ArrayXXd;
/// A boolean map on a grid (dark-hole region, valid pixels).
using BoolMap = Eigen::Array<bool, Eigen::Dynamic, Eigen::Dynamic>;
/// A real vector (DM command, stacked real and imaginary parts).
using Vector = Eigen::VectorXd;
/// A complex vector (a field restricted to the pixels of a region).
using ComplexVector = Eigen::VectorXcd;

/// π.
inline constexpr double pi = 3.14159265358979323846;

namespace detail {

/// Rejects arrays holding NaN or infinity.
template <class Derived>
void require_finite(const Eigen::ArrayBase<Derived>& values, std::string_view argument) {
    require(values.allFinite(), argument, "finite values (no NaN or infinity)");
}

/// Rejects an array whose shape differs from rows × cols.
template <class Derived>
void require_shape(const Eigen::DenseBase<Derived>& values, Eigen::Index rows, Eigen::Index cols,
                   std::string_view argument) {
    require(values.rows() == rows && values.cols() == cols, argument, "an array matching the grid",
            values.rows(), "x", values.cols(), " instead of ", rows, "x", cols);
}

}  // namespace detail
}  // namespace darkhole
