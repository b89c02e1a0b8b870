#pragma once
// Model calibration: the entrance-pupil log-amplitude α and phase β the controller's model lacks, fitted to the
// images the loop has taken (every ± probe image and every corrected image, with the DM commands that made them).
// The DM is the phase diversity: the probes are known, asymmetric changes of the pupil field, so they break the
// twin-image ambiguity of a single intensity image, and the full detector image carries the field at every
// spatial frequency the DM controls, not only in the dark hole.
//
// The fit is maximum a posteriori, as COFFEE does it for SPHERE (Paul et al. 2013, A&A 552, A48): the squared
// difference between the model's images and the measured ones, weighted by a photon and read noise model, plus a
// Gaussian prior on the coefficients of α and β on a smooth basis, minimised by L-BFGS (LBFGS++) with the analytic
// gradient: the adjoint of the coronagraph (its MFTs and its Babinet term) brings the image residuals back to the
// entrance pupil. Each evaluation costs one propagation and one adjoint propagation per exposure.
//
// Over a band the exposures hold one image per sub-band camera, and one set of maps, given at the reference
// wavelength, is fitted through every sub-band's model: the log-amplitude is the same at every wavelength, the
// phase of an optical path error scales as λ₀/λ, so each camera weighs the same maps with its own phase scale.

#include <LBFGS.h>

#include <Eigen/Dense>
#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <functional>
#include <limits>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <utility>
#include <variant>
#include <vector>

#include "darkhole/core/concepts.hpp"
#include "darkhole/dm/deformable_mirror.hpp"
#include "darkhole/masks/dark_hole.hpp"
#include "darkhole/optics/optical_model.hpp"
#include "darkhole/optics/patch_imaging.hpp"
#include "darkhole/optics/polychromatic_model.hpp"
#include "darkhole/optics/registration.hpp"

namespace darkhole {

/// Real functions on the pupil grid whose sums are the calibrated maps: α = Σ a_j h_j, β = Σ b_j h_j.
/// Immutable after construction.
class CalibrationBasis {
public:
    /// The influence functions of `dm` (every actuator, dead ones too: the basis describes the pupil, not the
    /// DM) whose support meets `support` (e.g. the entrance amplitude).
    static CalibrationBasis influence_functions(const DeformableMirror& dm, const Image& support) {
        detail::require_shape(support, dm.grid().size(), dm.grid().size(), "CalibrationBasis support");
        CalibrationBasis basis(dm.grid());
        basis.geometry_ = dm.geometry();
        for (int k = 0; k < dm.actuator_count(); ++k) {
            const InfluencePatch& p = dm.influence(k);
            if (p.values.size() == 0) continue;
            if ((support.block(p.row0, p.col0, p.values.rows(), p.values.cols()) * p.values.abs()).sum() > 0) {
                basis.functions_.push_back(p);
                basis.actuators_.push_back(k);
            }
        }
        detail::require(!basis.functions_.empty(), "CalibrationBasis support", "a support that meets some influence function");
        return basis;
    }

    /// Gaussian functions on a square grid, `across` of them per pupil diameter (and a ring beyond its edge), each
    /// `coupling` at its neighbours, centred on the pupil.
    static CalibrationBasis gaussian_grid(const PupilGrid& grid, const Image& support, int across, double coupling = 0.3) {
        detail::require(across >= 2 && across <= 512, "CalibrationBasis across", "2 to 512 functions across the pupil", across);
        detail::require(std::isfinite(coupling) && coupling > 0 && coupling < 1, "CalibrationBasis coupling", "a coupling in (0, 1)", coupling);
        DmGeometry g;
        g.actuators_across = across + 1;
        g.pitch = 1.0 / across;
        g.coupling = coupling;
        return influence_functions(DeformableMirror(grid, g), support);
    }

    /// The default basis for a loop driving `dm`: Gaussians `refinement` times as dense as its actuators, with its
    /// coupling. The DM's own influence functions span what it corrects, but large probes (400 nm on SPHERE is 3 rad
    /// of phase) see the aberrations under the poked actuator in finer detail: with the HODM's own functions the
    /// true maps' best representation still leaves a 26 % pair-wise estimation error, with functions twice as
    /// dense 6 % (measured on the SPHERE case), and denser ones are not constrained better by the images.
    static CalibrationBasis finer_than(const DeformableMirror& dm, const Image& support, int refinement = 2) {
        detail::require(refinement >= 1 && refinement <= 8, "CalibrationBasis refinement", "1 to 8 functions per actuator pitch", refinement);
        const int across = static_cast<int>(std::lround(refinement / dm.geometry().pitch));
        return gaussian_grid(dm.grid(), support, across, dm.geometry().coupling);
    }

    /// One function per pupil pixel where `support` > 0: maps of any shape, for the power-law prior.
    static CalibrationBasis pixels(const PupilGrid& grid, const Image& support) {
        detail::require_shape(support, grid.size(), grid.size(), "CalibrationBasis support");
        CalibrationBasis basis(grid);
        for (int c = 0; c < grid.size(); ++c)
            for (int r = 0; r < grid.size(); ++r)
                if (support(r, c) > 0) basis.functions_.push_back({r, c, Image::Ones(1, 1)});
        detail::require(!basis.functions_.empty(), "CalibrationBasis support", "a support with some positive pixels");
        return basis;
    }

    /// The same functions, in the same order, sampled on `grid` (another sampling of the same pupil, e.g. a coarser
    /// one for a first search): coefficients mean the same maps on both. Bases of influence functions or Gaussians.
    [[nodiscard]] CalibrationBasis on_grid(const PupilGrid& grid) const {
        detail::require(geometry_.has_value(), "CalibrationBasis::on_grid", "a basis of influence functions or Gaussians (a pixel basis has no other sampling)");
        detail::require(grid.diameter_m() == grid_.diameter_m(), "CalibrationBasis::on_grid grid", "a grid of the same pupil diameter", grid.diameter_m());
        const DeformableMirror dm(grid, *geometry_);
        CalibrationBasis basis(grid);
        basis.geometry_ = geometry_;
        basis.actuators_ = actuators_;
        for (const int k : actuators_) {
            basis.functions_.push_back(dm.influence(k));
            detail::require(basis.functions_.back().values.size() > 0, "CalibrationBasis::on_grid grid", "a grid on which every function has samples");
        }
        return basis;
    }

    /// The pupil grid the functions are sampled on.
    [[nodiscard]] const PupilGrid& grid() const { return grid_; }
    /// The number of functions (coefficients per map).
    [[nodiscard]] Eigen::Index size() const { return static_cast<Eigen::Index>(functions_.size()); }
    /// The functions, each a patch of the pupil grid.
    [[nodiscard]] const std::vector<InfluencePatch>& functions() const { return functions_; }

    /// Σ c_j h_j on the pupil grid.
    [[nodiscard]] Image map(const Eigen::Ref<const Vector>& coefficients) const {
        detail::require_count(coefficients.size(), size(), "CalibrationBasis::map coefficients", "values (one per function)");
        Image m = Image::Zero(grid_.size(), grid_.size());
        for (std::size_t j = 0; j < functions_.size(); ++j) {
            const auto& p = functions_[j];
            m.block(p.row0, p.col0, p.values.rows(), p.values.cols()) += coefficients(static_cast<Eigen::Index>(j)) * p.values;
        }
        return m;
    }
    /// The adjoint of `map`: ⟨h_j, image⟩ for every function.
    [[nodiscard]] Vector project(const Image& image) const {
        detail::require_shape(image, grid_.size(), grid_.size(), "CalibrationBasis::project image");
        Vector c(size());
        for (std::size_t j = 0; j < functions_.size(); ++j) {
            const auto& p = functions_[j];
            c(static_cast<Eigen::Index>(j)) = (image.block(p.row0, p.col0, p.values.rows(), p.values.cols()) * p.values).sum();
        }
        return c;
    }
    /// The rms over `weight` of a map whose coefficients are independent with unit variance: converts a prior rms
    /// of a map into one of its coefficients.
    [[nodiscard]] double rms_per_unit_coefficient(const Image& weight) const {
        detail::require_shape(weight, grid_.size(), grid_.size(), "CalibrationBasis weight");
        Image sum2 = Image::Zero(grid_.size(), grid_.size());
        for (const auto& p : functions_) sum2.block(p.row0, p.col0, p.values.rows(), p.values.cols()) += p.values.square();
        const double w = weight.sum();
        detail::require(w > 0, "CalibrationBasis weight", "a weight with some positive pixels");
        return std::sqrt((sum2 * weight).sum() / w);
    }

private:
    explicit CalibrationBasis(const PupilGrid& grid) : grid_(grid) {}

    PupilGrid grid_;
    std::vector<InfluencePatch> functions_;
    // what generated the functions, for `on_grid`: the DM geometry and its actuators kept
    std::optional<DmGeometry> geometry_;
    std::vector<int> actuators_;
};

/// Told the best cost so far after each evaluation of a calibration's cost.
using CalibrationProgress = std::function<void(double best_cost)>;

/// How a model calibration weighs the data and its prior, and how long it searches.
struct CalibrationOptions {
    /// The prior's shape: independent coefficients (`white`), or maps with a power spectrum ∝ f⁻² (`power_law`: the
    /// penalty ½·μ·‖∇map‖², μ set so that a screen of the prior rms is typical; meant for `CalibrationBasis::pixels`).
    enum class Prior { white, power_law };
    /// The prior's shape.
    Prior prior = Prior::white;
    /// Prior rms, over the entrance pupil, of the phase the fit may add to the model's (radians at the model's
    /// wavelength).
    double phase_rms_rad = 0.5;
    /// Prior rms of the log-amplitude the fit may add.
    double log_amplitude_rms = 0.15;
    /// Fit α as well as β.
    bool fit_log_amplitude = true;
    /// The images' noise, for the weights 1/σ²: photons in the off-axis PSF peak per exposure; with the read noise,
    /// σ² = (max(I, 0)·N + read² + 1)/N² in normalised intensity. A noiseless simulation may keep the default (a
    /// bright source: pixels are weighed by about 1/I).
    double peak_photons = 1e10;
    /// Read noise, electrons rms.
    double read_noise_e = 0.0;
    /// Pixels at or above this level in an exposure are left out of it (saturated), as are those of `bad_pixels` and
    /// non-finite ones.
    double saturation = std::numeric_limits<double>::infinity();
    /// Pixels left out of every exposure (true = bad; empty: none).
    BoolMap bad_pixels = {};
    /// L-BFGS iterations at most.
    int max_iterations = 100;
    /// Correction pairs L-BFGS keeps.
    int memory = 10;
    /// The relative decrease of the cost over 5 iterations below which the search stops.
    double tolerance = 1e-6;
    /// After a search on a coarser model (`ModelCalibration::search_first_on`), the iterations at most of the
    /// search that refines its maps on this one (0: the coarse fit's maps are taken as they are).
    int refine_iterations = 10;
    /// Propagate an exposure whose command differs from an earlier exposure's on a few actuators (a probe) as that
    /// exposure's field plus the field of the change, a patch of the pupil (`PatchImaging`): the same fit, each
    /// such exposure at a fraction of a whole propagation where patches are cheap (`where_cheaper`: a patch's
    /// cost below a third of a propagation's, e.g. SPHERE at 256 pupil pixels and more, not at 128), `always` or
    /// `never`. Taken only with every DM in the pupil, the Lyot, perfect or no coronagraph, and at most 8 camera
    /// wavelengths (each keeps region pixels × ~130 Babinet modes).
    enum class Patches { where_cheaper, always, never };
    /// Where exposures are propagated as patches.
    Patches patch_propagation = Patches::where_cheaper;
    /// Image the Lyot plane on the detector (most of a propagation's products), and a Lyot coronagraph's Babinet term,
    /// in single precision: about twice as fast, the detector field's error about 1e-7 of its norm. Meant for a
    /// coarse search, whose binned model is further from the truth than that; exposures propagated as patches stay
    /// in double precision.
    bool single_precision = false;
};

/// What a calibration found and how it got there.
struct CalibrationReport {
    /// The calibrated aberrations: the original model's plus the fitted maps, on the pupil grid.
    Aberrations aberrations;
    /// The fitted coefficients, β's then α's: the state a loop checkpoint keeps.
    Vector coefficients;
    /// The cost per data point (½·Σ w·(I − D)² plus the prior) before the search.
    double initial_cost = 0.0;
    /// The cost per data point after the search.
    double final_cost = 0.0;
    /// L-BFGS iterations on this model.
    int iterations = 0;
    /// Evaluations of the cost on this model.
    int evaluations = 0;
    /// L-BFGS iterations on the coarse model first (0 without one).
    int coarse_iterations = 0;
    /// Evaluations of the cost on the coarse model.
    int coarse_evaluations = 0;
    /// Whether the coarse search's maps were kept (this model found them better than its start); false too when no
    /// coarse search ran.
    bool coarse_kept = false;
    /// Exposures fitted.
    Eigen::Index exposures = 0;
    /// Of those, the ones propagated as a patch relative to another (`CalibrationOptions::patch_propagation`).
    Eigen::Index patch_exposures = 0;
    /// Data points compared (pixels × exposures, less the ones left out).
    Eigen::Index data_points = 0;
    /// Wall time in all, seconds.
    double seconds = 0.0;
    /// The part of `seconds` spent preparing the exposures (their DM phasors and weights).
    double seconds_preparation = 0.0;
    /// Why the search stopped: "converged", "iteration limit", or the line search's complaint (the best point seen
    /// is kept either way).
    std::string stop = {};
};

namespace detail {

/// The pixels of the data a calibration compares: pixels of the model's own grid, or of a detector the model is
/// registered on.
class CalibrationPixels {
public:
    explicit CalibrationPixels(const Region& region) : grid_(region.grid()), pixels_(region.indices()), model_pixels_(region.map()) {}
    explicit CalibrationPixels(Registration registration)
        : grid_(registration.dark_hole().grid()), pixels_(registration.dark_hole().indices()),
          model_pixels_(registration.model_region().map()), model_indices_(registration.model_region().indices()),
          registration_(std::move(registration)) {}

    /// The grid the measured images are on.
    [[nodiscard]] const FocalGrid& image_grid() const { return grid_; }
    [[nodiscard]] Eigen::Index count() const { return static_cast<Eigen::Index>(pixels_.size()); }
    [[nodiscard]] const std::vector<Eigen::Index>& pixels() const { return pixels_; }
    /// A model detector field at the data pixels.
    [[nodiscard]] ComplexVector sample(const Field& model_field) const {
        if (registration_) return registration_->resample(model_field);
        ComplexVector v(count());
        for (Eigen::Index p = 0; p < count(); ++p) v(p) = model_field(pixels_[static_cast<std::size_t>(p)]);
        return v;
    }
    /// The adjoint of `sample`, onto a model detector field of `rows` × `cols`.
    [[nodiscard]] Field sample_adjoint(const ComplexVector& values, Eigen::Index rows, Eigen::Index cols) const {
        if (registration_) return registration_->resample_adjoint(values);
        Field f = Field::Zero(rows, cols);
        for (Eigen::Index p = 0; p < count(); ++p) f(pixels_[static_cast<std::size_t>(p)]) = values(p);
        return f;
    }

    /// The model's detector pixels `sample` reads (the fit region, or a registration's model region), as a region
    /// of `model_grid`: a patch's field over it (`PatchImaging`) goes to the data pixels by `sample_region`.
    [[nodiscard]] Region model_region(const FocalGrid& model_grid) const { return {model_grid, model_pixels_}; }
    /// `sample` of a field given over `model_region` (its pixels in `Region::indices()` order).
    [[nodiscard]] ComplexVector sample_region(const ComplexVector& values) const {
        if (!registration_) return values;
        return registration_->resample_rows(values).col(0);
    }
    /// The adjoint of `sample_region`.
    [[nodiscard]] ComplexVector sample_region_adjoint(const ComplexVector& values) const {
        if (!registration_) return values;
        const Field f = registration_->resample_adjoint(values);
        ComplexVector out(static_cast<Eigen::Index>(model_indices_.size()));
        for (std::size_t i = 0; i < model_indices_.size(); ++i) out(static_cast<Eigen::Index>(i)) = f(model_indices_[i]);
        return out;
    }

private:
    FocalGrid grid_;
    std::vector<Eigen::Index> pixels_;
    BoolMap model_pixels_;
    std::vector<Eigen::Index> model_indices_;  // with a registration: its model region's pixels
    std::optional<Registration> registration_;
};

/// A value held on the heap and copied with its owner: a member of the type that holds it.
template <class T>
class Owned {
public:
    Owned() = default;
    Owned(const Owned& o) : p_(o.p_ ? std::make_unique<T>(*o.p_) : nullptr) {}
    Owned& operator=(const Owned& o) {
        if (this != &o) p_ = o.p_ ? std::make_unique<T>(*o.p_) : nullptr;
        return *this;
    }
    Owned(Owned&&) noexcept = default;
    Owned& operator=(Owned&&) noexcept = default;
    ~Owned() = default;
    void reset(T value) { p_ = std::make_unique<T>(std::move(value)); }
    explicit operator bool() const { return p_ != nullptr; }
    T* operator->() const { return p_.get(); }

private:
    std::unique_ptr<T> p_;
};

inline Region whole_grid(const FocalGrid& grid) { return {grid, BoolMap::Constant(grid.rows(), grid.cols(), true)}; }

/// The dark hole of sub-band registrations on the detector grid at `band`'s reference wavelength (each
/// registration's grid is the detector at its sub-band's sampling).
template <class Band>
Region reference_region(const Band& band, const std::vector<Registration>& registrations) {
    require_count(registrations.size(), band.sub_band_count(), "ModelCalibration registrations", "registrations (one per sub-band)");
    const Region& first = registrations.front().dark_hole();
    for (const Registration& r : registrations)
        require(r.dark_hole().map().rows() == first.map().rows() && r.dark_hole().map().cols() == first.map().cols() &&
                    (r.dark_hole().map() == first.map()).all(), "ModelCalibration registrations", "registrations of one dark hole (the same detector pixels)");
    const double ratio = band.sub_band_model(0).wavelength_m() / band.reference().wavelength_m();
    return first.on(first.grid().at_wavelength_ratio(1 / ratio));
}

/// The Lyot plane imaged on the detector through the stop, and back, in single precision (the transform's
/// kernels and the products in complex<float>; fields in and out in double). Of a Lyot coronagraph, its Babinet
/// term too: the whole propagation from the entrance pupil.
class SinglePrecisionImaging {
public:
    using ComplexF = std::complex<float>;
    explicit SinglePrecisionImaging(const detail::LyotPlaneImaging& c)
        : ky_(c.detector_mft().kernel_y().template cast<ComplexF>()), kx_t_(c.detector_mft().kernel_x().transpose().template cast<ComplexF>()),
          ky_h_(ky_.adjoint()), kx_c_(kx_t_.transpose().conjugate()), stop_(c.lyot_stop().template cast<float>()) {}
    explicit SinglePrecisionImaging(const LyotCoronagraph& c) : SinglePrecisionImaging(static_cast<const detail::LyotPlaneImaging&>(c)) {
        babinet_ = Babinet{.ay = c.fpm_kernel_y().a.template cast<ComplexF>(), .ax_t = c.fpm_kernel_x().a.transpose().template cast<ComplexF>(),
                           .ay_h = c.fpm_kernel_y().a.adjoint().template cast<ComplexF>(), .ax_c = c.fpm_kernel_x().a.conjugate().template cast<ComplexF>(),
                           .vy = c.fpm_kernel_y().v.template cast<ComplexF>(), .vx_t = c.fpm_kernel_x().v.transpose().template cast<ComplexF>(),
                           .vy_h = c.fpm_kernel_y().v.adjoint().template cast<ComplexF>(), .vx_c = c.fpm_kernel_x().v.conjugate().template cast<ComplexF>(),
                           .area = c.fpm_area().template cast<float>()};
    }
    /// The detector field of a Lyot-plane field (before the stop).
    [[nodiscard]] Field image(const Field& lyot_plane) const { return detector(lyot_plane.matrix().template cast<ComplexF>()); }
    /// The adjoint of `image`.
    [[nodiscard]] Field back(const Field& detector) const { return lyot_plane(detector).template cast<Complex>().array(); }
    /// The detector field of an entrance field, through the Babinet term (built from a `LyotCoronagraph`).
    [[nodiscard]] Field propagate(const Field& entrance) const { return detector(babinet(entrance.matrix().template cast<ComplexF>())); }
    /// The adjoint of `propagate` (the Babinet term is self-adjoint).
    [[nodiscard]] Field propagate_adjoint(const Field& d) const { return babinet(lyot_plane(d)).template cast<Complex>().array(); }

private:
    struct Babinet {
        Eigen::MatrixXcf ay, ax_t, ay_h, ax_c, vy, vx_t, vy_h, vx_c;
        Eigen::ArrayXXf area;
    };
    [[nodiscard]] Field detector(const Eigen::MatrixXcf& lyot_plane) const {
        const Eigen::MatrixXcf l = (lyot_plane.array() * stop_).matrix();
        return (ky_ * l * kx_t_).template cast<Complex>().array();
    }
    [[nodiscard]] Eigen::MatrixXcf lyot_plane(const Field& detector) const {
        const Eigen::MatrixXcf d = detector.matrix().template cast<ComplexF>();
        return ((ky_h_ * d * kx_c_).array() * stop_).matrix();
    }
    // E − B⁻¹[M·B[E]] as `LyotCoronagraph::lyot_plane_field` computes it
    [[nodiscard]] Eigen::MatrixXcf babinet(const Eigen::MatrixXcf& e) const {
        const Babinet& b = *babinet_;
        const Eigen::MatrixXcf y = b.vy_h * (e * b.vx_c);
        const Eigen::MatrixXcf on_mask = ((b.ay * y * b.ax_t).array() * b.area).matrix();
        const Eigen::MatrixXcf z = b.ay_h * on_mask * b.ax_c;
        Eigen::MatrixXcf out = e;
        out.noalias() -= b.vy * (z * b.vx_t);
        return out;
    }

    Eigen::MatrixXcf ky_, kx_t_, ky_h_, kx_c_;
    Eigen::ArrayXXf stop_;
    std::optional<Babinet> babinet_;
};

/// The adjoint of `c.lyot_plane_field`: the Babinet form and the perfect projection are self-adjoint, a phase mask's
/// multi-scale transform has its own.
template <class C>
Field lyot_plane_field_adjoint(const C& c, const Field& lyot_plane) {
    if constexpr (requires { c.focal_mask().apply_adjoint(lyot_plane); }) return c.focal_mask().apply_adjoint(lyot_plane);
    else return c.lyot_plane_field(lyot_plane);
}

/// One camera's image as a calibration models it: its wavelengths' images weighted by the spectrum within it.
template <class C>
struct CalibrationCamera {
    std::vector<OpticalModel<C>> models;  // one per wavelength
    std::vector<double> weights;          // the spectrum within the camera, summing to 1
    std::vector<double> phase_scales;     // λ₀/λ: a phase given at the reference wavelength, at each one
    double light = 1.0;                   // the camera's share of the light (of the photons, for the noise weights)
};

/// A band's model, for the coronagraphs that have one (`std::monostate` for the others).
template <class C>
struct BandModelOf {
    using type = std::monostate;
};
template <ChromaticCoronagraph C>
struct BandModelOf<C> {
    using type = PolychromaticModel<C>;
};

}  // namespace detail

/// How a calibration over a band models each sub-band camera: by its sub-band's centre wavelength (what the
/// controller and the estimator linearise), or by every wavelength of the band's model in it (the spectrum within
/// the sub-band; one propagation per wavelength per exposure).
enum class SubBandFit { centre, wavelengths };

/// The names of `CalibrationOptions::Patches`, in its order, as configuration files and the bindings spell them.
inline constexpr std::array<std::string_view, 3> patch_propagation_names{"where_cheaper", "always", "never"};
/// The names of `SubBandFit`, in its order, as configuration files and the bindings spell them.
inline constexpr std::array<std::string_view, 2> sub_band_fit_names{"centre", "wavelengths"};

/// The enumerator of `E` that `names` (the enumerators' names, in their order) calls `name`, if there is one.
template <class E, std::size_t N>
[[nodiscard]] constexpr std::optional<E> enum_named(const std::array<std::string_view, N>& names, std::string_view name) {
    for (std::size_t i = 0; i < N; ++i)
        if (names[i] == name) return static_cast<E>(i);
    return std::nullopt;
}
/// The name `names` gives enumerator `e`.
template <class E, std::size_t N>
[[nodiscard]] constexpr std::string_view name_of(const std::array<std::string_view, N>& names, E e) {
    return names[static_cast<std::size_t>(e)];
}

/// Calibrates the aberrations of an optical model from exposures. The model's own aberrations are the prior mean;
/// the fit adds α and β on `basis`, and keeps its coefficients, so that the next calibration (on more exposures)
/// starts from them. `model()` is the believed model, the original one with the calibrated aberrations; it is a
/// stable reference that follows every calibration, so a hook that keeps it (e.g. `relinearization(calibration.model(),
/// dark_hole)`) always sees the latest one. Not to be shared between threads while it calibrates.
template <AdjointCoronagraph C>
class ModelCalibration {
public:
    /// Exposures on the model's own detector grid; `fit_region` (default: the whole detector) the pixels compared.
    ModelCalibration(const OpticalModel<C>& model, CalibrationBasis basis, CalibrationOptions options = {},
                     const std::optional<Region>& fit_region = std::nullopt)
        : ModelCalibration(model, std::move(basis), std::move(options),
                           detail::CalibrationPixels(fit_region ? *fit_region : detail::whole_grid(model.focal_grid())), true) {
        if (fit_region) {
            detail::require(fit_region->grid() == model.focal_grid(), "ModelCalibration fit_region", "a region on the model's detector grid");
            detail::require(!fit_region->empty(), "ModelCalibration fit_region", "a region with at least one pixel");
        }
        build_patch_imaging();
        build_single_precision();
    }
    /// Exposures on a detector the model is registered on; `registration.dark_hole()` holds the detector pixels
    /// compared (e.g. `coverable_region`: all that the model's grid reaches).
    ModelCalibration(const OpticalModel<C>& model, CalibrationBasis basis, const Registration& registration, CalibrationOptions options = {})
        : ModelCalibration(model, std::move(basis), std::move(options), detail::CalibrationPixels(registration), true) {
        detail::require(registration.model_region().grid() == model.focal_grid(), "ModelCalibration registration",
                        "a registration of the model's focal grid");
        build_patch_imaging();
        build_single_precision();
    }
    /// Exposures over `band`'s detector grid from a camera per sub-band (`Exposure::sub_band_images`, in the band's
    /// order); the maps are fitted at the band's reference wavelength, `options.phase_rms_rad` too, and
    /// `options.peak_photons` is the whole band's (a sub-band camera receives its share). A one-wavelength band
    /// with a single image per exposure is the monochromatic calibration of its reference model.
    ModelCalibration(const PolychromaticModel<C>& band, CalibrationBasis basis, CalibrationOptions options = {},
                     const std::optional<Region>& fit_region = std::nullopt, SubBandFit fit = SubBandFit::centre)
        requires ChromaticCoronagraph<C>
        : ModelCalibration(band.reference(), std::move(basis), std::move(options),
                           detail::CalibrationPixels(fit_region ? *fit_region : detail::whole_grid(band.focal_grid())), true) {
        if (fit_region) {
            detail::require(fit_region->grid() == band.focal_grid(), "ModelCalibration fit_region", "a region on the band's detector grid");
            detail::require(!fit_region->empty(), "ModelCalibration fit_region", "a region with at least one pixel");
        }
        set_band(band, fit);
        build_patch_imaging();
        build_single_precision();
    }
    /// The same on a detector each sub-band's model is registered on (`sub_band_registrations`, in the band's order,
    /// given before the basis: a braced `{}` after it is the options):
    /// the registrations' dark hole, the same pixels in each, holds the detector pixels compared. Each camera is
    /// modelled at its sub-band's centre (the registration's wavelength).
    ModelCalibration(const PolychromaticModel<C>& band, const std::vector<Registration>& registrations, CalibrationBasis basis,
                     CalibrationOptions options = {})
        requires ChromaticCoronagraph<C>
        : ModelCalibration(band.reference(), std::move(basis), std::move(options), detail::CalibrationPixels(detail::reference_region(band, registrations)), true) {
        detail::require_sub_band_registrations(band, registrations, "ModelCalibration registrations");
        set_band(band, SubBandFit::centre);
        for (const Registration& r : registrations) camera_pixels_.emplace_back(r);
        build_patch_imaging();
        build_single_precision();
    }

    /// The believed model: the original with the calibrated aberrations (over a band: its reference wavelength's).
    [[nodiscard]] const OpticalModel<C>& model() const { return believed_; }
    /// Over a band, the believed band: every wavelength's model with the calibrated aberrations. A stable reference
    /// that follows every calibration, as `model()` is.
    [[nodiscard]] const PolychromaticModel<C>& band_model() const
        requires ChromaticCoronagraph<C>
    {
        detail::require(believed_band_.has_value(), "ModelCalibration::band_model", "a calibration over a band");
        return *believed_band_;
    }
    /// The cameras the exposures' images come from: 1, or one per sub-band of a band.
    [[nodiscard]] std::size_t camera_count() const { return cameras_.size(); }
    /// The basis the maps are fitted in.
    [[nodiscard]] const CalibrationBasis& basis() const { return basis_; }
    /// The data weights, prior and search settings.
    [[nodiscard]] const CalibrationOptions& options() const { return options_; }
    /// The grid the exposures' images must be on.
    [[nodiscard]] const FocalGrid& image_grid() const { return pixels_.image_grid(); }
    /// The current coefficients, β's then α's.
    [[nodiscard]] const Vector& coefficients() const { return coefficients_; }
    /// The aberrations for `coefficients` (β's then α's): the original model's plus the basis maps.
    [[nodiscard]] Aberrations aberrations_for(const Vector& coefficients) const {
        require_coefficients(coefficients);
        const Eigen::Index n = basis_.size();
        return {.log_amplitude = base_.aberrations().log_amplitude + basis_.map(coefficients.tail(n)),
                .phase = base_.aberrations().phase + basis_.map(coefficients.head(n))};
    }
    /// Puts back coefficients found earlier (a resumed loop); the believed model follows.
    void set_coefficients(const Vector& coefficients) {
        require_coefficients(coefficients);
        coefficients_ = coefficients;
        believed_ = base_.with_aberrations(aberrations_for(coefficients_));
        if constexpr (ChromaticCoronagraph<C>)
            if (believed_band_) believed_band_->set_aberrations(believed_.aberrations());
    }

    /// The cost per data point at `coefficients` for `exposures`, and its gradient if `gradient` is given.
    [[nodiscard]] double cost(const std::vector<Exposure>& exposures, const Vector& coefficients, Vector* gradient = nullptr) const {
        require_coefficients(coefficients);
        const Data data = prepare(exposures);
        Vector g;
        const double f = evaluate(data, coefficients, g);
        if (gradient) *gradient = std::move(g);
        return f;
    }

    /// Makes `calibrate` search first on `coarse`, a calibration of the same optics sampled more coarsely in the
    /// pupil (e.g. the model's pupil-plane maps `binned`, with this basis `on_grid` of its grid: the same
    /// coefficients), then refine on this model for at most `options().refine_iterations`. Binning a 256-pixel
    /// pupil by 2 makes each evaluation about 3× cheaper, and on the SPHERE case the maps it finds are as close to the
    /// truth; too coarse a sampling (48 pixels for SPHERE's 40 actuators) finds wrong maps: measure before using it.
    /// Once this model finds a coarse fit's maps worse than its start, the later calibrations search on it alone.
    void search_first_on(ModelCalibration coarse) {
        detail::require(coarse.basis().size() == basis_.size(), "ModelCalibration::search_first_on coarse",
                        "a calibration on the same basis functions (CalibrationBasis::on_grid)", coarse.basis().size());
        detail::require(coarse.image_grid() == image_grid() && coarse.camera_count() == camera_count(), "ModelCalibration::search_first_on coarse",
                        "a calibration of the same images (detector grid and cameras)");
        detail::require(!coarse.coarse_, "ModelCalibration::search_first_on coarse", "a calibration without a coarse search of its own");
        coarse_.reset(std::move(coarse));
        coarse_rejected_ = false;
    }

    /// Fits the aberrations to `exposures`, starting from the current coefficients; the believed model becomes the
    /// calibrated one. The best point seen is kept, whether the search converged or its line search gave up.
    /// `progress`, if given, hears of each evaluation of the cost (the coarse search's too), with the best cost so far.
    CalibrationReport calibrate(const std::vector<Exposure>& exposures, const CalibrationProgress& progress = {}) {
        const auto start = std::chrono::steady_clock::now();
        const Data data = prepare(exposures);
        CalibrationReport report;
        report.seconds_preparation = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
        report.exposures = static_cast<Eigen::Index>(exposures.size());
        report.patch_exposures = report.exposures - static_cast<Eigen::Index>(data.groups.size());
        report.data_points = static_cast<Eigen::Index>(data.count);

        Vector x = coefficients_;
        if (!options_.fit_log_amplitude) x.tail(basis_.size()).setZero();
        Vector gradient;
        report.initial_cost = evaluate(data, x, gradient);
        report.evaluations = 1;
        double cost = report.initial_cost;
        // after a coarse search, or in its place, the search on this model refines
        const int iterations = coarse_ ? options_.refine_iterations : options_.max_iterations;
        double coarse_final = std::numeric_limits<double>::infinity();
        if (coarse_ && coarse_rejected_) {
            report.stop = "no coarse search (retired: its last maps were not kept, or this model already fitted as well as it)";
        } else if (coarse_) {
            coarse_->set_coefficients(x);
            const CalibrationReport c = coarse_->calibrate(exposures, progress);
            report.coarse_iterations = c.iterations;
            report.coarse_evaluations = c.evaluations;
            report.stop = "coarse search: " + c.stop;
            // the coarse fit's maps are kept only if this model agrees they are better; once it does not, the maps are
            // nearer this model's optimum than the coarse model's is, and the later calibrations search on this model
            // alone (in the main job over seeds 1-10, no coarse search after a refused one was kept: the same records
            // without them)
            const double coarse_cost = evaluate(data, c.coefficients, gradient);
            ++report.evaluations;
            report.coarse_kept = coarse_cost < cost;
            if (report.coarse_kept) x = c.coefficients, cost = coarse_cost, coarse_final = c.final_cost;
            else coarse_rejected_ = true;
        }
        if (progress) progress(cost);
        const auto [best, best_cost] = search(data, x, cost, iterations, report, progress);
        // the coarse model's own error is what it cannot fit: once this model's refined maps fit the same images as
        // well as the coarse model fits them, its next search would end at its own optimum, no nearer this one's (in
        // the main job the next coarse search's maps were then not kept)
        if (best_cost >= coarse_final) coarse_rejected_ = true;
        set_coefficients(best);
        report.final_cost = best_cost;
        report.coefficients = coefficients_;
        report.aberrations = believed_.aberrations();
        report.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
        return report;
    }

private:
    ModelCalibration(const OpticalModel<C>& model, CalibrationBasis basis, CalibrationOptions options, detail::CalibrationPixels pixels, bool)
        : base_(model), believed_(model), basis_(std::move(basis)), options_(std::move(options)), pixels_(std::move(pixels)),
          support_((model.amplitude_before_dms() > 0).template cast<double>()) {
        const auto& o = options_;
        detail::require(basis_.grid() == model.pupil_grid(), "ModelCalibration basis", "a basis on the model's pupil grid");
        // bounds that keep the prior's precision, (unit / rms)², a finite positive double
        detail::require(o.phase_rms_rad >= 1e-6 && o.phase_rms_rad <= 1e6, "CalibrationOptions phase_rms_rad",
                        "a prior rms in [1e-6, 1e6] radians", o.phase_rms_rad);
        detail::require(o.log_amplitude_rms >= 1e-6 && o.log_amplitude_rms <= 1e6, "CalibrationOptions log_amplitude_rms",
                        "a prior rms in [1e-6, 1e6]", o.log_amplitude_rms);
        detail::require(std::isfinite(o.peak_photons) && o.peak_photons > 0 && o.peak_photons <= 1e30, "CalibrationOptions peak_photons",
                        "a photon count in the off-axis PSF peak in (0, 1e30]", o.peak_photons);
        detail::require(std::isfinite(o.read_noise_e) && o.read_noise_e >= 0 && o.read_noise_e <= 1e9, "CalibrationOptions read_noise_e",
                        "a read noise in [0, 1e9] electrons", o.read_noise_e);
        detail::require(!(o.saturation <= 0), "CalibrationOptions saturation", "a positive level (or infinity)", o.saturation);
        if (o.bad_pixels.size() > 0)
            detail::require_shape(o.bad_pixels, pixels_.image_grid().rows(), pixels_.image_grid().cols(), "CalibrationOptions bad_pixels");
        detail::require(o.max_iterations >= 1 && o.max_iterations <= 100000, "CalibrationOptions max_iterations", "1 to 100000", o.max_iterations);
        detail::require(o.memory >= 1 && o.memory <= 100, "CalibrationOptions memory", "1 to 100 correction pairs", o.memory);
        detail::require(std::isfinite(o.tolerance) && o.tolerance > 0, "CalibrationOptions tolerance", "a positive tolerance", o.tolerance);
        detail::require(o.refine_iterations >= 0 && o.refine_iterations <= 100000, "CalibrationOptions refine_iterations", "0 to 100000",
                        o.refine_iterations);
        const double unit = basis_.rms_per_unit_coefficient(support_);
        detail::require(unit > 0, "ModelCalibration basis", "functions that meet the entrance pupil");
        const Eigen::Index n = basis_.size();
        prior_precision_ = Vector::Zero(2 * n);
        if (o.prior == CalibrationOptions::Prior::white) {
            prior_precision_.head(n).setConstant(std::pow(unit / o.phase_rms_rad, 2));
            prior_precision_.tail(n).setConstant(std::pow(unit / o.log_amplitude_rms, 2));
        } else {
            // ½·μ·‖∇m‖² of a typical f⁻² screen of rms σ is half its number of pixel pairs: μ = pairs / (σ²·‖∇s‖²) for
            // a unit-rms screen s
            const Image screen = power_law_screen(model.pupil_grid(), support_, 1.0, {.power_law = 2.0, .seed = 7});
            double pairs = 0;
            const double g2 = gradient_energy(screen, &pairs);
            gradient_precision_ = {pairs / g2 / (o.phase_rms_rad * o.phase_rms_rad), pairs / g2 / (o.log_amplitude_rms * o.log_amplitude_rms)};
        }
        coefficients_ = Vector::Zero(2 * n);
        cameras_.push_back({.models = {model}, .weights = {1.0}, .phase_scales = {1.0}, .light = 1.0});
    }

    /// The exposures' DM phasors exp(iφ) at every camera wavelength (exposure by exposure, the cameras' wavelengths
    /// in order; with every DM in the pupil one phasor of all DMs, else one per DM), and the measured intensities
    /// and weights at the data pixels (a column per exposure and camera).
    /// With patches (`patch_propagation`), an exposure whose command differs from an earlier wholly propagated
    /// one's on a few actuators is that exposure's relative: its DM phasor is the other's times 1 + `step` on a box.
    struct Data {
        std::vector<Field> dm_phasor;      // of the wholly propagated exposures (empty for the relatives)
        Eigen::MatrixXd measured, weight;  // data pixels × (exposures · cameras)
        double count = 0;                  // data points with a non-zero weight
        std::vector<std::vector<Eigen::Index>> groups;  // a wholly propagated exposure, then its relatives
        std::vector<detail::Box> box;                   // a relative's box (rows 0: the same command)
        std::vector<Field> step;                        // (exposure · wavelengths + wavelength): exp(i·s·Δφ) − 1 on the box
    };

    /// Over a band: a camera per sub-band, modelled as `fit` says, and the believed band.
    void set_band(const PolychromaticModel<C>& band, SubBandFit fit)
        requires ChromaticCoronagraph<C>
    {
        cameras_.clear();
        const double reference = band.reference().wavelength_m();
        for (std::size_t b = 0; b < band.sub_band_count(); ++b) {
            const SubBand& sub = band.band().sub_bands()[b];
            detail::CalibrationCamera<C> camera;
            camera.light = sub.weight();
            if (fit == SubBandFit::centre) {
                camera.models.push_back(band.sub_band_model(b));
                camera.weights.push_back(1.0);
                camera.phase_scales.push_back(reference / sub.center_m);
            } else {
                for (std::size_t k = 0; k < sub.samples.size(); ++k) {
                    camera.models.push_back(band.sample_models(b)[k]);
                    camera.weights.push_back(sub.samples[k].weight / sub.weight());
                    camera.phase_scales.push_back(reference / sub.samples[k].wavelength_m);
                }
            }
            cameras_.push_back(std::move(camera));
        }
        believed_band_.emplace(band);
    }
    /// The data pixels of camera `c`: its own registration's, or every camera's.
    [[nodiscard]] const detail::CalibrationPixels& pixels_of(std::size_t c) const { return camera_pixels_.empty() ? pixels_ : camera_pixels_[c]; }

    /// Nothing to hold where `PatchImaging` does not serve the policy.
    struct NoPatchImaging {};
    using Imaging = typename patch_imaging_or<C, NoPatchImaging>::type;
    static constexpr bool lyot = std::is_same_v<C, LyotCoronagraph>;

    /// With `patch_propagation` and where it serves: the patch propagation of every camera wavelength's model,
    /// if a patch costs less than a third of a whole propagation. A patch's Babinet term costs region pixels × R
    /// multiply-adds, read from a matrix too large for the caches; a propagation about n²·(2r + detector side) +
    /// n·detector pixels. For SPHERE's 128-pixel detector that is 2.2 M against 4.9 M at 128 pupil pixels, where
    /// patches measured no faster than whole propagations, and against 15 M at 256, where they measured 2× faster.
    void build_patch_imaging() {
        if constexpr (patch_imaging_policy<C>) {
            using Patches = CalibrationOptions::Patches;
            if (options_.patch_propagation == Patches::never || !base_.dms_in_pupil() || wavelength_count() > 8) return;
            if (options_.patch_propagation == Patches::where_cheaper) {
                // judged on the first camera wavelength's model before any is built (building one costs about as
                // much as a few propagations)
                const OpticalModel<C>& m = cameras_.front().models.front();
                const detail::CalibrationPixels& pixels = pixels_of(0);
                const auto [modes, rank] = Imaging::babinet_size(m.coronagraph());
                const auto n = static_cast<double>(m.pupil_grid().size());
                const FocalGrid& focal = m.focal_grid();
                const double whole = n * n * (2 * static_cast<double>(rank) + static_cast<double>(focal.rows())) +
                                     n * static_cast<double>(focal.rows() * focal.cols());
                const double patch = static_cast<double>(pixels.model_region(focal).count()) * static_cast<double>(modes);
                if (3 * patch > whole) return;
            }
            for (std::size_t c = 0; c < cameras_.size(); ++c)
                for (const OpticalModel<C>& m : cameras_[c].models)
                    imaging_.push_back(std::make_shared<const Imaging>(m.coronagraph(), pixels_of(c).model_region(m.focal_grid())));
        }
    }

    static constexpr bool shared_imaging = std::is_base_of_v<detail::LyotPlaneImaging, C>;
    /// With `single_precision`: the single-precision imaging of every camera wavelength's model.
    void build_single_precision() {
        if (!options_.single_precision) return;
        if constexpr (shared_imaging) {
            for (const auto& camera : cameras_)
                for (const OpticalModel<C>& m : camera.models) single_.push_back(std::make_shared<const detail::SinglePrecisionImaging>(m.coronagraph()));
        } else {
            throw Error("CalibrationOptions single_precision: expected false for a coronagraph that does not image its Lyot plane through "
                        "detail::LyotPlaneImaging");
        }
    }

    /// The detector field of `entrance` through camera wavelength `l`'s model `m`, and its adjoint.
    [[nodiscard]] Field detector_field(const OpticalModel<C>& m, std::size_t l, const Field& entrance) const {
        if constexpr (lyot)
            if (!single_.empty()) return single_[l]->propagate(entrance);
        if constexpr (shared_imaging)
            if (!single_.empty()) return single_[l]->image(m.coronagraph().lyot_plane_field(entrance));
        return m.coronagraph().detector_field(entrance);
    }
    [[nodiscard]] Field detector_field_adjoint(const OpticalModel<C>& m, std::size_t l, const Field& detector) const {
        if constexpr (lyot)
            if (!single_.empty()) return single_[l]->propagate_adjoint(detector);
        if constexpr (shared_imaging)
            if (!single_.empty()) return detail::lyot_plane_field_adjoint(m.coronagraph(), single_[l]->back(detector));
        return m.coronagraph().detector_field_adjoint(detector);
    }

    /// The box of the pupil where the DMs' phase for command `a` differs from that for `b` (the union of the
    /// influence functions of the live actuators whose heights differ), its rows 0 if none does; none if it
    /// is larger than a ninth of the pupil grid (a whole propagation is then about as cheap).
    [[nodiscard]] std::optional<detail::Box> changed_box(const Vector& a, const Vector& b) const {
        const Eigen::Index n = base_.pupil_grid().size();
        Eigen::Index r0 = n, r1 = -1, c0 = n, c1 = -1;
        for (std::size_t d = 0; d < base_.dm_count(); ++d) {
            const DeformableMirror& dm = base_.dm(d);
            const int offset = base_.command_offset(d);
            for (int k = 0; k < dm.actuator_count(); ++k) {
                if (a(offset + k) == b(offset + k) || dm.is_dead(k)) continue;
                const InfluencePatch& p = dm.influence(k);
                if (p.values.size() == 0) continue;
                r0 = std::min<Eigen::Index>(r0, p.row0), r1 = std::max<Eigen::Index>(r1, p.row0 + p.values.rows());
                c0 = std::min<Eigen::Index>(c0, p.col0), c1 = std::max<Eigen::Index>(c1, p.col0 + p.values.cols());
            }
        }
        if (r1 < 0) return detail::Box{0, 0, 0, 0};
        if ((r1 - r0) * (c1 - c0) * 9 > n * n) return std::nullopt;
        return detail::Box{r0, r1 - r0, c0, c1 - c0};
    }

    /// The DMs' phase for command `a` less that for `b` (at the model's wavelength) on `box`.
    [[nodiscard]] Image phase_change(const Vector& a, const Vector& b, const detail::Box& box) const {
        Image out = Image::Zero(box.rows, box.cols);
        for (std::size_t d = 0; d < base_.dm_count(); ++d) {
            const DeformableMirror& dm = base_.dm(d);
            const int offset = base_.command_offset(d);
            for (int k = 0; k < dm.actuator_count(); ++k) {
                const double h = a(offset + k) - b(offset + k);
                if (h == 0.0 || dm.is_dead(k)) continue;
                const InfluencePatch& p = dm.influence(k);
                if (p.values.size() == 0) continue;
                out.block(p.row0 - box.row0, p.col0 - box.col0, p.values.rows(), p.values.cols()) += h * p.values;
            }
        }
        return out * (4.0 * pi / base_.wavelength_m());
    }

    /// Phasors per exposure and wavelength: one of all DMs in the pupil, else one per DM.
    [[nodiscard]] std::size_t phasors_per_wavelength() const { return base_.dms_in_pupil() ? 1 : base_.dm_count(); }

    [[nodiscard]] std::size_t wavelength_count() const {
        std::size_t n = 0;
        for (const auto& camera : cameras_) n += camera.models.size();
        return n;
    }

    /// Camera `c`'s image of exposure `e`.
    [[nodiscard]] const Image& camera_image(const Exposure& e, std::size_t c) const {
        if (!believed_band_) return e.image;
        detail::require_count(e.sub_band_images.size(), cameras_.size(), "ModelCalibration exposure sub_band_images",
                              "images (one per sub-band camera of the band)");
        return e.sub_band_images[c];
    }

    /// At most `iterations` L-BFGS iterations from `x0` (of cost `cost0`), and the best point seen with its cost;
    /// the iterations, evaluations and the reason it stopped added to `report`.
    std::pair<Vector, double> search(const Data& data, const Vector& x0, double cost0, int iterations, CalibrationReport& report,
                                     const CalibrationProgress& progress) const {
        Vector best = x0;
        double best_cost = cost0;
        if (iterations == 0) return {best, best_cost};
        auto objective = [&](const Vector& c, Vector& g) {
            const double f = evaluate(data, c, g);
            ++report.evaluations;
            if (f < best_cost) best_cost = f, best = c;
            if (progress) progress(best_cost);
            return f;
        };
        LBFGSpp::LBFGSParam<double> param;
        param.m = options_.memory;
        param.max_iterations = iterations;
        param.past = 5;
        param.delta = options_.tolerance;
        param.epsilon = 0;  // stop on the cost's progress (past, delta), not on the gradient's norm
        param.epsilon_rel = 0;
        param.max_linesearch = 40;
        param.linesearch = LBFGSpp::LBFGS_LINESEARCH_BACKTRACKING_STRONG_WOLFE;
        LBFGSpp::LBFGSSolver<double, LBFGSpp::LineSearchNocedalWright> solver(param);
        Vector x = x0;  // the solver's iterate; the best point seen is kept apart
        double fx = 0;
        std::string stop;
        try {
            const int done = solver.minimize(objective, x, fx);
            report.iterations += done;
            stop = done >= iterations ? "iteration limit" : "converged";
        } catch (const std::exception& e) {  // LBFGS++ reports a failed line search by throwing
            stop = e.what();
        }
        report.stop = report.stop.empty() ? stop : report.stop + ", then " + stop;
        return {best, best_cost};
    }

    Data prepare(const std::vector<Exposure>& exposures) const {
        detail::require(!exposures.empty(), "ModelCalibration exposures", "at least one exposure");
        const FocalGrid& grid = pixels_.image_grid();
        const auto n = static_cast<Eigen::Index>(exposures.size());
        const auto cameras = static_cast<Eigen::Index>(cameras_.size());
        const auto wavelengths = static_cast<Eigen::Index>(wavelength_count());
        Data d;
        d.measured.resize(pixels_.count(), n * cameras);
        d.weight.resize(pixels_.count(), n * cameras);
        const double read2 = options_.read_noise_e * options_.read_noise_e;
        const bool bad_map = options_.bad_pixels.size() > 0;
        for (const Exposure& e : exposures) {
            for (std::size_t c = 0; c < cameras_.size(); ++c)
                detail::require_shape(camera_image(e, c), grid.rows(), grid.cols(), "ModelCalibration exposure image");
            detail::require_count<Eigen::Index>(e.command.size(), base_.actuator_count(), "ModelCalibration exposure command",
                                                "heights (one per actuator)");
            detail::require(e.command.allFinite(), "ModelCalibration exposure command", "finite heights");
        }
        std::vector<double> scales;
        for (const auto& camera : cameras_) scales.insert(scales.end(), camera.phase_scales.begin(), camera.phase_scales.end());
        const auto factors = static_cast<Eigen::Index>(phasors_per_wavelength());
        // each exposure is wholly propagated, or a relative of the earlier wholly propagated one it differs least from
        std::vector<Eigen::Index> base_of(static_cast<std::size_t>(n));
        d.box.assign(static_cast<std::size_t>(n), detail::Box{0, 0, 0, 0});
        d.step.resize(static_cast<std::size_t>(n * wavelengths));
        for (Eigen::Index k = 0; k < n; ++k) {
            base_of[static_cast<std::size_t>(k)] = k;
            if (imaging_.empty()) continue;
            Eigen::Index best_area = -1;
            for (Eigen::Index j = 0; j < k; ++j) {
                if (base_of[static_cast<std::size_t>(j)] != j) continue;
                const auto box = changed_box(exposures[static_cast<std::size_t>(k)].command, exposures[static_cast<std::size_t>(j)].command);
                if (!box || (best_area >= 0 && box->rows * box->cols >= best_area)) continue;
                best_area = box->rows * box->cols;
                base_of[static_cast<std::size_t>(k)] = j;
                d.box[static_cast<std::size_t>(k)] = *box;
            }
        }
        for (Eigen::Index k = 0; k < n; ++k) {
            const Eigen::Index j = base_of[static_cast<std::size_t>(k)];
            if (j == k) d.groups.push_back({k});
            else for (auto& g : d.groups) if (g.front() == j) g.push_back(k);
        }
        d.dm_phasor.resize(static_cast<std::size_t>(n * wavelengths * factors));
#pragma omp parallel for schedule(dynamic)
        for (Eigen::Index k = 0; k < n; ++k) {
            const Eigen::Index j = base_of[static_cast<std::size_t>(k)];
            if (j != k) {
                const detail::Box& box = d.box[static_cast<std::size_t>(k)];
                if (box.rows == 0) continue;
                const Image dphi = phase_change(exposures[static_cast<std::size_t>(k)].command, exposures[static_cast<std::size_t>(j)].command, box);
                for (Eigen::Index l = 0; l < wavelengths; ++l) {
                    // exp(iθ) − 1 as −2·sin²(θ/2) + i·sin θ: no cancellation for the small phases of a probe's edge
                    const Image theta = scales[static_cast<std::size_t>(l)] * dphi;
                    Field step(box.rows, box.cols);
                    step.real() = -2.0 * (0.5 * theta).sin().square();
                    step.imag() = theta.sin();
                    d.step[static_cast<std::size_t>(k * wavelengths + l)] = std::move(step);
                }
                continue;
            }
            for (Eigen::Index f = 0; f < factors; ++f) {
                const Vector& command = exposures[static_cast<std::size_t>(k)].command;
                const Image phi = base_.dms_in_pupil() ? base_.dm_phase(command) : base_.dm_phase(command, static_cast<std::size_t>(f));
                for (Eigen::Index l = 0; l < wavelengths; ++l)
                    d.dm_phasor[static_cast<std::size_t>((k * wavelengths + l) * factors + f)] =
                        (Complex(0, scales[static_cast<std::size_t>(l)]) * phi.template cast<Complex>()).exp();
            }
        }
        for (Eigen::Index k = 0; k < n; ++k)
            for (Eigen::Index c = 0; c < cameras; ++c) {
                const Image& image = camera_image(exposures[static_cast<std::size_t>(k)], static_cast<std::size_t>(c));
                const double photons = options_.peak_photons * cameras_[static_cast<std::size_t>(c)].light;
                const Eigen::Index column = k * cameras + c;
                for (Eigen::Index p = 0; p < pixels_.count(); ++p) {
                    const Eigen::Index pixel = pixels_.pixels()[static_cast<std::size_t>(p)];
                    const double v = image(pixel);
                    const bool ok =
                        std::abs(v) <= std::numeric_limits<double>::max() && v < options_.saturation && !(bad_map && options_.bad_pixels(pixel));
                    d.measured(p, column) = ok ? v : 0.0;
                    d.weight(p, column) = ok ? photons * photons / (std::max(v, 0.0) * photons + read2 + 1.0) : 0.0;
                    d.count += ok ? 1.0 : 0.0;
                }
            }
        detail::require(d.count > 0, "ModelCalibration exposures", "images with some usable pixels in the fit region");
        return d;
    }

    /// The misfit ½·Σ w·(I − D)² of exposure `k`, wholly propagated, and into `backs` (one per camera wavelength)
    /// T_λk*·C_λ*[v_λ·w·(I − D)·E_λk] (see `evaluate`).
    template <class Phasors>
    double exposure_misfit(const Data& data, Eigen::Index k, const std::vector<Field>& w, const Phasors& phasors, const FocalGrid& focal,
                           std::vector<Field>& backs) const {
        const auto cameras = static_cast<Eigen::Index>(cameras_.size());
        const auto wavelengths = static_cast<Eigen::Index>(wavelength_count());
        const bool product = phasors_per_wavelength() == 1;
        double misfit = 0;
        std::size_t l = 0;  // the wavelength's index over every camera
        std::vector<ComplexVector> e;
        for (Eigen::Index cam = 0; cam < cameras; ++cam) {
            const auto& camera = cameras_[static_cast<std::size_t>(cam)];
            const std::size_t l0 = l;
            e.resize(camera.models.size());
            Eigen::ArrayXd intensity = Eigen::ArrayXd::Zero(pixels_.count());
            for (std::size_t s = 0; s < camera.models.size(); ++s, ++l) {
                const OpticalModel<C>& m = camera.models[s];
                const Field entrance = product && m.dms_in_pupil() ? Field(w[l] * data.dm_phasor[static_cast<std::size_t>(k * wavelengths) + l])
                                                                   : m.through_dms(w[l], phasors(k, l));
                e[s] = pixels_of(static_cast<std::size_t>(cam)).sample(detector_field(m, l, entrance)) * m.field_scale();
                intensity += camera.weights[s] * e[s].array().abs2();
            }
            const Eigen::ArrayXd residual = intensity - data.measured.col(k * cameras + cam).array();
            const Eigen::ArrayXd wr = data.weight.col(k * cameras + cam).array() * residual;
            misfit += 0.5 * (wr * residual).sum();
            l = l0;
            for (std::size_t s = 0; s < camera.models.size(); ++s, ++l) {
                const OpticalModel<C>& m = camera.models[s];
                const ComplexVector g = ((camera.weights[s] * wr).template cast<Complex>() * e[s].array()).matrix() * m.field_scale();
                const Field entrance = detector_field_adjoint(m, l, pixels_of(static_cast<std::size_t>(cam)).sample_adjoint(g, focal.rows(), focal.cols()));
                backs[l] = product && m.dms_in_pupil() ? Field(entrance * data.dm_phasor[static_cast<std::size_t>(k * wavelengths) + l].conjugate())
                                                       : m.through_dms_adjoint(entrance, phasors(k, l));
            }
        }
        return misfit;
    }

    /// The misfit and into `back` (one per camera wavelength) the sum over all exposures of their adjoint terms (see
    /// `evaluate`), with the relatives propagated as patches. A relative k of the wholly propagated j has
    /// T_k = T_j·(1 + s_k) with s_k zero off its box, so E_k = E_j + C[T_j·W·s_k] (a patch) and its adjoint term is
    /// T_j*·C*[g_k] + conj(T_j·s_k)·C*[g_k] on the box: each group has one whole adjoint propagation, of the sum of
    /// its exposures' g. The patches' Babinet terms of every group go through one matrix product per wavelength
    /// each way (`PatchImaging`), in which the region's Babinet modes are read once, not once per group.
    double patch_misfit(const Data& data, const std::vector<Field>& w, const FocalGrid& focal, std::vector<Field>& back) const {
        if constexpr (!patch_imaging_policy<C>) {
            throw Error("ModelCalibration: no patch propagation for this coronagraph");
        } else {
            const auto cameras = static_cast<Eigen::Index>(cameras_.size());
            const auto wavelengths = static_cast<Eigen::Index>(wavelength_count());
            const auto groups = static_cast<Eigen::Index>(data.groups.size());
            const Eigen::Index relatives = static_cast<Eigen::Index>(data.box.size()) - groups;
            std::vector<Eigen::Index> first_relative(static_cast<std::size_t>(groups) + 1, 0);  // the group's column of its first relative
            for (Eigen::Index g = 0; g < groups; ++g)
                first_relative[static_cast<std::size_t>(g + 1)] = first_relative[static_cast<std::size_t>(g)] +
                                                                  static_cast<Eigen::Index>(data.groups[static_cast<std::size_t>(g)].size()) - 1;
            std::vector<std::pair<std::size_t, std::size_t>> camera_of;  // (camera, wavelength within it) of each l
            for (std::size_t cam = 0; cam < cameras_.size(); ++cam)
                for (std::size_t s = 0; s < cameras_[cam].models.size(); ++s) camera_of.emplace_back(cam, s);
            const auto model_of = [&](std::size_t l) -> const OpticalModel<C>& { return cameras_[camera_of[l].first].models[camera_of[l].second]; };
            const auto phasor = [&](Eigen::Index k, std::size_t l) -> const Field& { return data.dm_phasor[static_cast<std::size_t>(k * wavelengths) + l]; };
            const auto step = [&](Eigen::Index k, std::size_t l) -> const Field& { return data.step[static_cast<std::size_t>(k * wavelengths) + l]; };
            const auto L = static_cast<std::size_t>(wavelengths);
            // the relatives' fields over the region and their Babinet coefficients, a column per relative
            std::vector<Eigen::MatrixXcd> fields(L), coefficients(L);
            for (std::size_t l = 0; l < L; ++l) {
                fields[l] = Eigen::MatrixXcd::Zero(imaging_[l]->pixels(), relatives);
                coefficients[l] = Eigen::MatrixXcd::Zero(imaging_[l]->coefficient_count(), relatives);
            }
            std::vector<std::vector<ComplexVector>> base_field(static_cast<std::size_t>(groups), std::vector<ComplexVector>(L));
#pragma omp parallel for schedule(dynamic)
            for (Eigen::Index g = 0; g < groups; ++g) {
                const auto& group = data.groups[static_cast<std::size_t>(g)];
                typename Imaging::Buffers buffers;
                for (std::size_t l = 0; l < L; ++l) {
                    const OpticalModel<C>& m = model_of(l);
                    const Field entrance = w[l] * phasor(group.front(), l);
                    base_field[static_cast<std::size_t>(g)][l] = pixels_of(camera_of[l].first).sample(m.coronagraph().detector_field(entrance)) * m.field_scale();
                    for (std::size_t i = 1; i < group.size(); ++i) {
                        const Eigen::Index k = group[i], q = first_relative[static_cast<std::size_t>(g)] + static_cast<Eigen::Index>(i) - 1;
                        const detail::Box& box = data.box[static_cast<std::size_t>(k)];
                        if (box.rows == 0) continue;
                        const FieldPatch patch{static_cast<int>(box.row0), static_cast<int>(box.col0),
                                               entrance.block(box.row0, box.col0, box.rows, box.cols) * step(k, l)};
                        imaging_[l]->direct(patch, fields[l].col(q), buffers);
                        if constexpr (lyot) imaging_[l]->babinet_coefficients(patch, coefficients[l].col(q));
                    }
                }
            }
            if constexpr (lyot)
                for (std::size_t l = 0; l < L; ++l) imaging_[l]->subtract_babinet(coefficients[l], fields[l]);
            // residuals, each group's whole adjoint propagation, and the relatives' adjoint values over the region
            std::vector<Eigen::MatrixXcd> adjoint_values(L);
            for (std::size_t l = 0; l < L; ++l) adjoint_values[l] = Eigen::MatrixXcd::Zero(imaging_[l]->pixels(), relatives);
            std::vector<std::vector<Field>> backs(static_cast<std::size_t>(groups), std::vector<Field>(L));
            std::vector<double> misfits(static_cast<std::size_t>(groups), 0.0);
#pragma omp parallel for schedule(dynamic)
            for (Eigen::Index g = 0; g < groups; ++g) {
                const auto& group = data.groups[static_cast<std::size_t>(g)];
                const auto column = [&](std::size_t i) { return first_relative[static_cast<std::size_t>(g)] + static_cast<Eigen::Index>(i) - 1; };
                std::size_t l = 0;
                for (Eigen::Index cam = 0; cam < cameras; ++cam) {
                    const auto& camera = cameras_[static_cast<std::size_t>(cam)];
                    const std::size_t l0 = l, count = camera.models.size();
                    const detail::CalibrationPixels& pixels = pixels_of(static_cast<std::size_t>(cam));
                    std::vector<std::vector<ComplexVector>> e(group.size(), std::vector<ComplexVector>(count));
                    std::vector<Eigen::ArrayXd> wr(group.size());
                    for (std::size_t i = 0; i < group.size(); ++i) {
                        Eigen::ArrayXd intensity = Eigen::ArrayXd::Zero(pixels_.count());
                        for (std::size_t s = 0; s < count; ++s) {
                            const ComplexVector& base = base_field[static_cast<std::size_t>(g)][l0 + s];
                            e[i][s] = i == 0 ? base : ComplexVector(base + pixels.sample_region(fields[l0 + s].col(column(i))) * model_of(l0 + s).field_scale());
                            intensity += camera.weights[s] * e[i][s].array().abs2();
                        }
                        const Eigen::Index k = group[i];
                        const Eigen::ArrayXd residual = intensity - data.measured.col(k * cameras + cam).array();
                        wr[i] = data.weight.col(k * cameras + cam).array() * residual;
                        misfits[static_cast<std::size_t>(g)] += 0.5 * (wr[i] * residual).sum();
                    }
                    for (std::size_t s = 0; s < count; ++s, ++l) {
                        const OpticalModel<C>& m = camera.models[s];
                        Field summed = Field::Zero(focal.rows(), focal.cols());
                        for (std::size_t i = 0; i < group.size(); ++i) {
                            const ComplexVector gi = ((camera.weights[s] * wr[i]).template cast<Complex>() * e[i][s].array()).matrix() * m.field_scale();
                            summed += pixels.sample_adjoint(gi, focal.rows(), focal.cols());
                            if (i > 0) adjoint_values[l].col(column(i)) = pixels.sample_region_adjoint(gi);
                        }
                        backs[static_cast<std::size_t>(g)][l] = m.coronagraph().detector_field_adjoint(summed) * phasor(group.front(), l).conjugate();
                    }
                }
            }
            std::vector<Eigen::MatrixXcd> coefficient_adjoints(L);
            if constexpr (lyot)
                for (std::size_t l = 0; l < L; ++l) coefficient_adjoints[l] = imaging_[l]->babinet_adjoint(adjoint_values[l]);
            // the relatives' box terms
#pragma omp parallel for schedule(dynamic)
            for (Eigen::Index g = 0; g < groups; ++g) {
                const auto& group = data.groups[static_cast<std::size_t>(g)];
                typename Imaging::Buffers buffers;
                for (std::size_t l = 0; l < L; ++l)
                    for (std::size_t i = 1; i < group.size(); ++i) {
                        const Eigen::Index k = group[i], q = first_relative[static_cast<std::size_t>(g)] + static_cast<Eigen::Index>(i) - 1;
                        const detail::Box& box = data.box[static_cast<std::size_t>(k)];
                        if (box.rows == 0) continue;
                        const int r0 = static_cast<int>(box.row0), c0 = static_cast<int>(box.col0);
                        Field x = imaging_[l]->direct_adjoint(adjoint_values[l].col(q), r0, c0, box.rows, box.cols, buffers);
                        if constexpr (lyot) imaging_[l]->add_coefficients_adjoint(coefficient_adjoints[l].col(q), r0, c0, box.rows, box.cols, x);
                        const auto tj = phasor(group.front(), l).block(box.row0, box.col0, box.rows, box.cols);
                        backs[static_cast<std::size_t>(g)][l].block(box.row0, box.col0, box.rows, box.cols) += x * (tj * step(k, l)).conjugate();
                    }
            }
            double misfit = 0;  // summed in group order: the same sums on any number of threads
            for (Eigen::Index g = 0; g < groups; ++g) {
                for (std::size_t l = 0; l < L; ++l) back[l] += backs[static_cast<std::size_t>(g)][l];
                misfit += misfits[static_cast<std::size_t>(g)];
            }
            return misfit;
        }
    }

    /// ½·Σ w·(I − D)² plus the prior, per data point, and its gradient. With W_λ = A·exp(α + i·s_λ·β) (s_λ = λ₀/λ)
    /// and T_λk the DMs of exposure k at λ (a linear map: the product by exp(i·s_λ·φ_k) in the pupil, the
    /// propagations through the DMs' planes otherwise), a camera's image I = Σ_λ v_λ·|σ_λ·C_λ[T_λk W_λ]|² (v_λ its
    /// spectrum), dJ = 2·Re Σ_λ conj(Γ_λ)·dW_λ for Γ_λ = Σ_k σ_λ·T_λk*·C_λ*[v_λ·w·(I − D)·E_λk], and
    /// dW_λ = W_λ·(dα + i·s_λ·dβ).
    double evaluate(const Data& data, const Vector& c, Vector& gradient) const {
        const Eigen::Index nb = basis_.size();
        const Aberrations ab = aberrations_for(c);
        const auto wavelengths = static_cast<Eigen::Index>(wavelength_count());
        std::vector<Field> w;  // the entrance field at every camera wavelength
        for (const auto& camera : cameras_)
            for (const double scale : camera.phase_scales)
                w.push_back(base_.amplitude_before_dms().template cast<Complex>() *
                            (ab.log_amplitude.template cast<Complex>() + Complex(0, scale) * ab.phase.template cast<Complex>()).exp());
        const std::size_t factors = phasors_per_wavelength();
        // the field entering the coronagraph, and the adjoint back to the pupil plane before the DMs: the phasor's
        // product in the pupil, the propagations to each DM's plane and back otherwise
        const auto phasors = [&](Eigen::Index k, std::size_t l) {
            return std::span<const Field>(data.dm_phasor).subspan((static_cast<std::size_t>(k * wavelengths) + l) * factors, factors);
        };
        const FocalGrid& focal = base_.focal_grid();
        const int n = base_.pupil_grid().size();
        std::vector<Field> back(static_cast<std::size_t>(wavelengths), Field::Zero(n, n));
        double misfit = 0;
        if (!imaging_.empty()) {
            misfit = patch_misfit(data, w, focal, back);
        } else {
            // One exposure per thread (its propagations are small products that one core runs best), in blocks whose
            // results are summed in exposure order: the same sums, to the last bit, on any number of threads.
            const auto exposures = static_cast<Eigen::Index>(data.groups.size());
            constexpr Eigen::Index block = 8;
            const auto slots = static_cast<std::size_t>(std::min(block, exposures));
            std::vector<std::vector<Field>> back_block(slots, std::vector<Field>(static_cast<std::size_t>(wavelengths)));
            std::vector<double> misfit_block(slots);
            for (Eigen::Index first = 0; first < exposures; first += block) {
                const Eigen::Index count = std::min(block, exposures - first);
#pragma omp parallel for schedule(dynamic)
                for (Eigen::Index b = 0; b < count; ++b)
                    misfit_block[static_cast<std::size_t>(b)] = exposure_misfit(data, first + b, w, phasors, focal, back_block[static_cast<std::size_t>(b)]);
                for (Eigen::Index b = 0; b < count; ++b) {
                    for (std::size_t l = 0; l < back.size(); ++l) back[l] += back_block[static_cast<std::size_t>(b)][l];
                    misfit += misfit_block[static_cast<std::size_t>(b)];
                }
            }
        }
        gradient = Vector::Zero(c.size());
        std::size_t l = 0;
        for (const auto& camera : cameras_)
            for (const double scale : camera.phase_scales) {
                const Field gw = back[l].conjugate() * w[l];
                gradient.head(nb) += basis_.project(-2.0 * scale * gw.imag());
                if (options_.fit_log_amplitude) gradient.tail(nb) += basis_.project(2.0 * gw.real());
                ++l;
            }
        const Vector pc = prior_precision_.cwiseProduct(c);
        double prior = 0.5 * c.dot(pc);
        gradient += pc;
        if (options_.prior == CalibrationOptions::Prior::power_law)
            for (int map = 0; map < 2; ++map) {
                if (map == 1 && !options_.fit_log_amplitude) continue;
                Image g;
                prior += 0.5 * gradient_precision_[static_cast<std::size_t>(map)] * gradient_energy(basis_.map(c.segment(map * nb, nb)), nullptr, &g);
                gradient.segment(map * nb, nb) += gradient_precision_[static_cast<std::size_t>(map)] * basis_.project(g);
            }
        gradient /= data.count;
        return (misfit + prior) / data.count;
    }

    /// Σ over neighbouring pixel pairs inside the entrance pupil of (m_a − m_b)², the number of pairs, and the
    /// gradient of half the sum.
    [[nodiscard]] double gradient_energy(const Image& m, double* pairs = nullptr, Image* gradient = nullptr) const {
        const Eigen::Index n = m.rows();
        double sum = 0, count = 0;
        if (gradient) *gradient = Image::Zero(n, n);
        for (Eigen::Index c = 0; c < n; ++c)
            for (Eigen::Index r = 0; r < n; ++r) {
                if (support_(r, c) == 0) continue;
                for (const auto& [dr, dc] : {std::pair<Eigen::Index, Eigen::Index>{1, 0}, {0, 1}}) {
                    const Eigen::Index r2 = r + dr, c2 = c + dc;
                    if (r2 >= n || c2 >= n || support_(r2, c2) == 0) continue;
                    const double d = m(r2, c2) - m(r, c);
                    sum += d * d;
                    count += 1;
                    if (gradient) (*gradient)(r2, c2) += d, (*gradient)(r, c) -= d;
                }
            }
        if (pairs) *pairs = count;
        return sum;
    }

    void require_coefficients(const Vector& c) const {
        detail::require_count(c.size(), 2 * basis_.size(), "ModelCalibration coefficients", "values (β's then α's, one per basis function each)");
        detail::require(c.allFinite(), "ModelCalibration coefficients", "finite values");
    }

    OpticalModel<C> base_;
    OpticalModel<C> believed_;
    CalibrationBasis basis_;
    CalibrationOptions options_;
    detail::CalibrationPixels pixels_;
    std::vector<detail::CalibrationPixels> camera_pixels_;  // over a band on a placed detector: each sub-band camera's registration
    Image support_;  // 1 where the entrance amplitude is non-zero
    Vector prior_precision_;
    std::array<double, 2> gradient_precision_ = {0, 0};
    Vector coefficients_;
    std::vector<detail::CalibrationCamera<C>> cameras_;
    // over a band: the band's model with the calibrated aberrations
    std::optional<typename detail::BandModelOf<C>::type> believed_band_;
    // the calibration `search_first_on` set (a copy of this one copies it too), and whether it is retired: its last
    // maps were not kept, or this model's refined maps fitted no better than it fitted itself (it then searches no
    // more; not in a loop's checkpoint: a resumed loop tries one coarse search again)
    detail::Owned<ModelCalibration> coarse_;
    bool coarse_rejected_ = false;
    // with patches: one per camera wavelength (immutable, shared by copies)
    std::vector<std::shared_ptr<const Imaging>> imaging_;
    // with single_precision: one per camera wavelength (immutable, shared by copies)
    std::vector<std::shared_ptr<const detail::SinglePrecisionImaging>> single_;
};

}  // namespace darkhole
