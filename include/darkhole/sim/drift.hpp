#pragma once
// Drift of a simulated bench: the DM's actuators walk at random (Brownian drift of their heights), one step before
// each image. The step of image n is drawn from a generator seeded by (seed, n), so the drift after n images is a
// function of the seed and n alone: a resumed run, which knows n, drifts the same way as one that never stopped.

#include <cmath>
#include <cstdint>
#include <random>

#include "darkhole/core/error.hpp"
#include "darkhole/core/random.hpp"
#include "darkhole/core/types.hpp"

namespace darkhole {

/// A random walk of every actuator's height, stepped once per image; all zero = no drift.
struct DriftOptions {
    /// rms change of each actuator's height per image, metres: after n images each height has moved by this × √n
    /// rms. For a rate per √second, multiply by √(exposure in seconds).
    double actuator_m_per_sqrt_image = 0.0;
    std::uint64_t seed = 7;
};

/// The heights the actuators have drifted by after a number of images.
class ActuatorDrift {
public:
    ActuatorDrift() = default;
    ActuatorDrift(DriftOptions options, Eigen::Index actuators) : options_(options), heights_(Vector::Zero(actuators)) {
        detail::require(std::isfinite(options.actuator_m_per_sqrt_image) && options.actuator_m_per_sqrt_image >= 0 &&
                            options.actuator_m_per_sqrt_image < 1e-3,
                        "DriftOptions actuator_m_per_sqrt_image", "a drift of 0 to 1 mm per image, in metres",
                        options.actuator_m_per_sqrt_image);
    }

    [[nodiscard]] bool drifts() const { return options_.actuator_m_per_sqrt_image > 0; }
    [[nodiscard]] const DriftOptions& options() const { return options_; }
    /// The drift after the images counted so far.
    [[nodiscard]] const Vector& heights() const { return heights_; }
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

}  // namespace darkhole
