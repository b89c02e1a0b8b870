#pragma once
// Phase-mask coronagraphs (vortex, four-quadrant, or any `FocalPlanePhaseMask`): a mask that is not compact and is
// singular on the axis, applied by a multi-resolution Fourier transform.

#include <algorithm>
#include <cmath>
#include <string>
#include <utility>
#include <vector>

#include "darkhole/core/fft.hpp"
#include "darkhole/core/mft.hpp"
#include "darkhole/masks/fpm.hpp"
#include "darkhole/optics/coronagraph.hpp"

namespace darkhole {

/// How a phase mask is sampled. Level 0 is a padded FFT over the whole field the pupil sampling allows, with a
/// step of pixels_across / (`padding` · array side) λ/D; each further level is an MFT `refinement` times finer
/// over a window around the axis. Level k's part of the mask is the mask times W_k − W_(k+1), with W_k a radial
/// window that is 1 out to `inner_samples` steps of the coarser level and falls to 0 (raised cosine) over
/// `taper_samples` more, so the parts add up to the whole mask and each is smooth where its grid ends.
struct MultiScaleOptions {
    /// The FFT array's side over the pupil array's: the Lyot-plane field is periodic over that many arrays.
    double padding = 2.0;
    /// Finer MFT levels around the axis (0: the padded FFT alone).
    int levels = 3;
    /// Each finer level's sampling over the coarser one's.
    double refinement = 4.0;
    /// The flat part of each window, in samples of the coarser level; raised to 2·`angular_order` for masks
    /// whose phase winds faster.
    double inner_samples = 4.0;
    /// The window's taper, in samples of the coarser level.
    double taper_samples = 8.0;
};

namespace detail {

/// Raised-cosine radial window: 1 to `inner`, 0 from `outer`.
inline double radial_window(double r, double inner, double outer) {
    if (r <= inner) return 1.0;
    if (r >= outer) return 0.0;
    return 0.5 * (1.0 + std::cos(pi * (r - inner) / (outer - inner)));
}

/// The linear map of the pupil field through a focal-plane mask to the Lyot plane, Σ_k F_kᴴ·m_k·F_k over the
/// levels of `MultiScaleOptions` (F_0 a padded FFT sampled half a step off the axes, so no sample falls on the
/// axis or on a quadrant boundary; F_k MFTs), and its adjoint (the masks conjugated).
class MultiScaleFocalMask {
public:
    template <FocalPlanePhaseMask Mask>
    MultiScaleFocalMask(const PupilGrid& pupil, const Mask& mask, const MultiScaleOptions& options) {
        validate(options);
        n_ = pupil.size();
        fft_size_ = static_cast<int>(std::ceil(options.padding * n_ - 1e-9));
        fft_size_ += fft_size_ % 2;
        detail::require(fft_size_ <= PupilGrid::max_pixels, "MultiScaleOptions padding",
                        "a padded array of at most " + std::to_string(PupilGrid::max_pixels) + " pixels", fft_size_);
        fft_ = Fft2(fft_size_);
        const double inner = std::max(options.inner_samples, 2.0 * mask.angular_order());
        detail::require(inner + options.taper_samples < options.refinement * inner, "MultiScaleOptions",
                        "windows that nest: inner_samples + taper_samples < refinement · inner_samples (raised to "
                        "2·angular_order)", inner, " + ", options.taper_samples, " vs ", options.refinement, " x ", inner);
        // Level 0 in the FFT's order, at u_j = (j + 1/2)·du: the pupil is ramped by e^(−iπ·i/M) before and after.
        const double du0 = pupil.pixels_across() / static_cast<double>(fft_size_);
        std::vector<double> u(static_cast<std::size_t>(fft_size_));
        for (int j = 0; j < fft_size_; ++j) u[static_cast<std::size_t>(j)] = ((j < fft_size_ / 2 ? j : j - fft_size_) + 0.5) * du0;
        const auto window_of = [&](double step_coarser) {
            return std::pair{inner * step_coarser, (inner + options.taper_samples) * step_coarser};
        };
        const auto [in1, out1] = options.levels > 0 ? window_of(du0) : std::pair{-1.0, -1.0};
        fft_mask_.resize(fft_size_, fft_size_);
        for (int c = 0; c < fft_size_; ++c)
            for (int r = 0; r < fft_size_; ++r) {
                const double x = u[static_cast<std::size_t>(c)], y = u[static_cast<std::size_t>(r)];
                const double keep = options.levels > 0 ? 1.0 - radial_window(std::hypot(x, y), in1, out1) : 1.0;
                fft_mask_(r, c) = keep * Complex(mask.transmission(x, y));
            }
        Eigen::VectorXcd ramp(n_);
        for (int i = 0; i < n_; ++i) ramp(i) = std::polar(1.0, -pi * i / fft_size_);
        ramp_ = (ramp * ramp.transpose()).array();
        double step = du0;
        for (int k = 1; k <= options.levels; ++k) {
            const auto [inner_k, outer_k] = window_of(step);
            const double finer = step / options.refinement;
            const bool last = k == options.levels;
            const auto [inner_next, outer_next] = last ? std::pair{-1.0, -1.0} : window_of(finer);
            const int half = static_cast<int>(std::ceil(outer_k / finer)) + 1;
            const FocalGrid grid(1.0 / finer, 2 * half);
            const Image gx = grid.x(), gy = grid.y();
            Field m(grid.rows(), grid.cols());
            for (Eigen::Index c = 0; c < m.cols(); ++c)
                for (Eigen::Index r = 0; r < m.rows(); ++r) {
                    const double rho = std::hypot(gx(r, c), gy(r, c));
                    const double w = radial_window(rho, inner_k, outer_k) - (last ? 0.0 : radial_window(rho, inner_next, outer_next));
                    m(r, c) = w * Complex(mask.transmission(gx(r, c), gy(r, c)));
                }
            levels_.push_back({grid, Mft(pupil, grid), std::move(m)});
            step = finer;
        }
        finest_step_ = step;
    }

    /// The Lyot-plane field (before the stop) of the pupil field `e`.
    [[nodiscard]] Field apply(const Field& e) const { return run(e, false); }
    /// The adjoint map: ⟨apply(e), f⟩ = ⟨e, apply_adjoint(f)⟩.
    [[nodiscard]] Field apply_adjoint(const Field& f) const { return run(f, true); }

    /// The padded FFT's side.
    [[nodiscard]] int fft_size() const { return fft_size_; }
    /// The finest level's sampling step (λ/D).
    [[nodiscard]] double finest_step() const { return finest_step_; }
    /// The focal grid of each finer level.
    [[nodiscard]] std::vector<FocalGrid> level_grids() const {
        std::vector<FocalGrid> grids;
        for (const auto& level : levels_) grids.push_back(level.grid);
        return grids;
    }

private:
    struct Level {
        FocalGrid grid;
        Mft mft;
        Field mask;
    };

    static void validate(const MultiScaleOptions& o) {
        detail::require(std::isfinite(o.padding) && o.padding >= 1 && o.padding <= 16, "MultiScaleOptions padding",
                        "a padding in [1, 16]", o.padding);
        detail::require(o.levels >= 0 && o.levels <= 8, "MultiScaleOptions levels", "0 to 8 finer levels", o.levels);
        detail::require(std::isfinite(o.refinement) && o.refinement >= 2 && o.refinement <= 16, "MultiScaleOptions refinement",
                        "a refinement in [2, 16]", o.refinement);
        detail::require(std::isfinite(o.inner_samples) && o.inner_samples >= 1 && o.inner_samples <= 256,
                        "MultiScaleOptions inner_samples", "1 to 256 samples", o.inner_samples);
        detail::require(std::isfinite(o.taper_samples) && o.taper_samples >= 2 && o.taper_samples <= 256,
                        "MultiScaleOptions taper_samples", "2 to 256 samples", o.taper_samples);
    }

    [[nodiscard]] Field run(const Field& e, bool adjoint) const {
        detail::require_shape(e, n_, n_, "phase-mask coronagraph field");
        Field a = Field::Zero(fft_size_, fft_size_);
        a.topLeftCorner(n_, n_) = e * ramp_;
        fft_.forward(a);
        if (adjoint) a *= fft_mask_.conjugate();
        else a *= fft_mask_;
        fft_.backward(a);
        const double norm = 1.0 / (static_cast<double>(fft_size_) * fft_size_);
        Field out = a.topLeftCorner(n_, n_) * ramp_.conjugate() * norm;
        for (const auto& level : levels_) {
            Field f = level.mft.forward(e);
            if (adjoint) f *= level.mask.conjugate();
            else f *= level.mask;
            out += level.mft.inverse(f);
        }
        return out;
    }

    int n_ = 0, fft_size_ = 0;
    Fft2 fft_{1};
    Field fft_mask_;
    /// e^(−iπ·(r + c)/M) on the pupil array, before the FFT (its conjugate after).
    Field ramp_;
    std::vector<Level> levels_;
    double finest_step_ = 0;
};

}  // namespace detail

/// A coronagraph whose focal-plane mask is a phase mask (`VortexMask`, `FourQuadrantMask`, or a user's own
/// `FocalPlanePhaseMask`), followed by a Lyot stop. The mask is applied over the whole focal plane by
/// `detail::MultiScaleFocalMask`. With the defaults, a clear circular pupil of 128 pixels behind a 95 % Lyot stop
/// leaves 2.7e-10 of the off-axis peak from 3 to 15 λ/D through a charge-2 vortex, 1.5e-11 with 256 pixels: the
/// pixelated edge, not the transform (tests/optics/test_phase_masks.cpp).
template <FocalPlanePhaseMask Mask>
class PhaseMaskCoronagraph : public detail::LyotPlaneImaging {
public:
    /// The phase-mask coronagraph with `fpm` and `lyot_stop` on `pupil`, imaging on `detector`, sampled by `options`.
    PhaseMaskCoronagraph(const PupilGrid& pupil, const FocalGrid& detector, Mask fpm, const Image& lyot_stop,
                         const MultiScaleOptions& options = {})
        : LyotPlaneImaging(pupil, detector, lyot_stop), fpm_(std::move(fpm)), options_(options),
          to_lyot_(pupil, fpm_, options) {}

    /// The focal-plane mask.
    [[nodiscard]] const Mask& fpm() const { return fpm_; }
    /// The multi-scale sampling.
    [[nodiscard]] const MultiScaleOptions& sampling() const { return options_; }
    /// The multi-resolution transform through the mask.
    [[nodiscard]] const detail::MultiScaleFocalMask& focal_mask() const { return to_lyot_; }

    /// The Lyot-plane field before the stop.
    [[nodiscard]] Field lyot_plane_field(const Field& entrance) const {
        require_entrance(entrance);
        return to_lyot_.apply(entrance);
    }
    /// The field on the detector.
    [[nodiscard]] Field detector_field(const Field& entrance) const { return image_lyot_plane(lyot_plane_field(entrance)); }
    /// The adjoint of `detector_field`.
    [[nodiscard]] Field detector_field_adjoint(const Field& detector) const {
        return to_lyot_.apply_adjoint(lyot_plane_from_detector(detector));
    }
    /// The same optics at `ratio` times the wavelength: the mask as `Mask::at_wavelength_ratio` sees it, the
    /// detector's pixels fixed on the sky.
    [[nodiscard]] PhaseMaskCoronagraph at_wavelength_ratio(double ratio) const {
        return {pupil_grid(), focal_grid().at_wavelength_ratio(ratio), fpm_.at_wavelength_ratio(ratio), lyot_stop(), options_};
    }

private:
    Mask fpm_;
    MultiScaleOptions options_;
    detail::MultiScaleFocalMask to_lyot_;
};

/// The vortex coronagraph: a `VortexMask` of some charge and a Lyot stop.
using VortexCoronagraph = PhaseMaskCoronagraph<VortexMask>;
/// The four-quadrant phase-mask coronagraph.
using FourQuadrantCoronagraph = PhaseMaskCoronagraph<FourQuadrantMask>;

static_assert(AdjointCoronagraph<VortexCoronagraph>);
static_assert(ChromaticCoronagraph<VortexCoronagraph>);
static_assert(AdjointCoronagraph<FourQuadrantCoronagraph>);

}  // namespace darkhole
