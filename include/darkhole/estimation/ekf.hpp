#pragma once
// Dark-hole maintenance by an extended Kalman filter (Pogorelyy & Kasdin 2019; Redmond et al. 2022; FALCO's
// `falco_est_ekf_maintenance`): the state is the field x_p = [Re E_p, Im E_p] at each dark-hole pixel at the
// controller's command, carried from one image to the next. Between two images it moves by the model's G·Δu for the
// controller's step plus the drift, the process noise Q_p = σ²·G_pᵀG_p of an actuator random walk of σ per image.
// Each image is taken with a small random dither d on the DM and measures y_p = |x_p + G_p·d|² with photon and read
// noise; the filter linearises it, H_p = 2·(x_p + G_p·d)ᵀ. The dither enters the measurement only, never the state,
// so the model's error on the dither's field is a measurement error of that image alone and does not accumulate.
// The pixels are filtered apart (each a 2 × 2 covariance), so a step costs two products with G and a few
// operations per pixel.

#include <Eigen/Dense>
#include <cmath>
#include <cstdint>
#include <optional>
#include <random>
#include <vector>

#include "darkhole/control/jacobian.hpp"
#include "darkhole/core/concepts.hpp"
#include "darkhole/core/random.hpp"
#include "darkhole/masks/dark_hole.hpp"
#include "darkhole/optics/aberrations.hpp"

namespace darkhole {

/// Tuning of the maintenance filter: the dither it applies, and the noise it expects.
struct EkfOptions {
    /// rms of the dither added to every active actuator for each image, metres (zero-mean, drawn anew per image).
    /// `dither_for_intensity` chooses it from the intensity the dither should add.
    double dither_m = 0.0;
    /// When positive, the dither follows the filter's uncertainty: its rms is the larger of `dither_m` and the one
    /// whose mean intensity is κ times the mean variance tr P_p of the field. The measurement |x + G·d|² is linear in
    /// the field's error only while |x + G·d|² is well above that variance; a dither of a few times it keeps the
    /// filter there when the loop has cancelled the field, at the smallest cost in science light.
    double dither_uncertainty = 0.0;
    /// Seed of the dither's random heights (each image's dither is reproducible from it and the image's step).
    std::uint64_t dither_seed = 11;
    /// The drift the filter expects, rms change of each actuator per image (metres per √image): its process noise.
    double drift_m_per_sqrt_image = 0.0;
    /// The model's relative error ε on each actuator's response (a Jacobian of the ideal model misses the bench's
    /// aberrations under each actuator; measure it as the misfit of a dither's field change). Taken as independent
    /// per actuator, it makes the controller's step Δu add ε²·Σ_j |G_pj|²·Δu_j² to pixel p's variance (shared by the
    /// real and imaginary parts), and the dither d add 2·ε²·Σ_j |G_pj|²·d_j²·|x_p + G_p·d|² to its image's. Written
    /// per actuator, not as ε·|G_p·Δu|, because a regularised step moves weakly sensed modes far: there the model's
    /// G·Δu is small and its error is not. 0: the model is exact.
    double model_error = 0.0;
    /// Photons in the off-axis PSF's peak per image (flux × exposure): with the read noise, the measurement noise
    /// var(y) = (E[|E|²]·N + r²)/N² in normalised intensity.
    double peak_photons = 0.0;
    /// Read noise, electrons rms.
    double read_noise_e = 0.0;
};

/// The filter's state: enough to go on after a stop as if it had not stopped.
struct EkfState {
    /// The field at `command`, per dark-hole pixel.
    ComplexVector field;
    /// Each pixel's covariance of [Re, Im]: columns var(Re), cov(Re, Im), var(Im).
    Eigen::MatrixX3d covariance;
    /// The controller's command of the last image (without its dither).
    Vector command;
    /// How many images the filter has used.
    long steps = 0;
};

namespace detail {

/// mean_p Σ_j |G_pj|²: the mean intensity a dither of 1 m rms per actuator adds over the rows of `g`.
inline double intensity_per_metre(const Eigen::MatrixXcd& g) { return g.cwiseAbs2().sum() / static_cast<double>(g.rows()); }

}  // namespace detail

/// The dither rms (metres per actuator) whose field adds `intensity` on average over the Jacobian's rows:
/// E|G·d|² = σ²·mean_p Σ_j |G_pj|².
inline double dither_for_intensity(const Jacobian& jacobian, double intensity) {
    detail::require(std::isfinite(intensity) && intensity > 0, "dither_for_intensity intensity", "a positive normalised intensity", intensity);
    detail::require(jacobian.matrix.size() > 0, "dither_for_intensity jacobian", "a Jacobian with rows and columns");
    return std::sqrt(intensity / detail::intensity_per_metre(jacobian.matrix));
}

/// Each dark-hole pixel's covariance of the field's change over one image while the entrance aberrations drift
/// (columns var(Re), cov(Re, Im), var(Im)): the mean over `samples` random steps of the model's field change at
/// `command`, each step a power-law screen of `wavefront_m` rms (metres of wavefront) in phase and `log_amplitude`
/// rms in log-amplitude over the pupil, PSD ∝ |f|^(−power_law), as `DriftOptions` draws them. The filter's process
/// noise for a drift its state does not move with (`EkfEstimator::add_process_noise`).
template <Coronagraph C>
Eigen::MatrixX3d aberration_process_noise(const OpticalModel<C>& model, const Region& dark_hole, const Vector& command, double wavefront_m,
                                          double log_amplitude, double power_law = 2.0, int samples = 16, std::uint64_t seed = 1) {
    detail::require(std::isfinite(wavefront_m) && wavefront_m >= 0 && std::isfinite(log_amplitude) && log_amplitude >= 0,
                    "aberration_process_noise drift", "non-negative rms steps of the wavefront (metres) and the log-amplitude");
    detail::require(samples >= 2 && samples <= 10000, "aberration_process_noise samples", "2 to 10000 random steps", samples);
    const std::vector<Eigen::Index> pixels = dark_hole.indices();
    Eigen::MatrixX3d q = Eigen::MatrixX3d::Zero(static_cast<Eigen::Index>(pixels.size()), 3);
    if (wavefront_m == 0 && log_amplitude == 0) return q;
    const PupilGrid& grid = model.pupil_grid();
    const Image pupil = (model.entrance_amplitude() > 0).template cast<double>();
    const Aberrations& base = model.aberrations();
    for (int k = 0; k < samples; ++k) {
        const auto k_seed = seed + 2 * static_cast<std::uint64_t>(k);
        const Image phase = phase_aberration(grid, pupil, wavefront_m, model.wavelength_m(), {.power_law = power_law, .seed = k_seed});
        const Image amplitude = amplitude_aberration(grid, pupil, log_amplitude, {.power_law = power_law, .seed = k_seed + 1});
        // the change of a small step, by central differences (second order in the step, so the step's own field)
        const auto field = [&](double sign) {
            return model.with_aberrations({.log_amplitude = base.log_amplitude + sign * amplitude, .phase = base.phase + sign * phase})
                .detector_field(command);
        };
        const Field change = 0.5 * (field(1.0) - field(-1.0));
        for (std::size_t p = 0; p < pixels.size(); ++p) {
            const Complex d = change(pixels[p]);
            q.row(static_cast<Eigen::Index>(p)) += Eigen::RowVector3d(d.real() * d.real(), d.real() * d.imag(), d.imag() * d.imag());
        }
    }
    return q / samples;
}

/// The extended Kalman filter of the dark-hole field, one image per estimate. It satisfies the estimator concept:
/// `estimate(instrument, command)` takes one image at `command` plus the next dither and returns the field at
/// `command` (without the dither), every pixel valid. Started from an estimate (`start`, e.g. pair-wise at the end of
/// digging); the Jacobian's rows are the dark hole's pixels in the images.
class EkfEstimator {
public:
    /// Its images are science frames (dithered): maintenance spends none on estimation.
    static constexpr bool images_are_science = true;

    /// A filter on the dark hole's pixels through `jacobian` (the model linearised at the loop's command), with the
    /// dither, noise and drift of `options`.
    EkfEstimator(Jacobian jacobian, const Region& dark_hole, EkfOptions options)
        : jacobian_(std::move(jacobian)), dark_hole_(dark_hole), options_(options) {
        detail::require(std::isfinite(options.dither_m) && options.dither_m >= 0 && options.dither_m < 1e-6, "EkfOptions dither_m",
                        "a dither of 0 to 1 µm rms, in metres", options.dither_m);
        detail::require(std::isfinite(options.drift_m_per_sqrt_image) && options.drift_m_per_sqrt_image >= 0 &&
                            options.drift_m_per_sqrt_image < 1e-6,
                        "EkfOptions drift_m_per_sqrt_image", "a drift of 0 to 1 µm per image, in metres", options.drift_m_per_sqrt_image);
        detail::require(std::isfinite(options.dither_uncertainty) && options.dither_uncertainty >= 0 && options.dither_uncertainty <= 1e4,
                        "EkfOptions dither_uncertainty", "a factor from 0 (off) to 1e4", options.dither_uncertainty);
        detail::require(std::isfinite(options.model_error) && options.model_error >= 0 && options.model_error <= 10, "EkfOptions model_error",
                        "a relative error from 0 to 10", options.model_error);
        detail::require(std::isfinite(options.peak_photons) && options.peak_photons > 0, "EkfOptions peak_photons",
                        "a positive photon count in the PSF peak per image (the filter needs its measurement noise)", options.peak_photons);
        detail::require(std::isfinite(options.read_noise_e) && options.read_noise_e >= 0, "EkfOptions read_noise_e",
                        "a non-negative read noise", options.read_noise_e);
        detail::require(!dark_hole.empty(), "EkfEstimator dark_hole", "a region with at least one pixel");
        detail::require(jacobian_.matrix.rows() == static_cast<Eigen::Index>(jacobian_.pixels.size()) && jacobian_.matrix.rows() > 0 &&
                            jacobian_.matrix.cols() == static_cast<Eigen::Index>(jacobian_.actuators.size()),
                        "EkfEstimator jacobian", "a Jacobian with one row per pixel and one column per active actuator");
        detail::require(jacobian_.matrix.allFinite(), "EkfEstimator jacobian", "finite entries");
        // Q_p = σ²·Σ_j [Re G_pj, Im G_pj]ᵀ[Re G_pj, Im G_pj]
        const double variance = options.drift_m_per_sqrt_image * options.drift_m_per_sqrt_image;
        const Eigen::MatrixXd re = jacobian_.matrix.real(), im = jacobian_.matrix.imag();
        process_.resize(rows(), 3);
        process_.col(0) = variance * re.rowwise().squaredNorm();
        process_.col(1) = variance * re.cwiseProduct(im).rowwise().sum();
        process_.col(2) = variance * im.rowwise().squaredNorm();
        jacobian_abs2_ = jacobian_.matrix.cwiseAbs2();
        intensity_per_metre_ = detail::intensity_per_metre(jacobian_.matrix);
        detail::require(intensity_per_metre_ > 0, "EkfEstimator jacobian", "a Jacobian the DM moves the field with (not all zero)");
    }

    /// The dark hole the filter estimates.
    [[nodiscard]] const Region& dark_hole() const { return dark_hole_; }
    /// The Jacobian of its measurement model.
    [[nodiscard]] const Jacobian& jacobian() const { return jacobian_; }
    /// Its dither, noise and drift.
    [[nodiscard]] const EkfOptions& options() const { return options_; }
    /// The number of dark-hole pixels it estimates.
    [[nodiscard]] Eigen::Index rows() const { return jacobian_.matrix.rows(); }
    /// Whether it has its first state (from a pair-wise estimate).
    [[nodiscard]] bool started() const { return state_.has_value(); }
    /// Its state; an error before the first.
    [[nodiscard]] const EkfState& state() const {
        detail::require(started(), "EkfEstimator state", "a started filter (start or restore first)");
        return *state_;
    }
    /// Each pixel's process noise per image: columns var(Re), cov(Re, Im), var(Im).
    [[nodiscard]] const Eigen::MatrixX3d& process_noise() const { return process_; }
    /// Adds a drift the actuators' walk does not describe to the process noise (e.g. `aberration_process_noise`):
    /// one row per dark-hole pixel, columns var(Re), cov(Re, Im), var(Im) per image.
    void add_process_noise(const Eigen::MatrixX3d& per_pixel) {
        detail::require(per_pixel.rows() == rows() && per_pixel.allFinite() && (per_pixel.col(0).array() >= 0).all() &&
                            (per_pixel.col(2).array() >= 0).all(),
                        "EkfEstimator::add_process_noise per_pixel", "finite covariances, one row per dark-hole pixel", per_pixel.rows());
        process_ += per_pixel;
    }

    /// Starts the filter from `estimate`, the field at `command`: each pixel's variance is `relative_variance` × (its
    /// |E|² plus the mean |E|² of the valid pixels), shared by the real and imaginary parts; a pixel the estimate
    /// left out starts at 0 with that mean as its variance.
    void start(const FieldEstimate& estimate, const Vector& command, double relative_variance = 1.0) {
        detail::require_count<Eigen::Index>(estimate.field.size(), rows(), "EkfEstimator::start estimate", "values (one per dark-hole pixel)");
        detail::require_count<Eigen::Index>(estimate.valid.size(), rows(), "EkfEstimator::start estimate", "valid flags (one per pixel)");
        detail::require(std::isfinite(relative_variance) && relative_variance > 0, "EkfEstimator::start relative_variance",
                        "a positive fraction of the intensity", relative_variance);
        require_command(command, "EkfEstimator::start command");
        double mean = 0;
        for (Eigen::Index p = 0; p < rows(); ++p)
            if (estimate.valid(p)) {
                detail::require(std::isfinite(estimate.field(p).real()) && std::isfinite(estimate.field(p).imag()), "EkfEstimator::start estimate",
                                "finite values at the valid pixels");
                mean += std::norm(estimate.field(p));
            }
        detail::require(estimate.valid_count() > 0, "EkfEstimator::start estimate", "at least one valid pixel");
        mean /= static_cast<double>(estimate.valid_count());
        EkfState s;
        s.field = ComplexVector::Zero(rows());
        s.covariance = Eigen::MatrixX3d::Zero(rows(), 3);
        for (Eigen::Index p = 0; p < rows(); ++p) {
            if (estimate.valid(p)) s.field(p) = estimate.field(p);
            const double variance = 0.5 * relative_variance * (std::norm(s.field(p)) + std::max(mean, 1e-300));
            s.covariance(p, 0) = s.covariance(p, 2) = variance;
        }
        s.command = command;
        state_ = std::move(s);
    }
    /// Puts back a state `state()` returned (a resumed run).
    void restore(EkfState s) {
        detail::require(s.field.size() == rows() && s.covariance.rows() == rows() && s.field.allFinite() && s.covariance.allFinite(),
                        "EkfEstimator::restore state", "a finite field and covariance, one row per dark-hole pixel");
        require_command(s.command, "EkfEstimator::restore state command");
        detail::require(s.steps >= 0, "EkfEstimator::restore state steps", "a non-negative count", s.steps);
        state_ = std::move(s);
    }

    /// The dither rms of the next image (metres per active actuator).
    [[nodiscard]] double dither_rms() const {
        double rms = options_.dither_m;
        if (options_.dither_uncertainty > 0 && state_) {
            const double variance = (state_->covariance.col(0) + state_->covariance.col(2)).mean();
            rms = std::max(rms, std::sqrt(options_.dither_uncertainty * variance / intensity_per_metre_));
        }
        return rms;
    }
    /// The dither of image `step` (1-based) at rms `rms`: zero-mean, on each active actuator, 0 elsewhere.
    [[nodiscard]] Vector dither(long step, double rms) const {
        Vector d = Vector::Zero(jacobian_.actuator_count);
        if (rms == 0) return d;
        std::mt19937_64 engine = detail::seeded_engine(options_.dither_seed, static_cast<std::uint64_t>(step), {0x64697468u});
        std::normal_distribution<double> normal(0.0, 1.0);
        for (int a : jacobian_.actuators) d(a) = rms * normal(engine);
        return d;
    }
    /// The dither of image `step`: random heights of the current rms on the active actuators, reproducible from
    /// `dither_seed`.
    [[nodiscard]] Vector dither(long step) const { return dither(step, dither_rms()); }

    /// The filter's prediction to `command` (the state moved by G·Δu, the covariance grown by the drift's and the
    /// model's noise) and its update by `image`, taken at `command` plus `dither`. Returns the field at `command`.
    const ComplexVector& update(const Image& image, const Vector& command, const Vector& dither) {
        EkfState& s = *state_;
        const double e2 = options_.model_error * options_.model_error;
        const Vector step = command - s.command;
        s.field += field_change(step);
        s.covariance += process_;
        if (e2 > 0) {
            const Eigen::VectorXd model = 0.5 * e2 * response_variance(step);
            s.covariance.col(0) += model;
            s.covariance.col(2) += model;
        }
        const ComplexVector dithered = field_change(dither);
        const Eigen::VectorXd dither_variance = e2 > 0 ? Eigen::VectorXd(2 * e2 * response_variance(dither)) : Eigen::VectorXd::Zero(rows());
        const double n = options_.peak_photons, read = options_.read_noise_e / n;
        for (Eigen::Index p = 0; p < rows(); ++p) {
            const double y = image(jacobian_.pixels[static_cast<std::size_t>(p)]);
            if (!std::isfinite(y)) continue;  // a bad pixel: the prediction stands
            const Complex z = s.field(p) + dithered(p);
            const double zr = z.real(), zi = z.imag();
            double prr = s.covariance(p, 0), pri = s.covariance(p, 1), pii = s.covariance(p, 2);
            // second order: E|z|² = |ẑ|² + tr P, and |e|² adds 2·tr(P²) to the variance (Gaussian error e)
            const double predicted = zr * zr + zi * zi + prr + pii;
            const double noise = predicted / n + read * read + dither_variance(p) * (zr * zr + zi * zi) +
                                 2 * (prr * prr + 2 * pri * pri + pii * pii);
            // H = [2zr, 2zi]; P·Hᵀ, S = H·P·Hᵀ + R, K = P·Hᵀ/S
            const double phr = 2 * (prr * zr + pri * zi), phi = 2 * (pri * zr + pii * zi);
            const double innovation_variance = 2 * (zr * phr + zi * phi) + noise;
            if (!(innovation_variance > 0)) continue;  // nothing known and nothing measured: the prediction stands
            const double kr = phr / innovation_variance, ki = phi / innovation_variance;
            const double innovation = y - predicted;
            s.field(p) += Complex(kr * innovation, ki * innovation);
            // P − K·S·Kᵀ, symmetric by construction
            prr -= kr * kr * innovation_variance, pri -= kr * ki * innovation_variance, pii -= ki * ki * innovation_variance;
            s.covariance.row(p) << prr, pri, pii;
        }
        s.command = command;
        ++s.steps;
        return s.field;
    }

    /// Takes the next image at `command` plus the next dither, updates the filter, and returns the field at `command`.
    template <Instrument I>
    [[nodiscard]] FieldEstimate estimate(I& instrument, const Vector& command) {
        detail::require(started(), "EkfEstimator", "a started filter (start it from an estimate, or restore a state)");
        require_command(command, "EkfEstimator command");
        const Vector d = dither(state_->steps + 1);
        const Vector applied = command + d;
        Image image = instrument.image(applied);
        detail::require(image.size() > 0 && image.rows() == dark_hole_.map().rows() && image.cols() == dark_hole_.map().cols(),
                        "EkfEstimator instrument", "images on the dark hole's grid");
        FieldEstimate e;
        e.field = update(image, command, d);
        e.valid = Eigen::Array<bool, Eigen::Dynamic, 1>::Constant(rows(), true);
        e.images.push_back(std::move(image));
        e.commands.push_back(applied);
        return e;
    }

private:
    /// G·Δu over the active actuators.
    [[nodiscard]] ComplexVector field_change(const Vector& delta) const {
        Vector active(static_cast<Eigen::Index>(jacobian_.actuators.size()));
        for (std::size_t j = 0; j < jacobian_.actuators.size(); ++j) active(static_cast<Eigen::Index>(j)) = delta(jacobian_.actuators[j]);
        return jacobian_.matrix * active.cast<Complex>();
    }
    /// Σ_j |G_pj|²·Δu_j² per row, over the active actuators.
    [[nodiscard]] Eigen::VectorXd response_variance(const Vector& delta) const {
        Vector squared(static_cast<Eigen::Index>(jacobian_.actuators.size()));
        for (std::size_t j = 0; j < jacobian_.actuators.size(); ++j) squared(static_cast<Eigen::Index>(j)) = delta(jacobian_.actuators[j]) * delta(jacobian_.actuators[j]);
        return jacobian_abs2_ * squared;
    }
    void require_command(const Vector& command, const char* argument) const {
        detail::require_count<Eigen::Index>(command.size(), jacobian_.actuator_count, argument, "heights (one per actuator)");
        detail::require(command.allFinite(), argument, "finite heights");
    }

    Jacobian jacobian_;
    Region dark_hole_;
    EkfOptions options_;
    Eigen::MatrixX3d process_;
    Eigen::MatrixXd jacobian_abs2_;     // |G_pj|²
    double intensity_per_metre_ = 0.0;  // mean over the rows of Σ_j |G_pj|²
    std::optional<EkfState> state_;
};

}  // namespace darkhole
