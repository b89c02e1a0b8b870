#pragma once
// The check that ties a Jacobian to the non-linear model: its columns against central finite differences.

#include <algorithm>
#include <cmath>
#include <vector>

#include "darkhole/control/jacobian.hpp"

namespace darkhole::test {

/// Central differences (E(a + δ) − E(a − δ)) / 2δ of the model's detector field at a Jacobian's pixels, around its
/// command, δ = 1e-10 m (far inside the linear regime, far above round-off), for some of its columns.
struct FiniteDifferences {
    /// The Jacobian's columns differenced, ascending.
    std::vector<Eigen::Index> columns;
    /// One column per entry of `columns`.
    Eigen::MatrixXcd values;
};

/// How columns differ from finite differences.
struct FiniteDifferenceErrors {
    /// The largest rms |G_k − FD_k| / rms |FD_k| over the columns compared.
    double worst = 0;
    /// The same over the compared columns together.
    double joint = 0;
    /// How many compared columns belong to DMs after the first.
    int on_later_dms = 0;
};

/// `FiniteDifferences` of every `stride`-th column of `g`.
template <Coronagraph C>
FiniteDifferences finite_differences(const OpticalModel<C>& model, const Jacobian& g, std::size_t stride) {
    const double step = 1e-10;
    FiniteDifferences out;
    for (std::size_t k = 0; k < g.actuators.size(); k += stride) out.columns.push_back(static_cast<Eigen::Index>(k));
    out.values.resize(static_cast<Eigen::Index>(g.pixels.size()), static_cast<Eigen::Index>(out.columns.size()));
    for (std::size_t j = 0; j < out.columns.size(); ++j) {
        const int actuator = g.actuators[static_cast<std::size_t>(out.columns[j])];
        Vector plus = g.command, minus = g.command;
        plus(actuator) += step;
        minus(actuator) -= step;
        const Field diff = (model.detector_field(plus) - model.detector_field(minus)) / (2 * step);
        for (std::size_t p = 0; p < g.pixels.size(); ++p) out.values(static_cast<Eigen::Index>(p), static_cast<Eigen::Index>(j)) = diff(g.pixels[p]);
    }
    return out;
}

/// How `columns` (one per differenced column of `g`, in the same order) differ from the finite differences `fd`.
inline FiniteDifferenceErrors column_errors(const Eigen::MatrixXcd& columns, const FiniteDifferences& fd, const Jacobian& g) {
    FiniteDifferenceErrors out;
    double error2 = 0, norm2 = 0;
    for (Eigen::Index j = 0; j < fd.values.cols(); ++j) {
        const auto difference = columns.col(j) - fd.values.col(j);
        out.worst = std::max(out.worst, difference.norm() / fd.values.col(j).norm());
        error2 += difference.squaredNorm();
        norm2 += fd.values.col(j).squaredNorm();
        out.on_later_dms += g.dm_columns.size() > 1 && fd.columns[static_cast<std::size_t>(j)] >= g.dm_columns[1];
    }
    out.joint = std::sqrt(error2 / norm2);
    return out;
}

/// The differenced columns of `g` itself, side by side.
inline Eigen::MatrixXcd differenced_columns(const Jacobian& g, const FiniteDifferences& fd) {
    Eigen::MatrixXcd out(g.matrix.rows(), static_cast<Eigen::Index>(fd.columns.size()));
    for (std::size_t j = 0; j < fd.columns.size(); ++j) out.col(static_cast<Eigen::Index>(j)) = g.matrix.col(fd.columns[j]);
    return out;
}

/// Compares every `stride`-th column of `g` (linearised around `g.command`) with central finite differences.
template <Coronagraph C>
FiniteDifferenceErrors finite_difference_errors(const OpticalModel<C>& model, const Jacobian& g, std::size_t stride) {
    const FiniteDifferences fd = finite_differences(model, g, stride);
    return column_errors(differenced_columns(g, fd), fd, g);
}

}  // namespace darkhole::test
