#pragma once
// Control over a band: the sub-bands' Jacobians stacked by rows, each weighted, so that one EFC step minimises the
// weighted sum over sub-bands Σ_b w_b·‖E_b + G_b·Δa‖² (with the controller's regularisation).

#include <cmath>
#include <functional>
#include <vector>

#include "darkhole/control/efc.hpp"
#include "darkhole/control/jacobian.hpp"
#include "darkhole/core/parallel.hpp"
#include "darkhole/optics/polychromatic_model.hpp"

namespace darkhole {

namespace detail {

/// Checks that `j` can stack under `first` (same actuators, same command).
inline void require_stackable(const Jacobian& j, const Jacobian& first) {
    require(j.actuators == first.actuators && j.actuator_count == first.actuator_count, "stack_sub_bands jacobians",
            "Jacobians over the same active actuators");
    require(j.command.size() == first.command.size() && j.command == first.command, "stack_sub_bands jacobians",
            "Jacobians around the same DM command");
}

/// A Jacobian of `rows` rows shaped as `first` (its columns and command; no pixels yet), backed by large pages: a
/// band's stacked matrix is several hundred MiB, and first-touching it page by page costs more than filling it.
inline Jacobian stacked_like(const Jacobian& first, Eigen::Index rows) {
    Jacobian out{Eigen::MatrixXcd(rows, first.matrix.cols()), first.actuators, first.actuator_count, {}, first.command, first.dm_columns};
    advise_huge_pages(out.matrix.data(), static_cast<std::size_t>(out.matrix.size()) * sizeof(Complex));
    return out;
}

/// Writes √w·`j` into rows [at, at + rows of j) of `out` and appends its pixels, column by column across the threads.
inline void put_sub_band(Jacobian& out, Eigen::Index at, const Jacobian& j, double weight) {
    const Complex scale(std::sqrt(weight), 0.0);
    const Eigen::Index rows = j.matrix.rows();
#pragma omp parallel for schedule(static)
    for (Eigen::Index k = 0; k < j.matrix.cols(); ++k) out.matrix.col(k).segment(at, rows) = scale * j.matrix.col(k);
    out.pixels.insert(out.pixels.end(), j.pixels.begin(), j.pixels.end());
}

}  // namespace detail

/// Jacobians of one DM command, one per sub-band, stacked: rows of sub-band 0 times √w₀, then sub-band 1's, ...
/// (`pixels` repeats the dark hole's once per sub-band). Each must have the same actuators.
inline Jacobian stack_sub_bands(const std::vector<Jacobian>& per_sub_band, const std::vector<double>& weights) {
    detail::require(!per_sub_band.empty(), "stack_sub_bands jacobians", "at least one Jacobian");
    detail::require_count(weights.size(), per_sub_band.size(), "stack_sub_bands weights", "weights (one per Jacobian)");
    Eigen::Index rows = 0;
    for (const Jacobian& j : per_sub_band) {
        detail::require_stackable(j, per_sub_band.front());
        rows += j.matrix.rows();
    }
    Jacobian out = detail::stacked_like(per_sub_band.front(), rows);
    Eigen::Index at = 0;
    for (std::size_t b = 0; b < per_sub_band.size(); ++b) {
        detail::put_sub_band(out, at, per_sub_band[b], weights[b]);
        at += per_sub_band[b].matrix.rows();
    }
    return out;
}

namespace detail {

/// The sub-bands' Jacobians from `jacobian_of(b)`, stacked with `weights` into one matrix one sub-band at a time (one
/// sub-band's matrix in memory besides the stack).
template <class F>
Jacobian stacked_over_sub_bands(std::size_t count, const std::vector<double>& weights, F&& jacobian_of) {
    Jacobian first = jacobian_of(std::size_t{0});
    if (count == 1) {  // one sub-band: its own matrix, moved rather than copied
        if (weights.front() != 1.0) first.matrix *= std::sqrt(weights.front());
        return first;
    }
    Jacobian out = stacked_like(first, static_cast<Eigen::Index>(count) * first.matrix.rows());
    put_sub_band(out, 0, first, weights[0]);
    first.matrix.resize(0, 0);
    for (std::size_t b = 1; b < count; ++b) {
        const Jacobian j = jacobian_of(b);
        require_stackable(j, out);
        put_sub_band(out, static_cast<Eigen::Index>(b) * j.matrix.rows(), j, weights[b]);
    }
    return out;
}

}  // namespace detail

/// The Jacobian over a band around `command`: each sub-band's model at its centre wavelength (the dark hole's pixels
/// on its own sampling), through the fast plan, stacked with `weights` (see `sub_band_weights`) as `stack_sub_bands`
/// does, one sub-band at a time.
template <ChromaticCoronagraph C>
Jacobian band_jacobian(const PolychromaticModel<C>& model, const Region& dark_hole, const Vector& command,
                       const std::vector<double>& weights) {
    detail::require_count(weights.size(), model.sub_band_count(), "band_jacobian weights", "weights (one per sub-band)");
    return detail::stacked_over_sub_bands(model.sub_band_count(), weights, [&](std::size_t b) {
        const OpticalModel<C>& m = model.sub_band_model(b);
        return jacobian(m, dark_hole.on(m.focal_grid()), command);
    });
}

/// The same on a detector each sub-band's model is registered on (`sub_band_registrations`): each sub-band's
/// Jacobian over its registration's model region, resampled at the detector's dark-hole pixels.
template <ChromaticCoronagraph C>
Jacobian band_jacobian(const PolychromaticModel<C>& model, const std::vector<Registration>& registrations, const Vector& command,
                       const std::vector<double>& weights) {
    detail::require_count(weights.size(), model.sub_band_count(), "band_jacobian weights", "weights (one per sub-band)");
    detail::require_sub_band_registrations(model, registrations, "band_jacobian registrations");
    return detail::stacked_over_sub_bands(model.sub_band_count(), weights,
                                          [&](std::size_t b) { return jacobian(model.sub_band_model(b), registrations[b], command); });
}

namespace detail {

/// `radial_weights` of each sub-band's dark hole, `region_of(b)` on that sub-band's sampling, stacked.
template <ChromaticCoronagraph C, class F>
Vector stacked_radial_weights(const PolychromaticModel<C>& model, const std::vector<RadialWeight>& rings, F&& region_of) {
    std::vector<Vector> parts;
    Eigen::Index rows = 0;
    for (std::size_t b = 0; b < model.sub_band_count(); ++b) {
        const double scale = model.reference().wavelength_m() / model.sub_band_model(b).wavelength_m();
        std::vector<RadialWeight> scaled = rings;
        for (RadialWeight& r : scaled) r.inner_lambda_d *= scale, r.outer_lambda_d *= scale;
        parts.push_back(radial_weights(region_of(b), scaled));
        rows += parts.back().size();
    }
    Vector out(rows);
    Eigen::Index at = 0;
    for (const Vector& p : parts) out.segment(at, p.size()) = p, at += p.size();
    return out;
}

}  // namespace detail

/// `radial_weights` for the rows of `band_jacobian`: each sub-band's dark-hole pixels on its own sampling, the
/// rings given in λ/D at the reference wavelength (a pixel r λ₀/D from the star is r·λ₀/λ from it in λ/D).
template <ChromaticCoronagraph C>
Vector band_radial_weights(const PolychromaticModel<C>& model, const Region& dark_hole, const std::vector<RadialWeight>& rings) {
    return detail::stacked_radial_weights(model, rings, [&](std::size_t b) { return dark_hole.on(model.sub_band_model(b).focal_grid()); });
}
/// The same on a detector each sub-band's model is registered on (`sub_band_registrations`): each registration's
/// dark hole, on the placed detector at its sub-band's sampling.
template <ChromaticCoronagraph C>
Vector band_radial_weights(const PolychromaticModel<C>& model, const std::vector<Registration>& registrations, const std::vector<RadialWeight>& rings) {
    detail::require_sub_band_registrations(model, registrations, "band_radial_weights registrations");
    return detail::stacked_radial_weights(model, rings, [&](std::size_t b) { return registrations[b].dark_hole(); });
}

/// A hook for `LoopOptions::jacobian` over a band: `band_jacobian` around each command it is given, every sub-band's
/// Jacobian from a `JacobianPlan` kept from the first call (see `relinearization`). `model` must outlive the hook.
template <ChromaticCoronagraph C>
std::function<Jacobian(const Vector&)> band_relinearization(const PolychromaticModel<C>& model, const Region& dark_hole,
                                                            std::vector<double> weights) {
    detail::require_count(weights.size(), model.sub_band_count(), "band_relinearization weights", "weights (one per sub-band)");
    std::vector<std::function<Jacobian(const Vector&)>> per_sub_band;
    for (std::size_t b = 0; b < model.sub_band_count(); ++b) {
        const OpticalModel<C>& m = model.sub_band_model(b);
        per_sub_band.push_back(relinearization(m, dark_hole.on(m.focal_grid())));
    }
    return [per_sub_band, weights = std::move(weights)](const Vector& command) {
        return detail::stacked_over_sub_bands(per_sub_band.size(), weights, [&](std::size_t b) { return per_sub_band[b](command); });
    };
}

/// The same on a detector each sub-band's model is registered on (`sub_band_registrations`).
template <ChromaticCoronagraph C>
std::function<Jacobian(const Vector&)> band_relinearization(const PolychromaticModel<C>& model, const std::vector<Registration>& registrations,
                                                            std::vector<double> weights) {
    detail::require_count(weights.size(), model.sub_band_count(), "band_relinearization weights", "weights (one per sub-band)");
    detail::require_sub_band_registrations(model, registrations, "band_relinearization registrations");
    std::vector<std::function<Jacobian(const Vector&)>> per_sub_band;
    for (std::size_t b = 0; b < model.sub_band_count(); ++b) per_sub_band.push_back(relinearization(model.sub_band_model(b), registrations[b]));
    return [per_sub_band, weights = std::move(weights)](const Vector& command) {
        return detail::stacked_over_sub_bands(per_sub_band.size(), weights, [&](std::size_t b) { return per_sub_band[b](command); });
    };
}

/// A hook for `LoopOptions::model_field` over a band: each sub-band model's field at `dark_hole`'s pixels, times
/// √w, stacked as `band_jacobian` stacks the rows. `model` must outlive the hook.
template <ChromaticCoronagraph C>
std::function<ComplexVector(const Vector&)> band_model_field(const PolychromaticModel<C>& model, const Region& dark_hole,
                                                             std::vector<double> weights) {
    detail::require_count(weights.size(), model.sub_band_count(), "band_model_field weights", "weights (one per sub-band)");
    return [&model, pixels = dark_hole.indices(), weights = std::move(weights)](const Vector& command) {
        const auto n = static_cast<Eigen::Index>(pixels.size());
        ComplexVector out(n * static_cast<Eigen::Index>(weights.size()));
#pragma omp parallel for schedule(static)
        for (std::size_t b = 0; b < weights.size(); ++b) {
            const Field f = model.sub_band_model(b).detector_field(command);
            const double scale = std::sqrt(weights[b]);
            for (Eigen::Index p = 0; p < n; ++p) out(static_cast<Eigen::Index>(b) * n + p) = scale * f(pixels[static_cast<std::size_t>(p)]);
        }
        return out;
    };
}

/// The same on a detector each sub-band's model is registered on (`sub_band_registrations`): each sub-band model's
/// field resampled at the detector's dark-hole pixels. `model` must outlive the hook.
template <ChromaticCoronagraph C>
std::function<ComplexVector(const Vector&)> band_model_field(const PolychromaticModel<C>& model, const std::vector<Registration>& registrations,
                                                             std::vector<double> weights) {
    detail::require_count(weights.size(), model.sub_band_count(), "band_model_field weights", "weights (one per sub-band)");
    detail::require_sub_band_registrations(model, registrations, "band_model_field registrations");
    return [&model, registrations, weights = std::move(weights)](const Vector& command) {
        const Eigen::Index n = registrations.front().dark_hole().count();
        ComplexVector out(n * static_cast<Eigen::Index>(weights.size()));
#pragma omp parallel for schedule(static)
        for (std::size_t b = 0; b < weights.size(); ++b)
            out.segment(static_cast<Eigen::Index>(b) * n, n) = std::sqrt(weights[b]) * registrations[b].resample(model.sub_band_model(b).detector_field(command));
        return out;
    };
}

}  // namespace darkhole
