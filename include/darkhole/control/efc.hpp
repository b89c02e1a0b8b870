#pragma once
// Electric field conjugation (Give'on et al. 2007; Potier et al. 2020, Sect. 3.2): the DM step that minimises
// ‖E + G·Δa‖² over the dark hole, a = −g·[Re G; Im G]†·[Re E; Im E], with a regularised pseudo-inverse.

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <concepts>
#include <string>
#include <string_view>
#include <vector>

#include "darkhole/control/jacobian.hpp"
#include "darkhole/core/concepts.hpp"
#include "darkhole/core/symmetric_eigen.hpp"

namespace darkhole {

/// Regularisation by truncated SVD: keep the `modes` largest singular values of [Re G; Im G].
struct TruncatedSvd {
    /// Singular modes kept (700 for SPHERE's half dark hole, 800 for the full one).
    int modes = 700;
    /// Weights w_i = 1/s_i² on the kept modes (the step is V·diag(w)·Vᵀ·Gᵣᵀ·x).
    [[nodiscard]] Vector weights(const Vector& s, Eigen::Index rank) const {
        detail::require(modes >= 1, "TruncatedSvd modes", "at least one mode", modes);
        detail::require(modes <= rank, "TruncatedSvd modes", "at most the rank of the Jacobian", modes, " (rank ", rank, ")");
        Vector w = Vector::Zero(s.size());
        w.head(modes) = s.head(modes).array().square().inverse().matrix();
        return w;
    }
};

/// Tikhonov regularisation: filter s²/(s² + (α·s_max)²); `alpha` is relative to the largest singular value.
struct Tikhonov {
    /// α, relative to the largest singular value.
    double alpha = 1e-3;
    /// Weights w_i = 1/(s_i² + (α·s_max)²) on the first `rank` modes, 0 beyond.
    [[nodiscard]] Vector weights(const Vector& s, Eigen::Index rank) const {
        detail::require(std::isfinite(alpha) && alpha > 0, "Tikhonov alpha", "a positive value relative to the largest singular value", alpha);
        const double a2 = std::pow(alpha * s(0), 2);
        Vector w = Vector::Zero(s.size());
        w.head(rank) = (s.head(rank).array().square() + a2).inverse().matrix();
        return w;
    }
};

/// A regularisation policy: given the singular values (descending) and the rank, the weight of each mode.
template <class R>
concept Regularization = std::copy_constructible<R> && requires(const R& r, const Vector& s, Eigen::Index rank) {
    { r.weights(s, rank) } -> std::convertible_to<Vector>;
};

/// What a controller driving several DMs sets per DM (in the Jacobian's DM order).
struct DmControlOptions {
    /// Scales the DM's Jacobian columns before the decomposition (FALCO's DM weights): the regularisation then
    /// acts on this DM's heights divided by the weight, so a larger weight lets the DM move more.
    double weight = 1.0;
    /// Largest |height| (m) an active actuator of this DM may reach; 0 = `EfcOptions::stroke_limit_m`.
    double stroke_limit_m = 0.0;
    /// Largest change (m) of an actuator of this DM in one step; 0 = `EfcOptions::step_limit_m`.
    double step_limit_m = 0.0;
};

/// Gain and stroke limit of an EFC controller.
struct EfcOptions {
    /// The fraction of the computed step applied, in (0, 2] (0.5 in the paper).
    double gain = 0.5;
    /// Largest |height| (m) an active actuator may reach; 0 = no limit.
    double stroke_limit_m = 0.0;
    /// Largest change (m) of any actuator in one step; a larger step is scaled down as a whole (its direction
    /// is kept, unlike clipping each actuator); 0 = no limit.
    double step_limit_m = 0.0;
    /// Singular values below this fraction of the largest count as zero (the rank).
    double rank_threshold = 1e-7;
    /// Per-DM weights and limits, one per DM of the Jacobian (`Jacobian::dm_columns`); empty: weight 1 and the
    /// limits above for every DM.
    std::vector<DmControlOptions> dms = {};
    /// Intensity weight of each Jacobian row in the cost Σ w·|E + G·Δa|² (FALCO's spatial weights; e.g.
    /// `radial_weights` to favour the inner edge); empty: every row 1. Rows of G and of the estimate are
    /// scaled by √w before the decomposition.
    Vector pixel_weights = {};
};

/// A ring of the dark hole, from `inner_lambda_d` (included) to `outer_lambda_d` (excluded) from the star, whose
/// pixels' intensity counts `weight` times in the EFC cost.
struct RadialWeight {
    /// Inner radius of the ring, λ/D (included).
    double inner_lambda_d = 0.0;
    /// Outer radius of the ring, λ/D (excluded).
    double outer_lambda_d = 0.0;
    /// How many times the ring's intensity counts (positive).
    double weight = 1.0;
};

/// One intensity weight per pixel of `dark_hole` (in the order of `dark_hole.indices()`, the Jacobian's rows):
/// the product of the weights of the rings holding the pixel, 1 outside every ring.
inline Vector radial_weights(const Region& dark_hole, const std::vector<RadialWeight>& rings) {
    for (const RadialWeight& r : rings) {
        detail::require(std::isfinite(r.inner_lambda_d) && r.inner_lambda_d >= 0 && std::isfinite(r.outer_lambda_d) &&
                            r.outer_lambda_d > r.inner_lambda_d,
                        "RadialWeight radii", "0 <= inner_lambda_d < outer_lambda_d", r.inner_lambda_d, " and ", r.outer_lambda_d);
        detail::require(std::isfinite(r.weight) && r.weight > 0, "RadialWeight weight", "a positive weight", r.weight);
    }
    const Image radius = dark_hole.grid().radius();
    const std::vector<Eigen::Index> pixels = dark_hole.indices();
    Vector w = Vector::Ones(static_cast<Eigen::Index>(pixels.size()));
    for (std::size_t p = 0; p < pixels.size(); ++p)
        for (const RadialWeight& r : rings)
            if (radius(pixels[p]) >= r.inner_lambda_d && radius(pixels[p]) < r.outer_lambda_d) w(static_cast<Eigen::Index>(p)) *= r.weight;
    return w;
}

/// One EFC step: the new command and what happened on the way.
struct Correction {
    /// The command after the step (heights, m, one per actuator).
    Vector command;
    /// Actuators clipped at the stroke limit.
    Eigen::Index clipped = 0;
    /// Dark-hole pixels the step was computed from.
    Eigen::Index pixels_used = 0;
    /// The factor the step was scaled by to respect the step limit (1: not limited).
    double step_scale = 1.0;
};

namespace detail {

/// Runs `f(first, count)` over blocks of [0, n) on the available threads. The solve is a few matrix-vector
/// products that stream the control matrices from memory; Eigen runs those on one thread, and one core does
/// not saturate the memory bus.
template <class F>
void for_blocks(Eigen::Index n, F&& f) {
    constexpr Eigen::Index block = 64;
    const Eigen::Index blocks = (n + block - 1) / block;
#pragma omp parallel for schedule(static) if (n >= 256)
    for (Eigen::Index b = 0; b < blocks; ++b) f(b * block, std::min(block, n - b * block));
}

/// Checks the gain, the limits and the per-DM options every EFC controller takes.
inline void require_efc_options(const EfcOptions& options) {
    require(std::isfinite(options.gain) && options.gain > 0 && options.gain <= 2, "EfcOptions gain", "a gain in (0, 2]", options.gain);
    require(std::isfinite(options.stroke_limit_m) && options.stroke_limit_m >= 0, "EfcOptions stroke_limit_m", "a non-negative limit in metres",
            options.stroke_limit_m);
    require(std::isfinite(options.step_limit_m) && options.step_limit_m >= 0, "EfcOptions step_limit_m", "a non-negative limit in metres",
            options.step_limit_m);
    for (const DmControlOptions& d : options.dms) {
        require(std::isfinite(d.weight) && d.weight > 0, "DmControlOptions weight", "a positive weight", d.weight);
        require(std::isfinite(d.stroke_limit_m) && d.stroke_limit_m >= 0, "DmControlOptions stroke_limit_m", "a non-negative limit in metres",
                d.stroke_limit_m);
        require(std::isfinite(d.step_limit_m) && d.step_limit_m >= 0, "DmControlOptions step_limit_m", "a non-negative limit in metres",
                d.step_limit_m);
    }
}

/// aᵀ·x with the columns of `a` shared out between threads.
inline Vector parallel_transposed_product(const Eigen::MatrixXd& a, const Vector& x) {
    Vector out(a.cols());
    for_blocks(a.cols(), [&](Eigen::Index first, Eigen::Index count) {
        out.segment(first, count).noalias() = a.middleCols(first, count).transpose() * x;
    });
    return out;
}

}  // namespace detail

/// EFC with regularisation policy `R`. The decomposition of [Re G; Im G] (through its Gram matrix: an
/// eigen-decomposition of GᵣᵀGᵣ gives V and s²) is computed once per Jacobian and per set of usable pixels;
/// changing the regularisation or the gain costs no new decomposition. Dead actuators are not in the Jacobian,
/// so they are never commanded.
template <Regularization R>
class Efc {
public:
    /// The regularisation policy (`TruncatedSvd` or `Tikhonov`).
    using regularization_type = R;

    /// The controller on `jacobian` with regularisation and options; decomposes [Re G; Im G] at once, so that a
    /// Jacobian or a number of modes that cannot work is refused before the loop starts.
    Efc(Jacobian jacobian, R regularization, EfcOptions options = {})
        : regularization_(std::move(regularization)), options_(options) {
        detail::require_efc_options(options);
        detail::require(options.rank_threshold > 0 && options.rank_threshold < 1, "EfcOptions rank_threshold",
                        "a fraction in (0, 1)", options.rank_threshold);
        set_jacobian(std::move(jacobian));
        // at once, so that a Jacobian or regularisation that cannot work is refused before the loop starts
        decompose_if_pending();
    }

    /// Replaces the Jacobian (a re-linearisation): the decomposition is redone, for the pixels usable at the next
    /// step (a re-linearisation followed by new usable pixels costs one decomposition, not two).
    void set_jacobian(Jacobian jacobian) {
        detail::require(jacobian.matrix.rows() > 0 && jacobian.matrix.cols() > 0, "Efc jacobian", "a non-empty matrix");
        detail::require(jacobian.matrix.allFinite(), "Efc jacobian", "finite entries");
        detail::require(static_cast<std::size_t>(jacobian.matrix.rows()) == jacobian.pixels.size() &&
                            static_cast<std::size_t>(jacobian.matrix.cols()) == jacobian.actuators.size(),
                        "Efc jacobian", "a matrix of dark-hole pixels × active actuators");
        detail::require(!jacobian.dm_columns.empty() && jacobian.dm_columns.front() == 0 &&
                            std::is_sorted(jacobian.dm_columns.begin(), jacobian.dm_columns.end()) &&
                            jacobian.dm_columns.back() <= jacobian.matrix.cols(),
                        "Efc jacobian", "dm_columns: ascending first columns of each DM, from 0");
        detail::require(options_.dms.empty() || options_.dms.size() == jacobian.dm_columns.size(), "EfcOptions dms",
                        "none or one entry per DM of the Jacobian (" + std::to_string(jacobian.dm_columns.size()) + ")",
                        options_.dms.size());
        detail::require(options_.pixel_weights.size() == 0 || options_.pixel_weights.size() == jacobian.matrix.rows(), "EfcOptions pixel_weights",
                        "none or one weight per Jacobian row (" + std::to_string(jacobian.matrix.rows()) + ")", options_.pixel_weights.size());
        detail::require(options_.pixel_weights.allFinite() && (options_.pixel_weights.array() > 0).all(), "EfcOptions pixel_weights",
                        "positive, finite weights");
        if (usable_.size() != jacobian.matrix.rows()) usable_ = Eigen::Array<bool, Eigen::Dynamic, 1>::Constant(jacobian.matrix.rows(), true);
        jacobian_ = std::move(jacobian);
        set_column_options();
        pending_ = true;
    }
    /// Restricts the decomposition to the usable pixels of an estimator (e.g. `PairwiseEstimator::usable()`); it is
    /// redone at the next step if they changed (each estimate's own usable pixels are taken there too).
    void use_pixels(const Eigen::Array<bool, Eigen::Dynamic, 1>& usable) {
        detail::require_count(usable.size(), jacobian_.matrix.rows(), "Efc::use_pixels usable", "flags (one per dark-hole pixel)");
        detail::require(usable.count() > 0, "Efc::use_pixels usable", "at least one usable pixel");
        if ((usable != usable_).any()) {
            usable_ = usable;
            pending_ = true;
        }
    }
    /// Changes the regularisation; the decomposition is kept.
    void set_regularization(R regularization) {
        if (!pending_) regularization_weights_ = regularization.weights(singular_values_, rank_);
        regularization_ = std::move(regularization);
    }
    /// Changes the gain, in (0, 2].
    void set_gain(double gain) {
        detail::require(std::isfinite(gain) && gain > 0 && gain <= 2, "Efc gain", "a gain in (0, 2]", gain);
        options_.gain = gain;
    }

    /// The Jacobian the steps use.
    [[nodiscard]] const Jacobian& jacobian() const { return jacobian_; }
    /// The regularisation in use.
    [[nodiscard]] const R& regularization() const { return regularization_; }
    /// Gain, limits, weights and per-DM options in use.
    [[nodiscard]] const EfcOptions& options() const { return options_; }
    /// Singular values of [Re G; Im G] over the usable pixels, descending.
    [[nodiscard]] const Vector& singular_values() const {
        decompose_if_pending();
        return singular_values_;
    }
    /// The rank of [Re G; Im G] over the usable pixels (singular values above `rank_threshold` of the largest).
    [[nodiscard]] Eigen::Index rank() const {
        decompose_if_pending();
        return rank_;
    }
    /// How many decompositions this controller has computed.
    [[nodiscard]] int decompositions() const { return decompositions_; }

    /// The step Δa (active actuators, metres) for a field estimate, before the gain sign: −g·Gᵣ†·x.
    [[nodiscard]] Vector step(const FieldEstimate& estimate) {
        const Vector x = stacked_estimate(estimate);
        return -options_.gain * to_heights(modes_product(regularization_weights_.cwiseProduct(projected(x))));
    }

    /// The new command: `command` plus the step on the active actuators, the step scaled (as a whole) to the
    /// step limits and the heights clipped at the stroke limits, each DM's own if set.
    [[nodiscard]] Correction correct(const FieldEstimate& estimate, const Vector& command) {
        require_command(command, "Efc command");
        return apply(step(estimate), command);
    }

    /// EFC through a model's non-linear response, for strokes beyond the linear regime: Gauss–Newton steps on
    /// Φ(Δa) = Σ w·|E + F(a + Δa) − F(a)|² plus the regularisation's penalty on Δa, every step with this Jacobian and
    /// its decomposition (a frozen-Jacobian, or chord, iteration), at most `steps` of them. `model_field(c)` is the
    /// model's dark-hole field at command `c` in the Jacobian's rows (a sub-band's rows weighted by √w, as
    /// `band_jacobian` stacks them); the estimate E anchors the field, so the model only predicts its change. One
    /// step is `correct`. With more, each step is halved until Φ falls (at most 5 times), and they stop when it no
    /// longer does (if the first does not, this is `correct`). The gain and the limits act on the final Δa.
    template <class ModelField>
        requires std::invocable<ModelField&, const Vector&>
    [[nodiscard]] Correction correct_through(const FieldEstimate& estimate, const Vector& command, ModelField&& model_field, int steps) {
        require_command(command, "Efc::correct_through command");
        detail::require(steps >= 1, "Efc::correct_through steps", "at least one step", steps);
        if (steps == 1) return correct(estimate, command);
        const Vector x = stacked_estimate(estimate);
        const Eigen::Index rows = jacobian_.matrix.rows();
        const auto field_at = [&](const Vector& c) {
            ComplexVector f = model_field(c);
            detail::require_count(f.size(), rows, "Efc::correct_through model_field", "values (one per Jacobian row)");
            detail::require(f.allFinite(), "Efc::correct_through model_field", "finite field values");
            return f;
        };
        const ComplexVector at_command = field_at(command);
        // the penalty per mode λ = 1/w − s² (Tikhonov: (α·s_max)²; a kept truncated-SVD mode: 0), and 1 − w·s² = w·λ,
        // the part of the step so far that the penalty takes back
        const Vector s2 = singular_values_.cwiseAbs2();
        Vector penalty = Vector::Zero(s2.size());
        for (Eigen::Index i = 0; i < s2.size(); ++i)
            if (regularization_weights_(i) > 0) penalty(i) = std::max(0.0, 1.0 / regularization_weights_(i) - s2(i));
        const Vector taken_back = Vector::Ones(s2.size()) - regularization_weights_.cwiseProduct(s2);
        // y: the step in the decomposition's (column-weighted) heights; Φ at y from the model's residual there
        const auto residual_at = [&](const Vector& y) {
            Vector trial = command;
            const Vector delta = to_heights(y);
            for (std::size_t i = 0; i < jacobian_.actuators.size(); ++i) trial(jacobian_.actuators[i]) += delta(static_cast<Eigen::Index>(i));
            return stacked_estimate(FieldEstimate{estimate.field + field_at(trial) - at_command, estimate.valid});
        };
        const auto cost = [&](const Vector& r, const Vector& modal_y) { return r.squaredNorm() + penalty.dot(modal_y.cwiseAbs2()); };
        // modal_y = Vᵀ·y, kept from the accepted trial's cost for the next direction
        Vector y = Vector::Zero(modes_.rows()), modal_y = Vector::Zero(s2.size()), residual = x;
        double phi = x.squaredNorm();
        for (int k = 0; k < steps; ++k) {
            const Vector modal = regularization_weights_.cwiseProduct(projected(residual)) + taken_back.cwiseProduct(modal_y);
            const Vector direction = -modes_product(modal);
            bool fell = false;
            for (int halving = 0; halving <= 5 && !fell; ++halving) {
                const Vector trial = y + std::ldexp(1.0, -halving) * direction;
                Vector r = residual_at(trial);
                Vector modal_trial = detail::parallel_transposed_product(modes_, trial);
                const double c = cost(r, modal_trial);
                if (c < phi) fell = true, y = trial, modal_y = std::move(modal_trial), residual = std::move(r), phi = c;
            }
            if (!fell) {
                if (k == 0) return correct(estimate, command);  // the model cannot improve on the linear step
                break;
            }
        }
        return apply(options_.gain * to_heights(y), command);
    }

private:
    void require_command(const Vector& command, std::string_view argument) const {
        detail::require_count<Eigen::Index>(command.size(), jacobian_.actuator_count, argument, "heights (one per actuator)");
        detail::require(command.allFinite(), argument, "finite heights");
    }

    /// The usable rows of `estimate`, each scaled by its √weight, real parts then imaginary parts (the rows of the
    /// decomposition).
    [[nodiscard]] Vector stacked_estimate(const FieldEstimate& estimate) {
        detail::require_count(estimate.field.size(), jacobian_.matrix.rows(), "Efc estimate", "values (one per dark-hole pixel)");
        detail::require_count(estimate.valid.size(), jacobian_.matrix.rows(), "Efc estimate", "flags (one per dark-hole pixel)");
        detail::require(estimate.valid.count() > 0, "Efc estimate", "at least one usable pixel");
        use_pixels(estimate.valid);
        decompose_if_pending();
        Vector x(2 * real_rows_);
        Eigen::Index at = 0;
        for (Eigen::Index p = 0; p < estimate.field.size(); ++p)
            if (usable_(p)) {
                detail::require(std::isfinite(estimate.field(p).real()) && std::isfinite(estimate.field(p).imag()),
                                "Efc estimate", "finite field values on usable pixels");
                const double scale = row_scale(p);
                x(at) = scale * estimate.field(p).real();
                x(real_rows_ + at) = scale * estimate.field(p).imag();
                ++at;
            }
        return x;
    }
    /// Vᵀ·Gᵣᵀ·x: a stacked residual's projection on the modes.
    [[nodiscard]] Vector projected(const Vector& x) const {
        return detail::parallel_transposed_product(modes_, detail::parallel_transposed_product(stacked_, x));
    }
    /// V·m: mode coefficients to the decomposition's heights.
    [[nodiscard]] Vector modes_product(const Vector& m) const {
        Vector out(modes_.rows());
        detail::for_blocks(modes_.rows(), [&](Eigen::Index first, Eigen::Index count) {
            out.segment(first, count).noalias() = modes_.middleRows(first, count) * m;
        });
        return out;
    }
    /// The decomposition's heights to actuator heights (its columns were weighted per DM).
    [[nodiscard]] Vector to_heights(Vector y) const {
        if (column_weights_.size() > 0) y.array() *= column_weights_.array();
        return y;
    }
    /// `command` plus `delta` on the active actuators, within the step and stroke limits.
    [[nodiscard]] Correction apply(const Vector& delta, const Vector& command) const {
        Correction c{command, 0, usable_.count()};
        for (std::size_t d = 0; d < jacobian_.dm_columns.size(); ++d) {
            const Eigen::Index first = jacobian_.dm_columns[d];
            const Eigen::Index end = d + 1 < jacobian_.dm_columns.size() ? jacobian_.dm_columns[d + 1] : delta.size();
            const double limit = options_.dms.empty() || options_.dms[d].step_limit_m == 0 ? options_.step_limit_m : options_.dms[d].step_limit_m;
            const double largest = end > first ? delta.segment(first, end - first).cwiseAbs().maxCoeff() : 0.0;
            if (limit > 0 && largest > limit) c.step_scale = std::min(c.step_scale, limit / largest);
        }
        for (std::size_t i = 0; i < jacobian_.actuators.size(); ++i) {
            double& a = c.command(jacobian_.actuators[i]);
            a += c.step_scale * delta(static_cast<Eigen::Index>(i));
            const double limit = stroke_limits_(static_cast<Eigen::Index>(i));
            if (limit > 0 && std::abs(a) > limit) {
                a = std::copysign(limit, a);
                ++c.clipped;
            }
        }
        return c;
    }

    /// √(intensity weight) of Jacobian row `p`.
    [[nodiscard]] double row_scale(Eigen::Index p) const {
        return options_.pixel_weights.size() > 0 ? std::sqrt(options_.pixel_weights(p)) : 1.0;
    }

    /// Each column's weight (empty when all are 1) and stroke limit, from its DM's options.
    void set_column_options() {
        const Eigen::Index na = jacobian_.matrix.cols();
        stroke_limits_ = Vector::Constant(na, options_.stroke_limit_m);
        column_weights_.resize(0);
        if (options_.dms.empty()) return;
        column_weights_ = Vector::Ones(na);
        for (std::size_t d = 0; d < options_.dms.size(); ++d) {
            const Eigen::Index first = jacobian_.dm_columns[d];
            const Eigen::Index end = d + 1 < jacobian_.dm_columns.size() ? jacobian_.dm_columns[d + 1] : na;
            column_weights_.segment(first, end - first).setConstant(options_.dms[d].weight);
            if (options_.dms[d].stroke_limit_m > 0) stroke_limits_.segment(first, end - first).setConstant(options_.dms[d].stroke_limit_m);
        }
    }

    /// The decomposition of [Re G; Im G] over the usable pixels, if the Jacobian or the pixels changed since the
    /// last one; const, so that the accessors see the decomposition of what they describe.
    void decompose_if_pending() const {
        if (!pending_) return;
        const Eigen::Array<bool, Eigen::Dynamic, 1>& usable = usable_;
        real_rows_ = usable.count();
        const Eigen::Index na = jacobian_.matrix.cols();
        std::vector<Eigen::Index> rows;
        rows.reserve(static_cast<std::size_t>(real_rows_));
        Vector scales(real_rows_);
        for (Eigen::Index p = 0; p < jacobian_.matrix.rows(); ++p)
            if (usable(p)) {
                scales(static_cast<Eigen::Index>(rows.size())) = row_scale(p);
                rows.push_back(p);
            }
        // gathered column by column: the Jacobian is column-major, and row by row each copy strides over all of it
        stacked_.resize(2 * real_rows_, na);
        stacked_.topRows(real_rows_) = scales.asDiagonal() * jacobian_.matrix(rows, Eigen::all).real();
        stacked_.bottomRows(real_rows_) = scales.asDiagonal() * jacobian_.matrix(rows, Eigen::all).imag();
        if (column_weights_.size() > 0) stacked_ *= column_weights_.asDiagonal();
        detail::SymmetricEigen eigen = detail::symmetric_eigen(detail::gram_lower(stacked_));
        // eigenvalues ascend: reverse to descending singular values
        singular_values_ = eigen.values.reverse().cwiseMax(0.0).cwiseSqrt();
        eigen.vectors.rowwise().reverseInPlace();
        modes_ = std::move(eigen.vectors);
        const double smax = singular_values_(0);
        detail::require(smax > 0, "Efc jacobian", "a Jacobian with some response in the dark hole");
        rank_ = (singular_values_.array() > options_.rank_threshold * smax).count();
        ++decompositions_;
        regularization_weights_ = regularization_.weights(singular_values_, rank_);
        pending_ = false;
    }

    Jacobian jacobian_;
    R regularization_;
    EfcOptions options_;
    Eigen::Array<bool, Eigen::Dynamic, 1> usable_;
    // the decomposition, redone on demand (decompose_if_pending)
    mutable bool pending_ = true;
    mutable Eigen::Index real_rows_ = 0;
    mutable Eigen::MatrixXd stacked_;
    mutable Eigen::MatrixXd modes_;
    mutable Vector singular_values_;
    mutable Vector regularization_weights_;
    Vector column_weights_;
    Vector stroke_limits_;
    mutable Eigen::Index rank_ = 0;
    mutable int decompositions_ = 0;
};

}  // namespace darkhole
