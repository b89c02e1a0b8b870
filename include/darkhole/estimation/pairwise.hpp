#pragma once
// Pair-wise probing (Give'on et al. 2011; Potier et al. 2020, Sect. 3.1): for probes ±ψ_m the difference
// images are I⁺ − I⁻ = 4·[Re P_m, Im P_m]·[Re E; Im E] per pixel, P_m the probe's field; k ≥ 2 probes give
// D = 4·M·x, solved per pixel with the pseudo-inverse x = ¼·M†·D.

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>
#include <optional>
#include <vector>

#include "darkhole/core/concepts.hpp"
#include "darkhole/masks/dark_hole.hpp"
#include "darkhole/optics/optical_model.hpp"
#include "darkhole/optics/registration.hpp"

namespace darkhole {

/// Probe heights that follow the dark hole's intensity (the rule of FALCO and Asterix): before each estimate the
/// loop tells the estimator the dark hole's latest mean normalised intensity Ī, and every probe is scaled by s, the
/// same for all, so that its model intensity in the dark hole is about √(Ī·`reference`): s = √(√(Ī·reference)/I₀)
/// with I₀ the probes' mean model intensity at their given heights (at the flat DM, once), clamped to
/// [`min_scale`, `max_scale`]. Probes then shrink as the dark hole deepens, which keeps their even part and the
/// model's error on it small against the field they measure.
struct AdaptiveProbes {
    /// Probes follow the dark hole's intensity (off: the heights given).
    bool enabled = false;
    /// The intensity scale `reference` in √(Ī·reference), normalised intensity.
    double reference = 1e-5;
    /// The smallest scale of the probes' heights.
    double min_scale = 0.1;
    /// The largest scale of the probes' heights.
    double max_scale = 1.0;
    /// The scale s for a dark hole of mean `mean_intensity` and probes of mean model intensity `nominal_intensity` at
    /// their given heights.
    [[nodiscard]] double scale_for(double mean_intensity, double nominal_intensity) const {
        const double target = std::sqrt(std::max(mean_intensity, 0.0) * reference);
        return std::clamp(std::sqrt(target / nominal_intensity), min_scale, max_scale);
    }
};

/// Tuning of the pair-wise estimator.
struct PairwiseOptions {
    /// A pixel whose 2-column probe matrix M has a condition number above this is flagged and excluded.
    double max_condition = 20.0;
    /// Recompute the probe fields and M† around each DM state the estimator is asked about (2k + 1 model
    /// propagations per estimate), instead of once around the state of the last `relinearize`.
    bool follow_dm = false;
    /// Pixels at or above this level in any probe image are saturated and left out (in the images' units).
    double saturation = std::numeric_limits<double>::infinity();
    /// Detector pixels known to be bad (true = bad), left out; empty: none.
    BoolMap bad_pixels = {};
    /// Each probe's pair implies the unprobed intensity, s_m = (I⁺ + I⁻)/2 − |P_m|². A pixel whose s_m spread by
    /// more than this factor times the intensity expected there (the model's |P|² + |Q|² plus the smallest
    /// s_m) is left out: a hot pixel or a cosmic ray in one image, which the ± difference cannot cancel. 0: off
    /// (the default: with probes of a few hundred nm the model's |P|² is far enough from the truth that 4 flags a
    /// few per cent of good pixels, and each change of the usable set costs the controller a new decomposition).
    double outlier_factor = 0.0;
    /// Probe heights that follow the dark hole's intensity (off by default).
    AdaptiveProbes adaptive = {};
};

/// Probes made of single-actuator pokes of `height_m` on the actuators `indices` (one probe each).
inline std::vector<Vector> actuator_pokes(const DeformableMirror& dm, const std::vector<int>& indices, double height_m) {
    detail::require(std::isfinite(height_m) && height_m != 0, "actuator_pokes height_m", "a non-zero finite height", height_m);
    std::vector<Vector> probes;
    for (int index : indices) {
        detail::require(index >= 0 && index < dm.actuator_count() && !dm.is_dead(index), "actuator_pokes indices",
                        "live actuators of the DM", index);
        Vector probe = Vector::Zero(dm.actuator_count());
        probe(index) = height_m;
        probes.push_back(std::move(probe));
    }
    return probes;
}

/// The paper's probes: `count` vertically neighbouring actuators just below the shadow of a central obstruction
/// of `obstruction_diameter` (units of D) in the Lyot stop, each poked by `height_m`.
inline std::vector<Vector> probes_below_obstruction(const DeformableMirror& dm, double obstruction_diameter, double height_m,
                                                   int count = 2) {
    detail::require(count >= 2, "probes_below_obstruction count", "at least 2 probes", count);
    detail::require(obstruction_diameter >= 0 && obstruction_diameter < 1, "probes_below_obstruction obstruction_diameter",
                    "a fraction of D in [0, 1)", obstruction_diameter);
    const int n = dm.actuators_across(), centre = n / 2;
    // first row whose actuator (with half a pitch of its influence) clears the shadow
    const double rows_below = std::ceil(0.5 * obstruction_diameter / dm.geometry().pitch + 0.5);
    // the shadow is streamed as a double (%g): a fuzzed pitch of 1e-300 gives a shadow of 1e+300 rows, not an int overflow
    detail::require(rows_below + count - 1 <= centre, "probes_below_obstruction count",
                    "probes that fit between the obstruction's shadow and the DM's edge", count, " (a shadow of ", rows_below,
                    " rows from the centre, ", centre, " rows to the edge)");
    const int offset = static_cast<int>(rows_below);
    std::vector<int> indices;
    for (int i = 0; i < count; ++i) indices.push_back(dm.index(centre - offset - i, centre));
    return actuator_pokes(dm, indices, height_m);
}

/// `count` single-actuator pokes of `height_m` spread evenly in angle on a ring of `radius` pitches around the
/// DM centre (the nearest live actuator to each point). Pokes far apart see independent aberration phases under
/// them, so the error the model's ignorance of those phases puts into the estimate averages down as 1/√count,
/// where neighbouring pokes share one phase error.
inline std::vector<Vector> probes_on_ring(const DeformableMirror& dm, int count, double radius, double height_m) {
    detail::require(count >= 2, "probes_on_ring count", "at least 2 probes", count);
    const double centre = 0.5 * (dm.actuators_across() - 1);
    detail::require(radius > 0 && radius <= centre, "probes_on_ring radius", "a radius in pitches inside the actuator grid, at most " + std::to_string(centre), radius);
    std::vector<int> indices;
    for (int m = 0; m < count; ++m) {
        const double angle = 2 * std::numbers::pi * (m + 0.25) / count;
        const double x = centre + radius * std::cos(angle), y = centre + radius * std::sin(angle);
        int best = -1;
        double best_distance = 0;
        for (int a = 0; a < dm.actuator_count(); ++a) {
            const double d = std::hypot(a % dm.actuators_across() - x, a / dm.actuators_across() - y);
            if (!dm.is_dead(a) && std::find(indices.begin(), indices.end(), a) == indices.end() && (best < 0 || d < best_distance)) {
                best = a;
                best_distance = d;
            }
        }
        indices.push_back(best);
    }
    return actuator_pokes(dm, indices, height_m);
}

/// The per-pixel part of pair-wise probing: from the probe fields P (pixels × k) the pseudo-inverses M† of the
/// k × 2 matrices M = [Re P, Im P], computed once; then estimates x = ¼·M†·D from difference images D
/// (pixels × k). Usable on its own by a bench that models its probe fields elsewhere.
class PairwiseInversion {
public:
    /// An inversion of no pixels and no probes (to assign a computed one to).
    PairwiseInversion() = default;
    /// `max_condition`: pixels whose M has a larger condition number are flagged unusable.
    PairwiseInversion(const Eigen::MatrixXcd& probe_fields, double max_condition) {
        detail::require(probe_fields.cols() >= 2, "PairwiseInversion probe_fields", "at least 2 probes (columns)", probe_fields.cols());
        detail::require(probe_fields.allFinite(), "PairwiseInversion probe_fields", "finite probe fields");
        detail::require(std::isfinite(max_condition) && max_condition > 1, "PairwiseOptions max_condition",
                        "a condition number above 1", max_condition);
        const Eigen::Index n = probe_fields.rows(), k = probe_fields.cols();
        pinv_re_.resize(n, k);
        pinv_im_.resize(n, k);
        smallest_.resize(n);
        usable_.resize(n);
        with_probe_count(k, [&]<int K>() { invert<K>(probe_fields, max_condition); });
    }

    /// The number of dark-hole pixels.
    [[nodiscard]] Eigen::Index pixels() const { return usable_.size(); }
    /// The number of probes.
    [[nodiscard]] Eigen::Index probes() const { return pinv_re_.cols(); }
    /// Pixels whose M is well enough conditioned to estimate.
    [[nodiscard]] const Eigen::Array<bool, Eigen::Dynamic, 1>& usable() const { return usable_; }
    /// Smallest singular value of M per pixel.
    [[nodiscard]] const Eigen::ArrayXd& smallest_singular_value() const { return smallest_; }

    /// The field from the difference images D (pixels × probes), valid where the pixel is usable and the
    /// result finite.
    void estimate(const Eigen::MatrixXd& differences, ComplexVector& field, Eigen::Array<bool, Eigen::Dynamic, 1>& valid) const {
        detail::require(differences.rows() == pixels() && differences.cols() == probes(), "PairwiseInversion differences",
                        "one column per probe and one row per pixel");
        field.resize(pixels());
        valid.resize(pixels());
        with_probe_count(probes(), [&]<int K>() { estimate<K>(differences, field, valid); });
    }

private:
    // Probe counts 2, 3 and 4 get loops the compiler unrolls over probes and vectorises over pixels.
    template <class F>
    static void with_probe_count(Eigen::Index k, F&& f) {
        if (k == 2) f.template operator()<2>();
        else if (k == 3) f.template operator()<3>();
        else if (k == 4) f.template operator()<4>();
        else f.template operator()<Eigen::Dynamic>();
    }

    // M† in closed form from the 2 × 2 normal matrix MᵀM = [a b; b c], one pass over the pixels (squaring the
    // condition number costs nothing here: pixels beyond max_condition, a few tens, are not used). M† is stored
    // as two rows of k coefficients per pixel, structure of arrays, so both passes stream.
    template <int K>
    void invert(const Eigen::MatrixXcd& probe_fields, double max_condition) {
        const Eigen::Index n = probe_fields.rows(), k = K == Eigen::Dynamic ? probe_fields.cols() : K;
        const Complex* P = probe_fields.data();
        double *re_out = pinv_re_.data(), *im_out = pinv_im_.data(), *smallest = smallest_.data();
        bool* usable = usable_.data();
        const double max_condition2 = max_condition * max_condition;
#pragma omp parallel for if (n >= 100000) schedule(static)
        for (Eigen::Index p = 0; p < n; ++p) {
            double a = 0, b = 0, c = 0;
            for (Eigen::Index m = 0; m < k; ++m) {
                const Complex z = P[p + m * n];
                a += z.real() * z.real();
                b += z.real() * z.imag();
                c += z.imag() * z.imag();
            }
            const double det = std::max(a * c - b * b, 0.0);
            const double largest2 = 0.5 * (a + c) + std::sqrt(0.25 * (a - c) * (a - c) + b * b);
            const double smallest2 = largest2 > 0 ? det / largest2 : 0.0;
            smallest[p] = std::sqrt(smallest2);
            usable[p] = smallest2 > 0 && largest2 <= max_condition2 * smallest2;
            const double scale = det > 0 ? 0.25 / det : 0.0;
            for (Eigen::Index m = 0; m < k; ++m) {
                const Complex z = P[p + m * n];
                re_out[p + m * n] = scale * (c * z.real() - b * z.imag());
                im_out[p + m * n] = scale * (a * z.imag() - b * z.real());
            }
        }
    }

    template <int K>
    void estimate(const Eigen::MatrixXd& differences, ComplexVector& field, Eigen::Array<bool, Eigen::Dynamic, 1>& valid) const {
        const Eigen::Index n = pixels(), k = K == Eigen::Dynamic ? probes() : K;
        const double *d = differences.data(), *pre = pinv_re_.data(), *pim = pinv_im_.data();
        const bool* usable = usable_.data();
        double* out = reinterpret_cast<double*>(field.data());  // std::complex is an array of two doubles
        bool* ok = valid.data();
#pragma omp parallel for if (n >= 100000) schedule(static)
        for (Eigen::Index p = 0; p < n; ++p) {
            double re = 0, im = 0;
            for (Eigen::Index m = 0; m < k; ++m) {
                re += pre[p + m * n] * d[p + m * n];
                im += pim[p + m * n] * d[p + m * n];
            }
            out[2 * p] = re;
            out[2 * p + 1] = im;
            // |x| <= max is false for NaN and infinity, and vectorises where std::isfinite does not
            ok[p] = usable[p] && std::abs(re) <= std::numeric_limits<double>::max() && std::abs(im) <= std::numeric_limits<double>::max();
        }
    }

    Eigen::MatrixXd pinv_re_, pinv_im_;
    Eigen::ArrayXd smallest_;
    Eigen::Array<bool, Eigen::Dynamic, 1> usable_;
};

/// Pair-wise estimator over a dark hole. The model's probe fields, P_m = (E(a + ψ_m) − E(a − ψ_m))/2 around a
/// DM state a, and the per-pixel pseudo-inverses M† are computed once per probe set (and on `relinearize`).
/// Probes of a few hundred nm are not small phases: E(a ± ψ) = E(a) ± P_m + Q_m with an even part
/// Q_m = (E(a + ψ) + E(a − ψ))/2 − E(a), so I⁺ − I⁻ = 4·Re[(E + Q_m)·conj(P_m)]; the model's Q_m term is
/// removed from each difference before the inversion;
/// each estimate is then a per-pixel product of the 2×k matrices with the k difference images. Holds its own
/// copy of the model. Over a band of models (broadband probing) P_m, Q_m's term and |P_m|² are the band's weighted
/// sums, with the field taken to be the same at a pixel across the band.
template <Coronagraph C>
class PairwiseEstimator {
public:
    /// The estimator on the model's own detector grid: `probes` are DM commands (heights, m), each applied with + and
    /// −.
    PairwiseEstimator(const OpticalModel<C>& model, const Region& dark_hole, std::vector<Vector> probes,
                      PairwiseOptions options = {})
        : PairwiseEstimator(model, dark_hole, std::nullopt, std::move(probes), options) {}
    /// The estimator on a detector that the model's grid is registered on: probe fields are the model's,
    /// resampled at the detector's dark-hole pixels (`registration.dark_hole()`); images are the detector's.
    PairwiseEstimator(const OpticalModel<C>& model, const Registration& registration, std::vector<Vector> probes,
                      PairwiseOptions options = {})
        : PairwiseEstimator(model, registration.dark_hole(), registration, std::move(probes), options) {}
    /// Broadband probing: one field from images that integrate the light of `models` (one per wavelength or
    /// sub-band, on the dark hole's detector pixels) with the shares `weights` (non-negative, summing to 1). The
    /// probe model is the weighted sum of each model's, so I⁺ − I⁻ = 4·Re[Σ_b w_b·(E + Q_mb)·conj(P_mb)] holds for
    /// a field E that is the same at a pixel across the band (Potier et al. 2022 probed SPHERE on sky this way).
    PairwiseEstimator(std::vector<OpticalModel<C>> models, std::vector<double> weights, const Region& dark_hole,
                      std::vector<Vector> probes, PairwiseOptions options = {})
        : PairwiseEstimator(std::move(models), std::move(weights), dark_hole, std::nullopt, std::move(probes), options) {}

private:
    PairwiseEstimator(const OpticalModel<C>& model, const Region& dark_hole, std::optional<Registration> registration,
                      std::vector<Vector> probes, PairwiseOptions options)
        : PairwiseEstimator(std::vector<OpticalModel<C>>{model}, {1.0}, dark_hole, std::move(registration), std::move(probes), options) {}
    PairwiseEstimator(std::vector<OpticalModel<C>> models, std::vector<double> weights, const Region& dark_hole,
                      std::optional<Registration> registration, std::vector<Vector> probes, PairwiseOptions options)
        : models_(std::move(models)), weights_(std::move(weights)), dark_hole_(dark_hole), pixels_(dark_hole.indices()),
          registration_(std::move(registration)), probes_(std::move(probes)), options_(options) {
        detail::require(!models_.empty(), "PairwiseEstimator models", "at least one model");
        detail::require_count(weights_.size(), models_.size(), "PairwiseEstimator weights", "weights (one per model)");
        double total = 0;
        for (const double w : weights_) {
            detail::require(std::isfinite(w) && w >= 0, "PairwiseEstimator weights", "non-negative finite weights", w);
            total += w;
        }
        detail::require(std::abs(total - 1) < 1e-9, "PairwiseEstimator weights", "weights summing to 1", total);
        const OpticalModel<C>& model = models_.front();
        if (registration_)
            detail::require(registration_->model_region().grid() == model.focal_grid(), "PairwiseEstimator registration",
                            "a registration of the model's focal grid");
        else
            detail::require(dark_hole.grid() == model.focal_grid(), "PairwiseEstimator dark_hole",
                            "a region on the model's detector grid");
        for (const OpticalModel<C>& m : models_) {
            detail::require(registration_ || (m.focal_grid().rows() == dark_hole.grid().rows() && m.focal_grid().cols() == dark_hole.grid().cols()),
                            "PairwiseEstimator models", "models on the dark hole's detector pixels");
            detail::require(m.actuator_count() == model.actuator_count(), "PairwiseEstimator models", "models of the same DM");
        }
        const AdaptiveProbes& ad = options.adaptive;
        detail::require(std::isfinite(ad.reference) && ad.reference > 0, "AdaptiveProbes reference", "a positive normalised intensity",
                        ad.reference);
        detail::require(std::isfinite(ad.min_scale) && std::isfinite(ad.max_scale) && ad.min_scale > 0 && ad.min_scale <= ad.max_scale,
                        "AdaptiveProbes min_scale/max_scale", "scales with 0 < min_scale <= max_scale", ad.min_scale, ", ", ad.max_scale);
        detail::require(!dark_hole.empty(), "PairwiseEstimator dark_hole", "a region with at least one pixel");
        detail::require(probes_.size() >= 2, "PairwiseEstimator probes", "at least 2 probes", probes_.size());
        for (const auto& p : probes_) {
            detail::require_count<Eigen::Index>(p.size(), model.actuator_count(), "PairwiseEstimator probe", "heights (one per actuator)");
            detail::require(p.allFinite(), "PairwiseEstimator probe", "finite heights");
            detail::require(p.cwiseAbs().maxCoeff() > 0, "PairwiseEstimator probe", "a probe that moves the DM (not all zero)");
        }
        detail::require(!(options.saturation <= 0), "PairwiseOptions saturation", "a positive level (or infinity)", options.saturation);
        detail::require(options.outlier_factor >= 0 && std::isfinite(options.outlier_factor), "PairwiseOptions outlier_factor",
                        "a non-negative factor (0: off)", options.outlier_factor);
        if (options.bad_pixels.size() > 0)
            detail::require_shape(options.bad_pixels, dark_hole.grid().rows(), dark_hole.grid().cols(), "PairwiseOptions bad_pixels");
        nominal_probes_ = probes_;
        relinearize(model.flat_command());
        nominal_intensity_ = probe_fields_.cwiseAbs2().mean();
    }

public:
    /// The dark hole it estimates.
    [[nodiscard]] const Region& dark_hole() const { return dark_hole_; }
    /// The probes as applied now (the given ones times `probe_scale()`).
    [[nodiscard]] const std::vector<Vector>& probes() const { return probes_; }
    /// The factor the given probes are scaled by (1 unless adaptive).
    [[nodiscard]] double probe_scale() const { return probe_scale_; }
    /// The model the probe fields come from (the band's first, with broadband probing).
    [[nodiscard]] const OpticalModel<C>& model() const { return models_.front(); }

    /// Believes in other aberrations (a calibration's): the probe fields are recomputed around the same DM state.
    void set_model_aberrations(Aberrations aberrations) {
        // aberrations are given at one wavelength; a band's models hold them each at its own
        detail::require(models_.size() == 1, "PairwiseEstimator::set_model_aberrations", "a one-model estimator (not broadband probing)");
        models_.front() = models_.front().with_aberrations(std::move(aberrations));
        relinearize(linearized_at_);
    }

    /// Adaptive probes: scales them for a dark hole of mean normalised intensity `mean_intensity` (see
    /// `AdaptiveProbes`) and recomputes the probe fields if the scale changed; nothing if adaptive probes are off
    /// or the intensity is not a finite number.
    void follow_intensity(double mean_intensity) {
        if (!options_.adaptive.enabled || !std::isfinite(mean_intensity)) return;
        set_probe_scale(options_.adaptive.scale_for(mean_intensity, nominal_intensity_));
    }
    /// Scales the given probes by `scale` (over a band, every sub-band's estimator takes the band's one scale) and
    /// recomputes the probe fields if it changed.
    void set_probe_scale(double scale) {
        detail::require(std::isfinite(scale) && scale > 0, "PairwiseEstimator::set_probe_scale scale", "a positive finite factor", scale);
        if (scale == probe_scale_) return;
        probe_scale_ = scale;
        for (std::size_t m = 0; m < probes_.size(); ++m) probes_[m] = scale * nominal_probes_[m];
        relinearize(linearized_at_);
    }
    /// The probes' mean model intensity over the dark hole at their given heights and the flat DM (the I₀ of
    /// `AdaptiveProbes`).
    [[nodiscard]] double nominal_probe_intensity() const { return nominal_intensity_; }
    /// Model probe fields P_m over the dark hole's pixels (one column per probe).
    [[nodiscard]] const Eigen::MatrixXcd& probe_fields() const { return probe_fields_; }
    /// Pixels whose M is well enough conditioned to estimate.
    [[nodiscard]] const Eigen::Array<bool, Eigen::Dynamic, 1>& usable() const { return inversion_.usable(); }
    /// The number of dark-hole pixels whose M is too ill-conditioned to estimate.
    [[nodiscard]] Eigen::Index flagged_count() const { return usable().size() - usable().count(); }
    /// The DM state the probe fields were last computed around (the estimator's only state; a loop checkpoint
    /// keeps it).
    [[nodiscard]] const Vector& linearization_command() const { return linearized_at_; }

    /// 1 / (smallest singular value of M) per detector pixel of the dark hole, 0 elsewhere: the paper's
    /// invertibility map (Fig. 3), in units of normalised field.
    [[nodiscard]] Image inverse_smallest_singular_value() const {
        Image map = Image::Zero(dark_hole_.grid().rows(), dark_hole_.grid().cols());
        for (std::size_t p = 0; p < pixels_.size(); ++p)
            map(pixels_[p]) = 1.0 / inversion_.smallest_singular_value()(static_cast<Eigen::Index>(p));
        return map;
    }

    /// Recomputes the probe fields and M† around the DM state `command`.
    void relinearize(const Vector& command) {
        require_command(command);
        const auto k = static_cast<Eigen::Index>(probes_.size());
        const auto n = static_cast<Eigen::Index>(pixels_.size());
        probe_fields_.setZero(n, k);
        bias_.setZero(n, k);
        expected_.setZero(n, k);
        probe_intensity_.setZero(n, k);
        for (std::size_t b = 0; b < models_.size(); ++b) {
            const OpticalModel<C>& model = models_[b];
            const double w = weights_[b];
            const ComplexVector centre = at_dark_hole(model.detector_field(command));
            for (Eigen::Index m = 0; m < k; ++m) {
                const ComplexVector plus = at_dark_hole(model.detector_field(command + probes_[static_cast<std::size_t>(m)]));
                const ComplexVector minus = at_dark_hole(model.detector_field(command - probes_[static_cast<std::size_t>(m)]));
                for (Eigen::Index p = 0; p < n; ++p) {
                    const Complex odd = 0.5 * (plus(p) - minus(p)), even = 0.5 * (plus(p) + minus(p)) - centre(p);
                    probe_fields_(p, m) += w * odd;
                    bias_(p, m) += w * (4.0 * (even * std::conj(odd)).real());
                    expected_(p, m) += w * (std::norm(odd) + std::norm(even));
                    probe_intensity_(p, m) += w * std::norm(odd);
                }
            }
        }
        inversion_ = PairwiseInversion(probe_fields_, options_.max_condition);
        linearized_at_ = command;
    }

    /// Estimates the field from 2k images taken in the order +ψ₁, −ψ₁, +ψ₂, −ψ₂, … (a bench can call this
    /// with its own images).
    [[nodiscard]] FieldEstimate estimate_from(std::vector<Image> images) const {
        const auto k = static_cast<Eigen::Index>(probes_.size());
        detail::require_count<Eigen::Index>(static_cast<Eigen::Index>(images.size()), 2 * k, "PairwiseEstimator images",
                                            "images (a + and a − image per probe)");
        const auto n = static_cast<Eigen::Index>(pixels_.size());
        Eigen::MatrixXd differences(n, k);
        // A pixel that is non-finite, saturated or known bad in any image, or whose probe pairs disagree (an
        // outlier), is left out; its differences are set to 0 so that no NaN reaches the estimate, and it is counted.
        Eigen::Array<bool, Eigen::Dynamic, 1> bad = Eigen::Array<bool, Eigen::Dynamic, 1>::Constant(n, false);
        const bool outliers = options_.outlier_factor > 0;
        Eigen::MatrixXd implied(outliers ? n : 0, k);
        if (options_.bad_pixels.size() > 0)
            for (Eigen::Index p = 0; p < n; ++p) bad(p) = options_.bad_pixels(pixels_[static_cast<std::size_t>(p)]);
        const auto good = [&](double v) { return std::abs(v) <= std::numeric_limits<double>::max() && v < options_.saturation; };
        for (Eigen::Index m = 0; m < k; ++m) {
            const Image& plus = images[static_cast<std::size_t>(2 * m)];
            const Image& minus = images[static_cast<std::size_t>(2 * m + 1)];
            detail::require_shape(plus, dark_hole_.grid().rows(), dark_hole_.grid().cols(), "PairwiseEstimator image");
            detail::require_shape(minus, dark_hole_.grid().rows(), dark_hole_.grid().cols(), "PairwiseEstimator image");
            for (Eigen::Index p = 0; p < n; ++p) {
                const double a = plus(pixels_[static_cast<std::size_t>(p)]), b = minus(pixels_[static_cast<std::size_t>(p)]);
                if (!good(a) || !good(b)) bad(p) = true;
                differences(p, m) = a - b - bias_(p, m);  // a bad pixel's row is zeroed below
                if (outliers) implied(p, m) = 0.5 * (a + b) - probe_intensity_(p, m);
            }
        }
        if (outliers)
            for (Eigen::Index p = 0; p < n; ++p) {
                if (bad(p)) continue;
                const double low = implied.row(p).minCoeff(), high = implied.row(p).maxCoeff();
                const double expected = expected_.row(p).mean() + std::max(low, 0.0);
                if (high - low > options_.outlier_factor * expected) bad(p) = true;
            }
        for (Eigen::Index p = 0; p < n; ++p)
            if (bad(p)) differences.row(p).setZero();
        FieldEstimate e;
        inversion_.estimate(differences, e.field, e.valid);
        e.valid = e.valid && !bad;
        e.bad_pixels = bad.count();
        e.images = std::move(images);
        return e;
    }

    /// Takes the 2k probe images around `command` from `instrument` and estimates the field.
    template <Instrument I>
    [[nodiscard]] FieldEstimate estimate(I& instrument, const Vector& command) {
        require_command(command);
        if (options_.follow_dm && command != linearized_at_) relinearize(command);
        std::vector<Image> images;
        std::vector<Vector> commands;
        images.reserve(2 * probes_.size());
        for (const auto& probe : probes_) {
            for (const double sign : {1.0, -1.0}) {
                commands.push_back(command + sign * probe);
                images.push_back(instrument.image(commands.back()));
            }
        }
        FieldEstimate e = estimate_from(std::move(images));
        e.commands = std::move(commands);
        return e;
    }

private:
    /// A model field at the dark hole's pixels: gathered, or resampled onto the registered detector.
    [[nodiscard]] ComplexVector at_dark_hole(const Field& model_field) const {
        if (registration_) return registration_->resample(model_field);
        ComplexVector v(static_cast<Eigen::Index>(pixels_.size()));
        for (std::size_t p = 0; p < pixels_.size(); ++p) v(static_cast<Eigen::Index>(p)) = model_field(pixels_[p]);
        return v;
    }
    void require_command(const Vector& command) const {
        detail::require_count<Eigen::Index>(command.size(), model().actuator_count(), "PairwiseEstimator command", "heights (one per actuator)");
        detail::require(command.allFinite(), "PairwiseEstimator command", "finite heights");
    }

    std::vector<OpticalModel<C>> models_;
    std::vector<double> weights_;
    Region dark_hole_;
    std::vector<Eigen::Index> pixels_;
    std::optional<Registration> registration_;
    std::vector<Vector> probes_;
    std::vector<Vector> nominal_probes_;
    double nominal_intensity_ = 0.0;  // mean |P_m|² of the given probes at the flat DM
    double probe_scale_ = 1.0;
    PairwiseOptions options_;
    Eigen::MatrixXcd probe_fields_;
    Eigen::MatrixXd bias_;
    Eigen::MatrixXd expected_;  // |P_m|² + |Q_m|² per pixel and probe, the scale of the outlier test
    Eigen::MatrixXd probe_intensity_;  // |P_m|² (over a band, its weighted sum)
    PairwiseInversion inversion_;
    Vector linearized_at_;
};

/// The simulation's true field as the estimate, to separate estimation error from control error.
class PerfectEstimator {
public:
    /// The estimator of the simulation's field over `dark_hole`.
    explicit PerfectEstimator(const Region& dark_hole) : dark_hole_(dark_hole), pixels_(dark_hole.indices()) {
        detail::require(!dark_hole.empty(), "PerfectEstimator dark_hole", "a region with at least one pixel");
    }
    /// The dark hole it estimates.
    [[nodiscard]] const Region& dark_hole() const { return dark_hole_; }

    template <FieldInstrument I>
    /// The field `instrument` (a simulation, `true_field`) has at `command` over the dark hole; every pixel valid.
    [[nodiscard]] FieldEstimate estimate(I& instrument, const Vector& command) const {
        detail::require(instrument.focal_grid() == dark_hole_.grid(), "PerfectEstimator instrument",
                        "an instrument on the dark hole's focal grid");
        const Field field = instrument.true_field(command);
        FieldEstimate e;
        e.field.resize(static_cast<Eigen::Index>(pixels_.size()));
        for (std::size_t p = 0; p < pixels_.size(); ++p) e.field(static_cast<Eigen::Index>(p)) = field(pixels_[p]);
        e.valid = Eigen::Array<bool, Eigen::Dynamic, 1>::Constant(e.field.size(), true);
        return e;
    }

private:
    Region dark_hole_;
    std::vector<Eigen::Index> pixels_;
};

}  // namespace darkhole
