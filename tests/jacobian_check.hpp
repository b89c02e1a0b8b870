#pragma once
// The check that ties a Jacobian to the non-linear model: its columns against central finite differences.

#include <algorithm>
#include <cmath>

#include "darkhole/control/jacobian.hpp"

namespace darkhole::test {

/// How every `stride`-th column of a Jacobian differs from central differences of the model's detector field.
struct FiniteDifferenceErrors {
    /// The largest rms |G_k − FD_k| / rms |FD_k| over the columns compared.
    double worst = 0;
    /// The same over the compared columns together.
    double joint = 0;
    /// How many compared columns belong to DMs after the first.
    int on_later_dms = 0;
};

/// Compares every `stride`-th column of `g` (linearised around `g.command`) with (E(a + δ) − E(a − δ)) / 2δ,
/// δ = 1e-10 m: far inside the linear regime, far above round-off.
template <Coronagraph C>
FiniteDifferenceErrors finite_difference_errors(const OpticalModel<C>& model, const Jacobian& g, std::size_t stride) {
    const double step = 1e-10;
    FiniteDifferenceErrors out;
    double error2 = 0, norm2 = 0;
    for (std::size_t k = 0; k < g.actuators.size(); k += stride) {
        Vector plus = g.command, minus = g.command;
        plus(g.actuators[k]) += step;
        minus(g.actuators[k]) -= step;
        const Field diff = (model.detector_field(plus) - model.detector_field(minus)) / (2 * step);
        Eigen::VectorXcd fd(static_cast<Eigen::Index>(g.pixels.size()));
        for (std::size_t p = 0; p < g.pixels.size(); ++p) fd(static_cast<Eigen::Index>(p)) = diff(g.pixels[p]);
        const auto column = g.matrix.col(static_cast<Eigen::Index>(k));
        out.worst = std::max(out.worst, (column - fd).norm() / fd.norm());
        error2 += (column - fd).squaredNorm();
        norm2 += fd.squaredNorm();
        out.on_later_dms += g.dm_columns.size() > 1 && static_cast<Eigen::Index>(k) >= g.dm_columns[1];
    }
    out.joint = std::sqrt(error2 / norm2);
    return out;
}

}  // namespace darkhole::test
