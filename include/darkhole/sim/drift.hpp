#pragma once
// Drift of a simulated bench: the DM's actuators walk at random (Brownian drift of their heights), and so do the
// entrance aberrations (phase and log-amplitude), one step before each image. The step of image n is drawn from a
// generator seeded by (seed, n), so the drift after n images is a function of the seed and n alone: a resumed run,
// which knows n, drifts the same way as one that never stopped.
//
// Each aberration step is a random screen with a power spectral density ∝ |f|^(−power_law) (up to the pupil
// sampling's Nyquist frequency, by `PhaseScreens`), scaled to the step's rms over the pupil: with the default
// exponent 2, the spectrum of the paper's aberrations (sphere::paper_aberrations), so the optics drift as they were
// polished, their low orders most.

#include <cmath>
#include <cstdint>
#include <optional>
#include <random>

#include "darkhole/core/error.hpp"
#include "darkhole/core/grid.hpp"
#include "darkhole/core/random.hpp"
#include "darkhole/core/types.hpp"
#include "darkhole/masks/shapes.hpp"
#include "darkhole/optics/aberrations.hpp"
#include "darkhole/sim/ao_residuals.hpp"

namespace darkhole {

/// A random walk of every actuator's height and of the entrance aberrations, stepped once per image; all zero = no
/// drift. For a rate per √second, multiply each by √(exposure in seconds).
struct DriftOptions {
    /// rms change of each actuator's height per image, metres: after n images each height has moved by this × √n rms.
    double actuator_m_per_sqrt_image = 0.0;
    /// Seed of the random walks.
    std::uint64_t seed = 7;
    /// rms change of the entrance wavefront over the pupil per image, metres (the phase at the model's wavelength is
    /// 2π/λ times it).
    double wavefront_m_per_sqrt_image = 0.0;
    /// rms change of the entrance log-amplitude over the pupil per image (1e-4: 0.01 %).
    double log_amplitude_per_sqrt_image = 0.0;
    /// The aberration steps' spatial PSD ∝ |f|^(−power_law).
    double power_law = 2.0;

    /// Whether the entrance aberrations drift.
    [[nodiscard]] bool aberrations_drift() const { return wavefront_m_per_sqrt_image > 0 || log_amplitude_per_sqrt_image > 0; }
};

namespace detail {

inline void require_drift_options(const DriftOptions& o) {
    require(std::isfinite(o.actuator_m_per_sqrt_image) && o.actuator_m_per_sqrt_image >= 0 && o.actuator_m_per_sqrt_image < 1e-3,
            "DriftOptions actuator_m_per_sqrt_image", "a drift of 0 to 1 mm per image, in metres", o.actuator_m_per_sqrt_image);
    require(std::isfinite(o.wavefront_m_per_sqrt_image) && o.wavefront_m_per_sqrt_image >= 0 && o.wavefront_m_per_sqrt_image < 1e-3,
            "DriftOptions wavefront_m_per_sqrt_image", "a drift of 0 to 1 mm rms per image, in metres", o.wavefront_m_per_sqrt_image);
    require(std::isfinite(o.log_amplitude_per_sqrt_image) && o.log_amplitude_per_sqrt_image >= 0 && o.log_amplitude_per_sqrt_image < 1,
            "DriftOptions log_amplitude_per_sqrt_image", "a drift of 0 to 1 rms per image", o.log_amplitude_per_sqrt_image);
    require(std::isfinite(o.power_law) && o.power_law >= 0 && o.power_law <= 10, "DriftOptions power_law", "an exponent from 0 to 10", o.power_law);
}

}  // namespace detail

/// The heights the actuators have drifted by after a number of images.
class ActuatorDrift {
public:
    /// No drift: no actuators, nothing stepped.
    ActuatorDrift() = default;
    /// A walk of `actuators` heights with `options`'s rate.
    ActuatorDrift(DriftOptions options, Eigen::Index actuators) : options_(options), heights_(Vector::Zero(actuators)) {
        detail::require_drift_options(options);
    }

    /// Whether the actuators drift.
    [[nodiscard]] bool drifts() const { return options_.actuator_m_per_sqrt_image > 0; }
    /// The drift's rates and seed.
    [[nodiscard]] const DriftOptions& options() const { return options_; }
    /// The drift after the images counted so far.
    [[nodiscard]] const Vector& heights() const { return heights_; }
    /// Images stepped so far.
    [[nodiscard]] long images() const { return images_; }

    /// The drift after `images` images: the next steps added, or (going back, for a resumed run) all of them again.
    const Vector& at(long images) {
        detail::require(images >= 0, "ActuatorDrift images", "a non-negative count", images);
        if (!drifts()) return heights_;
        if (images < images_) heights_.setZero(), images_ = 0;
        for (; images_ < images; ++images_) add_step(images_ + 1);
        return heights_;
    }

private:
    void add_step(long image) {
        std::mt19937_64 engine = detail::seeded_engine(options_.seed, static_cast<std::uint64_t>(image), {0x64726674u});
        std::normal_distribution<double> normal(0.0, options_.actuator_m_per_sqrt_image);
        for (Eigen::Index a = 0; a < heights_.size(); ++a) heights_(a) += normal(engine);
    }

    DriftOptions options_;
    Vector heights_;
    long images_ = 0;
};

/// The phase and log-amplitude the entrance aberrations have drifted by after a number of images, on a pupil grid.
class AberrationDrift {
public:
    /// `pupil` weighs the steps' rms (its transmission); the phase is in radians at `wavelength_m`.
    AberrationDrift(DriftOptions options, const PupilGrid& grid, const Image& pupil, double wavelength_m)
        : options_(options), weights_(transmission_map(pupil, grid, "AberrationDrift pupil")), wavelength_m_(wavelength_m) {
        detail::require_drift_options(options);
        detail::require(std::isfinite(wavelength_m) && wavelength_m > 0, "AberrationDrift wavelength_m", "a positive wavelength in metres", wavelength_m);
        detail::require(weights_.sum() > 0, "AberrationDrift pupil", "a pupil with some transmission");
        drift_ = {.log_amplitude = Image::Zero(grid.size(), grid.size()), .phase = Image::Zero(grid.size(), grid.size())};
        if (options.aberrations_drift()) {
            const double p = options.power_law;
            // any scale: each step is normalised to its rms below
            screens_.emplace(grid, [p](double fx, double fy) { return std::pow(std::hypot(fx, fy), -p); }, options.seed);
        }
    }

    /// Whether the aberrations drift.
    [[nodiscard]] bool drifts() const { return options_.aberrations_drift(); }
    /// The drift after the images counted so far.
    [[nodiscard]] const Aberrations& maps() const { return drift_; }
    /// Images stepped so far.
    [[nodiscard]] long images() const { return images_; }

    /// The drift after `images` images: the next steps added, or (going back, for a resumed run) all of them again.
    const Aberrations& at(long images) {
        detail::require(images >= 0, "AberrationDrift images", "a non-negative count", images);
        if (!drifts()) return drift_;
        if (images < images_) drift_.phase.setZero(), drift_.log_amplitude.setZero(), images_ = 0;
        for (; images_ < images; ++images_) {
            // one draw per image: its real part steps the phase, its imaginary part (independent) the log-amplitude
            const Field pair = screens_->draw(static_cast<std::uint64_t>(images_ + 1));
            drift_.phase += (2 * pi / wavelength_m_ * options_.wavefront_m_per_sqrt_image) * unit_rms(pair.real());
            drift_.log_amplitude += options_.log_amplitude_per_sqrt_image * unit_rms(pair.imag());
        }
        return drift_;
    }

private:
    /// `screen` less its mean over the pupil, scaled to unit rms there.
    [[nodiscard]] Image unit_rms(Image screen) const {
        const double weight = weights_.sum();
        screen -= (weights_ * screen).sum() / weight;
        return screen / std::sqrt((weights_ * screen.square()).sum() / weight);
    }

    DriftOptions options_;
    Image weights_;
    double wavelength_m_;
    std::optional<PhaseScreens> screens_;
    Aberrations drift_;
    long images_ = 0;
};

/// The drifts of a simulated bench after the images it has taken, and the bench as it is now: the instruments'
/// shared part. `Model` is the truth's type (an `OpticalModel`, or a `PolychromaticModel` whose aberrations are
/// given at its reference wavelength); `reference` gives the DM, the pupil and that wavelength.
template <class Model>
class BenchDrift {
public:
    template <class Reference>
    /// The drift of the actuators and of the aberrations, from `reference` (its DM, pupil and wavelength).
    BenchDrift(DriftOptions options, const Reference& reference)
        : actuators_(options, reference.actuator_count()),
          aberrations_(options, reference.pupil_grid(), Image((reference.entrance_amplitude() > 0).template cast<double>()), reference.wavelength_m()) {}

    /// The heights the actuators have drifted by, and the maps the aberrations have drifted by.
    [[nodiscard]] const Vector& heights() const { return actuators_.heights(); }
    /// The drifted aberrations.
    [[nodiscard]] const Aberrations& maps() const { return aberrations_.maps(); }

    /// The drifts after `images` images. When the aberrations drift, the bench of now is `rebuild(base + drift)`, the
    /// truth with aberrations `base` plus the maps' drift.
    template <class Rebuild>
    void at(long images, const Aberrations& base, Rebuild&& rebuild) {
        actuators_.at(images);
        if (!aberrations_.drifts() || aberrations_.images() == images) return;
        const Aberrations& d = aberrations_.at(images);
        current_.emplace(rebuild(Aberrations{.log_amplitude = base.log_amplitude + d.log_amplitude, .phase = base.phase + d.phase}));
    }
    /// The bench as it is now: `truth` with the aberrations' drift so far.
    [[nodiscard]] const Model& now(const Model& truth) const { return current_ ? *current_ : truth; }
    /// `command` plus the actuators' drift so far (`argument` names it if its length is wrong).
    [[nodiscard]] Vector drifted(const Vector& command, const char* argument) const {
        if (!actuators_.drifts()) return command;
        detail::require_count<Eigen::Index>(command.size(), actuators_.heights().size(), argument, "heights (one per actuator)");
        return command + actuators_.heights();
    }

private:
    ActuatorDrift actuators_;
    AberrationDrift aberrations_;
    std::optional<Model> current_;  // the truth with the aberrations' drift so far, when they drift
};

}  // namespace darkhole
