#pragma once
// A band of wavelengths: the sub-bands a controller works in, the wavelengths a simulation integrates in each, and
// the source spectrum's weights. A one-wavelength band is monochromatic light, the model's original case.

#include <cmath>
#include <functional>
#include <string>
#include <vector>

#include "darkhole/core/error.hpp"

namespace darkhole {

/// A wavelength of a band and its weight in the source's spectrum (photons in the slice of the band it stands for).
struct SpectralSample {
    /// The wavelength, m.
    double wavelength_m = 0.0;
    /// Its weight in the source's spectrum.
    double weight = 1.0;
};

/// A sub-band: the wavelength the controller models it at, and the wavelengths (with weights) it integrates.
struct SubBand {
    /// The wavelength the controller models the sub-band at, m.
    double center_m = 0.0;
    /// The wavelengths it integrates, with their weights.
    std::vector<SpectralSample> samples;

    /// The sub-band's share of the band's light (its samples' weights summed).
    [[nodiscard]] double weight() const {
        double w = 0;
        for (const SpectralSample& s : samples) w += s.weight;
        return w;
    }
};

/// Sub-bands in order of wavelength, with sample weights normalised so that the whole band sums to 1.
/// Immutable after construction.
class Band {
public:
    /// Light of one wavelength.
    static Band monochromatic(double wavelength_m) { return Band({{wavelength_m, {{wavelength_m, 1.0}}}}); }

    /// [center·(1 − width/2), center·(1 + width/2)] split into `sub_bands` equal slices, each sampled at the centres
    /// of `samples_per_sub_band` equal slices (the midpoint rule), weighted by `spectrum(λ)` (a flat spectrum if
    /// empty: equal photons per unit wavelength). A sub-band is modelled at its middle wavelength.
    static Band uniform(double center_m, double fractional_width, int sub_bands = 1, int samples_per_sub_band = 1,
                        const std::function<double(double wavelength_m)>& spectrum = {}) {
        detail::require(std::isfinite(center_m) && center_m > 0, "Band center_m", "a positive wavelength in metres", center_m);
        detail::require(std::isfinite(fractional_width) && fractional_width >= 0 && fractional_width < 1.5, "Band fractional_width",
                        "a width in [0, 1.5) of the centre wavelength", fractional_width);
        detail::require(sub_bands >= 1 && sub_bands <= 1000, "Band sub_bands", "1 to 1000 sub-bands", sub_bands);
        detail::require(samples_per_sub_band >= 1 && samples_per_sub_band <= 1000, "Band samples_per_sub_band",
                        "1 to 1000 wavelengths per sub-band", samples_per_sub_band);
        const double first = center_m * (1 - fractional_width / 2), width = center_m * fractional_width / sub_bands;
        std::vector<SubBand> out;
        for (int b = 0; b < sub_bands; ++b) {
            SubBand sub{first + (b + 0.5) * width, {}};
            for (int s = 0; s < samples_per_sub_band; ++s) {
                const double wavelength = first + b * width + (s + 0.5) * width / samples_per_sub_band;
                sub.samples.push_back({wavelength, spectrum ? spectrum(wavelength) : 1.0});
            }
            out.push_back(std::move(sub));
        }
        return Band(std::move(out));
    }

    /// [center·(1 − width/2), center·(1 + width/2)] split into `sub_bands` equal sub-bands and sampled at the centres
    /// of `wavelengths` equal slices (the midpoint rule over the whole band), each wavelength in the sub-band it falls
    /// in, weighted by `spectrum(λ)` (flat if empty). Needs `wavelengths` ≥ `sub_bands`, so that every sub-band holds
    /// one; when `wavelengths` is not a multiple of `sub_bands` the sub-bands hold unequal counts and their light
    /// (their weights) follows the samples they hold. A sub-band is modelled at its light's mean wavelength (its
    /// camera's effective wavelength), which lies off its middle when its samples do not sit evenly about it.
    static Band with_wavelengths(double center_m, double fractional_width, int sub_bands, int wavelengths,
                                 const std::function<double(double wavelength_m)>& spectrum = {}) {
        detail::require(sub_bands >= 1 && sub_bands <= 1000, "Band sub_bands", "1 to 1000 sub-bands", sub_bands);
        detail::require(wavelengths >= sub_bands && wavelengths <= 100000, "Band wavelengths",
                        "at least one wavelength per sub-band (" + std::to_string(sub_bands) + ") and at most 100000", wavelengths);
        const Band slices = uniform(center_m, fractional_width, 1, wavelengths, spectrum);
        std::vector<SubBand> out;
        const double first = center_m * (1 - fractional_width / 2), width = center_m * fractional_width / sub_bands;
        for (int b = 0; b < sub_bands; ++b) out.push_back({first + (b + 0.5) * width, {}});
        for (const SpectralSample& sample : slices.sub_bands().front().samples) {
            // slice k's centre is at (k + ½)/N of the band: sub-band ⌊(k + ½)·S/N⌋, in integers so no edge is rounded away
            const auto k = static_cast<long>(&sample - slices.sub_bands().front().samples.data());
            out[static_cast<std::size_t>((2 * k + 1) * sub_bands / (2L * wavelengths))].samples.push_back(sample);
        }
        for (SubBand& sub : out) {
            const double light = sub.weight();
            if (light == 0) continue;  // the constructor names the sub-band without light
            double moment = 0;
            for (const SpectralSample& s : sub.samples) moment += s.weight * s.wavelength_m;
            const double mean = sub.samples.size() == 1 ? sub.samples.front().wavelength_m : moment / light;
            // samples even about the middle keep the middle itself, not a rounding of it
            if (std::abs(mean - sub.center_m) > 1e-12 * sub.center_m) sub.center_m = mean;
        }
        return Band(std::move(out));
    }

    /// Sub-bands as given; the weights are normalised to sum to 1 over the band.
    explicit Band(std::vector<SubBand> sub_bands) : sub_bands_(std::move(sub_bands)) {
        detail::require(!sub_bands_.empty(), "Band sub_bands", "at least one sub-band");
        double total = 0, previous = 0;
        for (std::size_t b = 0; b < sub_bands_.size(); ++b) {
            const SubBand& sub = sub_bands_[b];
            const std::string name = "Band sub-band " + std::to_string(b);
            detail::require(std::isfinite(sub.center_m) && sub.center_m > 0, name + " center_m", "a positive wavelength in metres", sub.center_m);
            detail::require(!sub.samples.empty(), name + " samples", "at least one wavelength");
            for (const SpectralSample& s : sub.samples) {
                detail::require(std::isfinite(s.wavelength_m) && s.wavelength_m > previous, name + " wavelength_m",
                                "positive wavelengths in increasing order over the band", s.wavelength_m);
                detail::require(std::isfinite(s.weight) && s.weight >= 0 && s.weight <= 1e300, name + " weight",
                                "a non-negative finite weight", s.weight);
                previous = s.wavelength_m;
                total += s.weight;
            }
            detail::require(sub.weight() > 0, name + " weights", "some light in every sub-band (a positive weight)");
        }
        for (SubBand& sub : sub_bands_)
            for (SpectralSample& s : sub.samples) s.weight /= total;
    }

    /// The sub-bands, shortest wavelength first.
    [[nodiscard]] const std::vector<SubBand>& sub_bands() const { return sub_bands_; }
    /// The weighted mean wavelength of the band.
    [[nodiscard]] double mean_wavelength_m() const {
        double mean = 0;
        for (const SubBand& sub : sub_bands_)
            for (const SpectralSample& s : sub.samples) mean += s.weight * s.wavelength_m;
        return mean;
    }
    /// Wavelengths in the whole band.
    [[nodiscard]] std::size_t sample_count() const {
        std::size_t n = 0;
        for (const SubBand& sub : sub_bands_) n += sub.samples.size();
        return n;
    }

private:
    std::vector<SubBand> sub_bands_;
};

/// The weights of a band's sub-bands in control: `weights` if given (one per sub-band, non-negative, some
/// positive), else each sub-band's share of the band's light; normalised to sum to 1.
inline std::vector<double> sub_band_weights(const Band& band, std::vector<double> weights = {}) {
    const std::size_t n = band.sub_bands().size();
    if (weights.empty())
        for (const SubBand& sub : band.sub_bands()) weights.push_back(sub.weight());
    detail::require_count(weights.size(), n, "sub-band weights", "weights (one per sub-band)");
    double total = 0;
    for (const double w : weights) {
        detail::require(std::isfinite(w) && w >= 0 && w <= 1e300, "sub-band weights", "non-negative finite weights", w);
        total += w;
    }
    detail::require(total > 0, "sub-band weights", "at least one positive weight");
    for (double& w : weights) w /= total;
    return weights;
}

}  // namespace darkhole
