#pragma once
// EFC without a stored Jacobian (adjoint EFC: Will, Groff & Fienup's algorithmic-differentiation wavefront control,
// FALCO's AD-EFC). The step minimises Σ w·|E + G·Δa|² + (α·s_max)²·‖Δa‖², Tikhonov's cost, from products G·v and
// Gᴴ·u computed by the model's forward and adjoint propagations: conjugate gradients on the normal equations, or
// L-BFGS-B (LBFGS++) when stroke and step limits bound the actuators. Memory: a few pupil-plane fields per sub-band
// and a few vectors over the actuators, where a Jacobian holds pixels × sub-bands × actuators.

#include <LBFGSB.h>

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <limits>
#include <optional>
#include <random>
#include <utility>
#include <vector>

#include "darkhole/control/efc.hpp"
#include "darkhole/optics/polychromatic_model.hpp"
#include "darkhole/optics/registration.hpp"

namespace darkhole {

/// The response of a model's dark-hole field to the heights of its active actuators around one command, as
/// products with its Jacobian G and never the matrix: rows and columns as `jacobian` (a region or a registration)
/// and `band_jacobian` (the sub-bands' rows stacked, each times √w) lay them out. The models must outlive it, and
/// it reads them at each `linearize`, so it follows a model a calibration refits in place.
template <AdjointCoronagraph C>
class ModelResponse {
public:
    /// `model`'s field at the pixels of `dark_hole` (a region on its focal grid).
    ModelResponse(const OpticalModel<C>& model, const Region& dark_hole) : single_(&model) {
        detail::require(dark_hole.grid() == model.focal_grid(), "ModelResponse dark_hole", "a region on the model's focal grid");
        detail::require(!dark_hole.empty(), "ModelResponse dark_hole", "a region with at least one pixel");
        parts_.push_back({dark_hole.indices(), std::nullopt, 1.0, {}});
        set_columns(model);
    }
    /// `model`'s field resampled at the detector pixels of `registration`'s dark hole.
    ModelResponse(const OpticalModel<C>& model, const Registration& registration) : single_(&model) {
        detail::require(registration.model_region().grid() == model.focal_grid(), "ModelResponse registration",
                        "a registration of the model's focal grid");
        parts_.push_back({{}, registration, 1.0, {}});
        set_columns(model);
    }
    /// Each sub-band model's field at `dark_hole`'s pixels on its own sampling, times √w (`sub_band_weights`).
    ModelResponse(const PolychromaticModel<C>& model, const Region& dark_hole, const std::vector<double>& weights)
        requires ChromaticCoronagraph<C>
        : band_(&model) {
        detail::require_count(weights.size(), model.sub_band_count(), "ModelResponse weights", "weights (one per sub-band)");
        for (std::size_t b = 0; b < weights.size(); ++b) {
            detail::require(std::isfinite(weights[b]) && weights[b] >= 0, "ModelResponse weights", "non-negative weights", weights[b]);
            const Region on = dark_hole.on(model.sub_band_model(b).focal_grid());
            detail::require(!on.empty(), "ModelResponse dark_hole", "a region with at least one pixel in every sub-band");
            parts_.push_back({on.indices(), std::nullopt, std::sqrt(weights[b]), {}});
        }
        set_columns(model.reference());
    }
    /// The same on a detector each sub-band's model is registered on (`sub_band_registrations`): each sub-band
    /// model's field resampled at the detector's dark-hole pixels, times √w.
    ModelResponse(const PolychromaticModel<C>& model, const std::vector<Registration>& registrations, const std::vector<double>& weights)
        requires ChromaticCoronagraph<C>
        : band_(&model) {
        detail::require_count(weights.size(), model.sub_band_count(), "ModelResponse weights", "weights (one per sub-band)");
        detail::require_sub_band_registrations(model, registrations, "ModelResponse registrations");
        for (std::size_t b = 0; b < weights.size(); ++b) {
            detail::require(std::isfinite(weights[b]) && weights[b] >= 0, "ModelResponse weights", "non-negative weights", weights[b]);
            parts_.push_back({{}, registrations[b], std::sqrt(weights[b]), {}});
        }
        set_columns(model.reference());
    }

    /// Linearises around `command` (the light through the DMs, per sub-band).
    void linearize(const Vector& command) {
        detail::require_count<Eigen::Index>(command.size(), actuator_count_, "ModelResponse::linearize command", "heights (one per actuator)");
        detail::require(command.allFinite(), "ModelResponse::linearize command", "finite heights");
        const auto parts = static_cast<std::ptrdiff_t>(parts_.size());
#pragma omp parallel for schedule(static) if (parts > 1)
        for (std::ptrdiff_t b = 0; b < parts; ++b) parts_[static_cast<std::size_t>(b)].through = model(static_cast<std::size_t>(b)).dm_plane_fields(command);
        command_ = command;
    }
    /// The command it was last linearised around (empty before the first `linearize`).
    [[nodiscard]] const Vector& command() const { return command_; }
    /// Rows of the response: the dark hole's pixels, as the Jacobian's rows.
    [[nodiscard]] Eigen::Index rows() const { return rows_; }
    /// The Jacobian's columns: the active actuators (command indices, DM by DM).
    [[nodiscard]] const std::vector<int>& actuators() const { return actuators_; }
    /// The length of a command (every actuator of every DM).
    [[nodiscard]] int actuator_count() const { return actuator_count_; }
    /// The first column of each DM's columns.
    [[nodiscard]] const std::vector<Eigen::Index>& dm_columns() const { return dm_columns_; }

    /// G·v: the change of the dark-hole field (normalised units) for heights `v` (m) of the active actuators.
    [[nodiscard]] ComplexVector times(const Vector& v) const {
        require_linearized("ModelResponse::times");
        detail::require_count<Eigen::Index>(v.size(), static_cast<Eigen::Index>(actuators_.size()), "ModelResponse::times heights",
                                            "heights (one per active actuator)");
        const std::vector<Image> surfaces = surfaces_of(v);  // physical surfaces: the same in every sub-band
        ComplexVector out(rows_);
        const auto parts = static_cast<std::ptrdiff_t>(parts_.size());
#pragma omp parallel for schedule(static) if (parts > 1)
        for (std::ptrdiff_t bi = 0; bi < parts; ++bi) {
            const auto b = static_cast<std::size_t>(bi);
            const Part& part = parts_[b];
            const OpticalModel<C>& m = model(b);
            const Field e = m.coronagraph().detector_field(m.surface_change_field(part.through, surfaces));
            const Complex factor = Complex(0.0, 4.0 * pi / m.wavelength_m()) * (m.field_scale() * part.scale);
            if (part.registration) {
                out.segment(offsets_[b], part.rows()) = factor * part.registration->resample(e);
            } else {
                for (std::size_t p = 0; p < part.pixels.size(); ++p) out(offsets_[b] + static_cast<Eigen::Index>(p)) = factor * e(part.pixels[p]);
            }
        }
        return out;
    }
    /// Re(Gᴴ·u): the transpose of `times` for the real inner product Re⟨·,·⟩, over the active actuators.
    [[nodiscard]] Vector adjoint_times(const ComplexVector& u) const {
        require_linearized("ModelResponse::adjoint_times");
        detail::require_count(u.size(), rows_, "ModelResponse::adjoint_times values", "values (one per row)");
        const auto parts = static_cast<std::ptrdiff_t>(parts_.size());
        std::vector<std::vector<Image>> maps(parts_.size());
#pragma omp parallel for schedule(static) if (parts > 1)
        for (std::ptrdiff_t bi = 0; bi < parts; ++bi) {
            const auto b = static_cast<std::size_t>(bi);
            const Part& part = parts_[b];
            const OpticalModel<C>& m = model(b);
            const Complex factor = std::conj(Complex(0.0, 4.0 * pi / m.wavelength_m()) * (m.field_scale() * part.scale));
            Field d;
            if (part.registration) {
                d = part.registration->resample_adjoint(factor * u.segment(offsets_[b], part.rows()));
            } else {
                d = Field::Zero(m.focal_grid().rows(), m.focal_grid().cols());
                for (std::size_t p = 0; p < part.pixels.size(); ++p) d(part.pixels[p]) = factor * u(offsets_[b] + static_cast<Eigen::Index>(p));
            }
            maps[b] = m.surface_change_adjoint(part.through, m.coronagraph().detector_field_adjoint(d));
        }
        // the surfaces are shared by the sub-bands: their maps add before the influence functions' transpose
        std::vector<Image> total = std::move(maps[0]);
        for (std::size_t b = 1; b < maps.size(); ++b)
            for (std::size_t i = 0; i < total.size(); ++i) total[i] += maps[b][i];
        const OpticalModel<C>& m = model(0);
        Vector out(static_cast<Eigen::Index>(actuators_.size()));
        for (std::size_t i = 0; i < m.dm_count(); ++i) {
            const Vector part = m.dm(i).active_surface_transpose(total[i]);
            out.segment(dm_columns_[i], part.size()) = part;
        }
        return out;
    }

private:
    struct Part {
        std::vector<Eigen::Index> pixels;
        std::optional<Registration> registration;
        double scale = 1.0;
        DmPlaneFields through;
        [[nodiscard]] Eigen::Index rows() const {
            return registration ? static_cast<Eigen::Index>(registration->dark_hole().count()) : static_cast<Eigen::Index>(pixels.size());
        }
    };

    [[nodiscard]] const OpticalModel<C>& model(std::size_t b) const { return band_ ? band_->sub_band_model(b) : *single_; }
    void require_linearized(std::string_view argument) const {
        detail::require(command_.size() == actuator_count_, argument, "a response linearised around a command (call linearize first)");
    }
    void set_columns(const OpticalModel<C>& m) {
        actuators_ = m.active_actuators();
        actuator_count_ = m.actuator_count();
        dm_columns_.clear();
        Eigen::Index column = 0;
        for (std::size_t i = 0; i < m.dm_count(); ++i) {
            dm_columns_.push_back(column);
            column += static_cast<Eigen::Index>(m.dm(i).active_actuators().size());
        }
        rows_ = 0;
        for (const Part& p : parts_) offsets_.push_back(rows_), rows_ += p.rows();
    }
    /// Each DM's surface for heights `v` of the active actuators.
    [[nodiscard]] std::vector<Image> surfaces_of(const Vector& v) const {
        const OpticalModel<C>& m = model(0);
        std::vector<Image> s;
        for (std::size_t i = 0; i < m.dm_count(); ++i)
            s.push_back(m.dm(i).active_surface(v.segment(dm_columns_[i], static_cast<Eigen::Index>(m.dm(i).active_actuators().size()))));
        return s;
    }

    const OpticalModel<C>* single_ = nullptr;
    const PolychromaticModel<C>* band_ = nullptr;
    std::vector<Part> parts_;
    std::vector<Eigen::Index> offsets_;
    Eigen::Index rows_ = 0;
    std::vector<int> actuators_;
    int actuator_count_ = 0;
    std::vector<Eigen::Index> dm_columns_;
    Vector command_;
};

/// How the adjoint controller solves for its step.
struct AdjointEfcOptions {
    /// The solve stops when the normal equations' residual (conjugate gradients) or the projected gradient
    /// (L-BFGS-B, in units where the step's cost at zero is 1) falls below this fraction of its value at zero.
    double tolerance = 1e-10;
    /// At most this many conjugate-gradient or L-BFGS-B iterations per step.
    int max_iterations = 2000;
};

/// What the last step of an `AdjointEfc` took.
struct AdjointSolve {
    /// s_max, the largest singular value of the weighted [Re G; Im G] over the usable pixels (Lanczos).
    double largest_singular_value = 0.0;
    /// Lanczos iterations spent on s_max.
    int lanczos_steps = 0;
    /// Conjugate-gradient iterations (the unbounded step's, then those on the heights the bounds leave free).
    int iterations = 0;
    /// L-BFGS-B's cost evaluations when the bounds bind (0 when the unbounded step stays inside them).
    int bounded_evaluations = 0;
    /// Products with G and with Gᴴ, each one propagation per sub-band.
    int products = 0;
    /// The normal equations' relative residual where conjugate gradients stopped.
    double relative_residual = 0.0;
};

/// EFC with Tikhonov regularisation from the model's adjoint: the step of `Efc<Tikhonov>` (same α, relative to the
/// largest singular value, same gain, pixel weights and DM weights) without forming G, linearised at the command it
/// corrects every time (`ModelResponse::linearize`), so it needs no Jacobian and no re-linearisation schedule. The
/// stroke and step limits (`EfcOptions`, each DM's own if set) are bounds of the minimisation, met exactly, where
/// `Efc` clips the heights and scales the whole step.
template <AdjointCoronagraph C>
class AdjointEfc {
public:
    /// The regularisation the loop's schedules set (always Tikhonov: the adjoint step has no modes to truncate).
    using regularization_type = Tikhonov;

    /// The controller on `response`, with Tikhonov α (relative to s_max), gain, limits and per-DM options, and the
    /// solver's tolerances; refuses options that do not fit the response.
    AdjointEfc(ModelResponse<C> response, Tikhonov regularization, EfcOptions options = {}, AdjointEfcOptions solver = {})
        : response_(std::move(response)), regularization_(regularization), options_(std::move(options)), solver_(solver) {
        (void)regularization.weights(Vector::Ones(1), 1);  // checks α
        detail::require_efc_options(options_);
        detail::require(options_.dms.empty() || options_.dms.size() == response_.dm_columns().size(), "EfcOptions dms",
                        "none or one entry per DM of the model (" + std::to_string(response_.dm_columns().size()) + ")", options_.dms.size());
        detail::require(options_.pixel_weights.size() == 0 || options_.pixel_weights.size() == response_.rows(), "EfcOptions pixel_weights",
                        "none or one weight per row (" + std::to_string(response_.rows()) + ")", options_.pixel_weights.size());
        detail::require(options_.pixel_weights.allFinite() && (options_.pixel_weights.array() > 0).all(), "EfcOptions pixel_weights",
                        "positive, finite weights");
        detail::require(std::isfinite(solver.tolerance) && solver.tolerance > 0 && solver.tolerance < 1, "AdjointEfcOptions tolerance",
                        "a fraction in (0, 1)", solver.tolerance);
        detail::require(solver.max_iterations >= 1, "AdjointEfcOptions max_iterations", "at least one iteration", solver.max_iterations);
        const auto columns = static_cast<Eigen::Index>(response_.actuators().size());
        column_weights_ = Vector::Ones(columns);
        step_limits_ = Vector::Constant(columns, options_.step_limit_m);
        stroke_limits_ = Vector::Constant(columns, options_.stroke_limit_m);
        for (std::size_t d = 0; d < options_.dms.size(); ++d) {
            const Eigen::Index first = response_.dm_columns()[d];
            const Eigen::Index end = d + 1 < response_.dm_columns().size() ? response_.dm_columns()[d + 1] : columns;
            column_weights_.segment(first, end - first).setConstant(options_.dms[d].weight);
            if (options_.dms[d].step_limit_m > 0) step_limits_.segment(first, end - first).setConstant(options_.dms[d].step_limit_m);
            if (options_.dms[d].stroke_limit_m > 0) stroke_limits_.segment(first, end - first).setConstant(options_.dms[d].stroke_limit_m);
        }
    }

    /// Changes α for the next steps (a relax-and-bump schedule).
    void set_regularization(Tikhonov regularization) {
        (void)regularization.weights(Vector::Ones(1), 1);
        regularization_ = regularization;
    }
    /// Changes the gain, in (0, 2].
    void set_gain(double gain) {
        detail::require(std::isfinite(gain) && gain > 0 && gain <= 2, "AdjointEfc gain", "a gain in (0, 2]", gain);
        options_.gain = gain;
    }
    /// Accepted for the loop's symmetry with `Efc`: the usable pixels come with each estimate.
    void use_pixels(const Eigen::Array<bool, Eigen::Dynamic, 1>& usable) {
        detail::require_count(usable.size(), response_.rows(), "AdjointEfc::use_pixels usable", "flags (one per row)");
    }

    /// The Tikhonov regularisation in use.
    [[nodiscard]] const Tikhonov& regularization() const { return regularization_; }
    /// Gain, limits, weights and per-DM options in use.
    [[nodiscard]] const EfcOptions& options() const { return options_; }
    /// The solver's tolerance and iteration budget.
    [[nodiscard]] const AdjointEfcOptions& solver_options() const { return solver_; }
    /// The model's response the steps are computed through.
    [[nodiscard]] const ModelResponse<C>& response() const { return response_; }
    /// What the last step took.
    [[nodiscard]] const AdjointSolve& last_solve() const { return last_; }

    /// The step Δa (active actuators, m) for `estimate` at `command`, the gain applied, before any bound: −g·(GᵣᵀGᵣ +
    /// (α·s_max)²)⁻¹·Gᵣᵀ·x in the weighted rows and columns, as `Efc<Tikhonov>::step` around the same command.
    [[nodiscard]] Vector step(const FieldEstimate& estimate, const Vector& command) {
        const Problem p = problem(estimate, command);
        return options_.gain * column_weights_.cwiseProduct(unbounded(p));
    }

    /// The new command: `command` plus the step on the active actuators. Without limits it is `step`; with them, g·y
    /// where y minimises the same cost over the y whose applied step g·y the limits allow (each actuator's |height| ≤
    /// its stroke limit, its |change| ≤ its step limit).
    [[nodiscard]] Correction correct(const FieldEstimate& estimate, const Vector& command) {
        const Problem p = problem(estimate, command);
        const auto columns = static_cast<Eigen::Index>(response_.actuators().size());
        Vector lower(columns), upper(columns), now(columns);
        bool bounded = false;
        for (Eigen::Index k = 0; k < columns; ++k) {
            now(k) = command(response_.actuators()[static_cast<std::size_t>(k)]);
            double lo = -std::numeric_limits<double>::infinity(), hi = std::numeric_limits<double>::infinity();
            if (stroke_limits_(k) > 0) lo = -stroke_limits_(k) - now(k), hi = stroke_limits_(k) - now(k);
            if (step_limits_(k) > 0) lo = std::max(lo, -step_limits_(k)), hi = std::min(hi, step_limits_(k));
            bounded = bounded || std::isfinite(lo) || std::isfinite(hi);
            // an actuator already past its stroke limit may only come back towards it
            if (lo > 0) lo = 0;
            if (hi < 0) hi = 0;
            lower(k) = lo / (options_.gain * column_weights_(k)), upper(k) = hi / (options_.gain * column_weights_(k));
        }
        Vector y = unbounded(p);
        if (bounded && ((y.array() < lower.array()) || (y.array() > upper.array())).any()) y = within(p, std::move(y), lower, upper);
        const Vector delta = options_.gain * column_weights_.cwiseProduct(y);
        Correction c{command, 0, p.usable.count()};
        for (Eigen::Index k = 0; k < columns; ++k) {
            double& a = c.command(response_.actuators()[static_cast<std::size_t>(k)]);
            a += delta(k);
            const double limit = stroke_limits_(k);
            if (limit > 0 && std::abs(a) >= limit * (1 - 1e-12)) {
                if (std::abs(a) > limit) a = std::copysign(limit, a);
                ++c.clipped;
            }
        }
        return c;
    }

private:
    /// The weighted problem at one linearisation: rows scaled by √w (0 off the usable pixels), the right-hand side
    /// Gᵣᵀ·x, s_max and the penalty (α·s_max)².
    struct Problem {
        Eigen::Array<bool, Eigen::Dynamic, 1> usable;
        Vector row_scale;
        ComplexVector x;
        Vector rhs;
        double smax = 0.0;
        double penalty = 0.0;
    };

    /// Gᵣ·y in the weighted rows and columns (complex rows: real parts and imaginary parts together).
    [[nodiscard]] ComplexVector forward(const Problem& p, const Vector& y) {
        ++last_.products;
        ComplexVector r = response_.times(column_weights_.cwiseProduct(y));
        return r.cwiseProduct(p.row_scale.template cast<Complex>());
    }
    /// Gᵣᵀ·z.
    [[nodiscard]] Vector backward(const Problem& p, const ComplexVector& z) {
        ++last_.products;
        return column_weights_.cwiseProduct(response_.adjoint_times(z.cwiseProduct(p.row_scale.template cast<Complex>())));
    }
    [[nodiscard]] Vector normal(const Problem& p, const Vector& y) { return backward(p, forward(p, y)); }

    [[nodiscard]] Problem problem(const FieldEstimate& estimate, const Vector& command) {
        detail::require_count<Eigen::Index>(command.size(), response_.actuator_count(), "AdjointEfc command", "heights (one per actuator)");
        detail::require(command.allFinite(), "AdjointEfc command", "finite heights");
        detail::require_count(estimate.field.size(), response_.rows(), "AdjointEfc estimate", "values (one per dark-hole pixel)");
        detail::require_count(estimate.valid.size(), response_.rows(), "AdjointEfc estimate", "flags (one per dark-hole pixel)");
        detail::require(estimate.valid.count() > 0, "AdjointEfc estimate", "at least one usable pixel");
        last_ = {};
        if (response_.command().size() != command.size() || response_.command() != command) response_.linearize(command);
        Problem p;
        p.usable = estimate.valid;
        p.row_scale = Vector::Zero(response_.rows());
        p.x = ComplexVector::Zero(response_.rows());
        for (Eigen::Index r = 0; r < response_.rows(); ++r)
            if (p.usable(r)) {
                detail::require(std::isfinite(estimate.field(r).real()) && std::isfinite(estimate.field(r).imag()), "AdjointEfc estimate",
                                "finite field values on usable pixels");
                p.row_scale(r) = options_.pixel_weights.size() > 0 ? std::sqrt(options_.pixel_weights(r)) : 1.0;
                p.x(r) = p.row_scale(r) * estimate.field(r);
            }
        p.rhs = backward(p, p.x);
        p.smax = largest_singular_value(p);
        detail::require(p.smax > 0, "AdjointEfc model", "a model with some response in the dark hole");
        last_.largest_singular_value = p.smax;
        p.penalty = std::pow(regularization_.alpha * p.smax, 2);
        return p;
    }

    /// s_max by Lanczos on GᵣᵀGᵣ with full re-orthogonalisation, from a fixed pseudo-random start: stopped when the
    /// top Ritz pair's residual is below 1e-8 of its value (the eigenvalue's error then near 1e-16), or when the top
    /// Ritz value, which only grows towards s_max², grew by less than 1e-13 in a step (a cluster of top singular
    /// values, two DMs over a band, keeps the residual up long after the value has settled).
    [[nodiscard]] double largest_singular_value(const Problem& p) {
        const Eigen::Index n = p.rhs.size();
        constexpr int most = 120;
        std::mt19937 random(20070101);
        std::normal_distribution<double> normal_dist;
        Eigen::MatrixXd q(n, most + 1);
        Vector start(n);
        for (Eigen::Index k = 0; k < n; ++k) start(k) = normal_dist(random);
        q.col(0) = start.normalized();
        std::vector<double> diagonal, off;
        double top = 0.0;
        for (int j = 0; j < most && j < n; ++j) {
            Vector w = normal(p, q.col(j));
            diagonal.push_back(q.col(j).dot(w));
            w -= q.leftCols(j + 1) * (q.leftCols(j + 1).transpose() * w);
            w -= q.leftCols(j + 1) * (q.leftCols(j + 1).transpose() * w);  // twice is enough (Kahan–Parlett)
            const double beta = w.norm();
            const auto m = static_cast<Eigen::Index>(diagonal.size());
            Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> t;
            t.computeFromTridiagonal(Eigen::Map<const Vector>(diagonal.data(), m), Eigen::Map<const Vector>(off.data(), m - 1),
                                     Eigen::ComputeEigenvectors);
            const double previous = top;
            top = t.eigenvalues()(m - 1);
            last_.lanczos_steps = j + 1;
            if (beta * std::abs(t.eigenvectors()(m - 1, m - 1)) <= 1e-8 * top || beta <= 1e-14 * top) break;
            if (j >= 4 && top - previous <= 1e-13 * top) break;
            off.push_back(beta);
            q.col(j + 1) = w / beta;
        }
        return std::sqrt(std::max(top, 0.0));
    }

    /// Conjugate gradients on A·y = b for the symmetric positive (semi-)definite `apply`, from y = 0, until the
    /// residual is below `target`; returns y and leaves the residual's norm in `residual`.
    template <class Apply>
    [[nodiscard]] Vector conjugate_gradients(Apply&& apply, const Vector& b, double target, double& residual) {
        Vector y = Vector::Zero(b.size()), r = b, d = r;
        double rr = r.squaredNorm();
        for (int k = 0; k < solver_.max_iterations && std::sqrt(rr) > target; ++k) {
            const Vector ad = apply(d);
            const double step = rr / d.dot(ad);
            y += step * d;
            r -= step * ad;
            const double next = r.squaredNorm();
            d = r + (next / rr) * d;
            rr = next;
            ++last_.iterations;
        }
        residual = std::sqrt(rr);
        return y;
    }

    /// The unbounded minimiser y (weighted columns) by conjugate gradients on (GᵣᵀGᵣ + (α·s_max)²)·y = −Gᵣᵀ·x.
    [[nodiscard]] Vector unbounded(const Problem& p) {
        double residual = 0;
        Vector y = conjugate_gradients([&](const Vector& d) { return Vector(normal(p, d) + p.penalty * d); }, -p.rhs,
                                       solver_.tolerance * p.rhs.norm(), residual);
        last_.relative_residual = p.rhs.norm() > 0 ? residual / p.rhs.norm() : 0.0;
        return y;
    }

    /// The minimiser over [lower, upper] by L-BFGS-B from `start` projected on the box, in units where the cost at
    /// zero is 1 and the columns are scaled by s_max (the Hessian's eigenvalues then in [α², 1 + α²]).
    [[nodiscard]] Vector within(const Problem& p, Vector start, const Vector& lower, const Vector& upper) {
        const double xnorm = p.x.norm();
        if (!(xnorm > 0)) return start.cwiseMax(lower).cwiseMin(upper);
        const double unit = xnorm / p.smax;  // y = unit·t
        const double scale = unit / xnorm, penalty = p.penalty * scale * scale;
        Vector best;
        double best_cost = std::numeric_limits<double>::infinity();
        const auto cost = [&](const Vector& t, Vector& gradient) {
            const ComplexVector residual = p.x / xnorm + scale * forward(p, t);
            gradient = 2.0 * (scale * backward(p, residual) + penalty * t);
            const double f = residual.squaredNorm() + penalty * t.squaredNorm();
            ++last_.bounded_evaluations;
            if (f < best_cost) best_cost = f, best = t;
            return f;
        };
        LBFGSpp::LBFGSBParam<double> param;
        param.epsilon = solver_.tolerance;
        param.epsilon_rel = 0.0;
        param.past = 0;  // stop on the projected gradient only
        param.max_iterations = solver_.max_iterations;
        param.max_linesearch = 50;
        LBFGSpp::LBFGSBSolver<double> lbfgsb(param);
        Vector t = (start / unit).cwiseMax(lower / unit).cwiseMin(upper / unit);
        double value = 0;
        try {
            lbfgsb.minimize(cost, t, value, lower / unit, upper / unit);
        } catch (const Error&) {
            throw;
        } catch (const std::exception&) {
            // LBFGS++ throws when a line search can no longer improve, at the precision floating point allows: the
            // best point it evaluated (always inside the box) is the answer
        }
        return polished(p, unit * best, lower, upper);
    }

    /// L-BFGS-B finds the bounds that bind; conjugate gradients on the other heights, those held, then solve the
    /// rest to the tolerance of the unbounded step (kept if it stays in the box and lowers the cost).
    [[nodiscard]] Vector polished(const Problem& p, Vector y, const Vector& lower, const Vector& upper) {
        const auto hessian = [&](const Vector& v) { Vector h = normal(p, v) + p.penalty * v; return h; };
        const auto cost = [&](const Vector& v) { return 0.5 * v.dot(hessian(v)) + p.rhs.dot(v); };
        const Vector gradient = hessian(y) + p.rhs;
        Eigen::Array<bool, Eigen::Dynamic, 1> held(y.size());
        for (Eigen::Index k = 0; k < y.size(); ++k) {
            const double near = 1e-12 * std::max(std::abs(lower(k)), std::abs(upper(k)));
            held(k) = (y(k) <= lower(k) + near && gradient(k) > 0) || (y(k) >= upper(k) - near && gradient(k) < 0);
            if (held(k)) y(k) = y(k) <= lower(k) + near ? lower(k) : upper(k);
        }
        const auto free_part = [&](Vector v) { return Vector(held.select(Vector::Zero(v.size()), v)); };
        double residual = 0;
        const Vector delta = conjugate_gradients([&](const Vector& d) { return free_part(hessian(d)); }, free_part(-(hessian(y) + p.rhs)),
                                                 solver_.tolerance * free_part(p.rhs).norm(), residual);
        const Vector candidate = y + delta;
        if ((candidate.array() >= lower.array()).all() && (candidate.array() <= upper.array()).all() && cost(candidate) <= cost(y)) return candidate;
        return y;
    }

    ModelResponse<C> response_;
    Tikhonov regularization_;
    EfcOptions options_;
    AdjointEfcOptions solver_;
    Vector column_weights_, step_limits_, stroke_limits_;
    AdjointSolve last_;
};

}  // namespace darkhole
