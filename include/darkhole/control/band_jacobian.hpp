#pragma once
// Control over a band: the sub-bands' Jacobians stacked by rows, each weighted, so that one EFC step minimises the
// weighted sum over sub-bands Σ_b w_b·‖E_b + G_b·Δa‖² (with the controller's regularisation).

#include <cmath>
#include <vector>

#include "darkhole/control/jacobian.hpp"
#include "darkhole/optics/polychromatic_model.hpp"

namespace darkhole {

/// Jacobians of one DM command, one per sub-band, stacked: rows of sub-band 0 times √w₀, then sub-band 1's, ...
/// (`pixels` repeats the dark hole's once per sub-band). Each must have the same actuators.
inline Jacobian stack_sub_bands(const std::vector<Jacobian>& per_sub_band, const std::vector<double>& weights) {
    detail::require(!per_sub_band.empty(), "stack_sub_bands jacobians", "at least one Jacobian");
    detail::require_count(weights.size(), per_sub_band.size(), "stack_sub_bands weights", "weights (one per Jacobian)");
    const Jacobian& first = per_sub_band.front();
    Eigen::Index rows = 0;
    for (const Jacobian& j : per_sub_band) {
        detail::require(j.actuators == first.actuators && j.actuator_count == first.actuator_count, "stack_sub_bands jacobians",
                        "Jacobians over the same active actuators");
        detail::require(j.command.size() == first.command.size() && j.command == first.command, "stack_sub_bands jacobians",
                        "Jacobians around the same DM command");
        rows += j.matrix.rows();
    }
    Jacobian out{Eigen::MatrixXcd(rows, first.matrix.cols()), first.actuators, first.actuator_count, {}, first.command};
    Eigen::Index at = 0;
    for (std::size_t b = 0; b < per_sub_band.size(); ++b) {
        const Jacobian& j = per_sub_band[b];
        out.matrix.middleRows(at, j.matrix.rows()) = std::sqrt(weights[b]) * j.matrix;
        out.pixels.insert(out.pixels.end(), j.pixels.begin(), j.pixels.end());
        at += j.matrix.rows();
    }
    return out;
}

/// The Jacobian over a band around `command`: each sub-band's model at its centre wavelength (the dark hole's pixels
/// on its own sampling), through the fast plan, stacked with `weights` (see `sub_band_weights`).
template <ChromaticCoronagraph C>
Jacobian band_jacobian(const PolychromaticModel<C>& model, const Region& dark_hole, const Vector& command,
                       const std::vector<double>& weights) {
    detail::require_count(weights.size(), model.sub_band_count(), "band_jacobian weights", "weights (one per sub-band)");
    std::vector<Jacobian> per_sub_band;
    for (std::size_t b = 0; b < model.sub_band_count(); ++b) {
        const OpticalModel<C>& m = model.sub_band_model(b);
        per_sub_band.push_back(jacobian(m, dark_hole.on(m.focal_grid()), command));
    }
    return stack_sub_bands(per_sub_band, weights);
}

}  // namespace darkhole
