#pragma once
// Coronagraph propagator policies: none (the PSF), perfect (reference), and Lyot (Babinet form; with an
// apodizer in the entrance amplitude it is the APLC).

#include "darkhole/core/mft.hpp"
#include "darkhole/masks/fpm.hpp"
#include "darkhole/masks/shapes.hpp"
#include "darkhole/optics/concepts.hpp"

namespace darkhole {

namespace detail {

/// What every policy shares: the Lyot stop and the transform from the Lyot plane to the detector.
class LyotPlaneImaging {
public:
    LyotPlaneImaging(const PupilGrid& pupil, const FocalGrid& detector, Image lyot_stop)
        : pupil_(pupil), detector_(detector), lyot_stop_(transmission_map(lyot_stop, pupil, "lyot_stop")),
          to_detector_(pupil, detector) {}

    [[nodiscard]] const PupilGrid& pupil_grid() const { return pupil_; }
    [[nodiscard]] const FocalGrid& focal_grid() const { return detector_; }
    [[nodiscard]] const Image& lyot_stop() const { return lyot_stop_; }
    /// The transform from the Lyot plane to the detector.
    [[nodiscard]] const Mft& detector_mft() const { return to_detector_; }
    [[nodiscard]] Field off_axis_field(const Field& entrance) const {
        return to_detector_.forward(entrance * lyot_stop_);
    }

protected:
    void require_entrance(const Field& entrance) const {
        require_shape(entrance, pupil_.size(), pupil_.size(), "coronagraph entrance field");
    }
    [[nodiscard]] Field image_lyot_plane(const Field& lyot_plane) const {
        return to_detector_.forward(lyot_plane * lyot_stop_);
    }
    /// The adjoint of `image_lyot_plane`: a detector field back to the Lyot plane, through the stop.
    [[nodiscard]] Field lyot_plane_from_detector(const Field& detector) const {
        return to_detector_.inverse(detector) * lyot_stop_;
    }

private:
    PupilGrid pupil_;
    FocalGrid detector_;
    Image lyot_stop_;
    Mft to_detector_;
};

}  // namespace detail

/// No coronagraph: the detector sees the (Lyot-stopped) pupil's PSF.
class NoCoronagraph : public detail::LyotPlaneImaging {
public:
    /// Imaging through `lyot_stop` (a clear stop by default).
    NoCoronagraph(const PupilGrid& pupil, const FocalGrid& detector, const Image& lyot_stop)
        : LyotPlaneImaging(pupil, detector, lyot_stop) {}
    /// The same with a clear Lyot stop.
    NoCoronagraph(const PupilGrid& pupil, const FocalGrid& detector)
        : NoCoronagraph(pupil, detector, Image::Ones(pupil.size(), pupil.size())) {}

    /// The field in the Lyot plane before the stop: the entrance field.
    [[nodiscard]] Field lyot_plane_field(const Field& entrance) const {
        require_entrance(entrance);
        return entrance;
    }
    /// The field on the detector.
    [[nodiscard]] Field detector_field(const Field& entrance) const {
        return image_lyot_plane(lyot_plane_field(entrance));
    }
    /// The adjoint of `detector_field`: ⟨detector_field(e), d⟩ = ⟨e, detector_field_adjoint(d)⟩.
    [[nodiscard]] Field detector_field_adjoint(const Field& detector) const { return lyot_plane_from_detector(detector); }
    /// The same optics at `ratio` times the wavelength (the detector's pixels fixed on the sky).
    [[nodiscard]] NoCoronagraph at_wavelength_ratio(double ratio) const {
        return {pupil_grid(), focal_grid().at_wavelength_ratio(ratio), lyot_stop()};
    }
};

/// Perfect coronagraph: removes exactly the projection of the field on the unaberrated entrance amplitude
/// (the coherent on-axis mode), so an unaberrated star leaves nothing. A reference for the other policies.
class PerfectCoronagraph : public detail::LyotPlaneImaging {
public:
    /// The coronagraph that removes `reference_amplitude`'s component, imaging through `lyot_stop`.
    PerfectCoronagraph(const PupilGrid& pupil, const FocalGrid& detector, const Image& reference_amplitude,
                       const Image& lyot_stop)
        : LyotPlaneImaging(pupil, detector, lyot_stop),
          reference_(transmission_map(reference_amplitude, pupil, "PerfectCoronagraph reference_amplitude")),
          reference_norm2_(reference_.square().sum()) {
        detail::require(reference_norm2_ > 0, "PerfectCoronagraph reference_amplitude", "a non-zero amplitude");
    }
    /// The same with a clear Lyot stop.
    PerfectCoronagraph(const PupilGrid& pupil, const FocalGrid& detector, const Image& reference_amplitude)
        : PerfectCoronagraph(pupil, detector, reference_amplitude, Image::Ones(pupil.size(), pupil.size())) {}

    /// The amplitude whose component is removed.
    [[nodiscard]] const Image& reference_amplitude() const { return reference_; }
    /// Σ reference², the projection's normalisation.
    [[nodiscard]] double reference_norm2() const { return reference_norm2_; }

    /// The Lyot-plane field: the entrance field less its projection on the reference amplitude.
    [[nodiscard]] Field lyot_plane_field(const Field& entrance) const {
        require_entrance(entrance);
        const Complex projection = (entrance * reference_).sum() / reference_norm2_;
        return entrance - projection * reference_.cast<Complex>();
    }
    /// The field on the detector.
    [[nodiscard]] Field detector_field(const Field& entrance) const {
        return image_lyot_plane(lyot_plane_field(entrance));
    }
    /// The adjoint of `detector_field` (the projection on the reference is self-adjoint).
    [[nodiscard]] Field detector_field_adjoint(const Field& detector) const {
        return lyot_plane_field(lyot_plane_from_detector(detector));
    }
    /// The same optics at `ratio` times the wavelength: it still removes the unaberrated star's mode.
    [[nodiscard]] PerfectCoronagraph at_wavelength_ratio(double ratio) const {
        return {pupil_grid(), focal_grid().at_wavelength_ratio(ratio), reference_, lyot_stop()};
    }

private:
    Image reference_;
    double reference_norm2_;
};

/// Lyot coronagraph with an opaque focal-plane disk in the Babinet form (Soummer et al. 2007): the Lyot-plane
/// field is E − B⁻¹[M·B[E]] with M the disk's area, so both transforms are small MFTs over the disk only. Each
/// kernel B to the mask grid is applied in low-rank form, B = A·Vᴴ (rank 20 of 71 for SPHERE, singular values
/// kept to 1e-13 of the largest), so B[E] = A_y·(V_yᴴ·E·conj(V_x))·A_xᵀ: the pupil-sized products shrink by the
/// rank's ratio to the mask grid, and a propagation costs about 0.6 of the full-kernel one.
class LyotCoronagraph : public detail::LyotPlaneImaging {
public:
    /// The Lyot coronagraph (APLC when the entrance field is apodized) with opaque disk `fpm` and `lyot_stop` on
    /// `pupil`, imaging on `detector`.
    LyotCoronagraph(const PupilGrid& pupil, const FocalGrid& detector, const OpaqueDisk& fpm, const Image& lyot_stop)
        : LyotPlaneImaging(pupil, detector, lyot_stop), fpm_(fpm), to_fpm_(pupil, fpm.area_grid()),
          fpm_area_(fpm.area()), kernel_y_(to_fpm_.kernel_y()), kernel_x_(to_fpm_.kernel_x()),
          vy_h_(kernel_y_.v.adjoint()), vx_c_(kernel_x_.v.conjugate()), ax_c_(kernel_x_.a.conjugate()) {}

    /// The focal-plane mask.
    [[nodiscard]] const OpaqueDisk& fpm() const { return fpm_; }
    /// The transform from the entrance pupil to the mask's area grid.
    [[nodiscard]] const Mft& fpm_mft() const { return to_fpm_; }
    /// The blocked area on the mask's small grid: 1 inside the disk, 0 outside, grey at the edge.
    [[nodiscard]] const Image& fpm_area() const { return fpm_area_; }
    /// The low-rank form of `fpm_mft()`'s kernel along y.
    [[nodiscard]] const detail::LowRankKernel& fpm_kernel_y() const { return kernel_y_; }
    /// The low-rank form of `fpm_mft()`'s kernel along x.
    [[nodiscard]] const detail::LowRankKernel& fpm_kernel_x() const { return kernel_x_; }

    /// The Lyot-plane field before the stop (Babinet: the entrance field less the light the disk blocks).
    [[nodiscard]] Field lyot_plane_field(const Field& entrance) const {
        require_entrance(entrance);
        // B⁻¹[M·B[E]] = V_y·Ẑ·V_xᵀ with Ẑ = A_yᴴ·(M·(A_y·Y·A_xᵀ))·conj(A_x) and Y = V_yᴴ·E·conj(V_x)
        const Eigen::MatrixXcd y = vy_h_ * (entrance.matrix() * vx_c_);
        const Eigen::MatrixXcd on_mask = (kernel_y_.a * y * kernel_x_.a.transpose()).array() * fpm_area_;
        const Eigen::MatrixXcd z = kernel_y_.a.adjoint() * on_mask * ax_c_;
        Field out = entrance;
        out.matrix().noalias() -= kernel_y_.v * (z * kernel_x_.v.transpose());
        return out;
    }
    /// The field on the detector.
    [[nodiscard]] Field detector_field(const Field& entrance) const {
        return image_lyot_plane(lyot_plane_field(entrance));
    }
    /// The adjoint of `detector_field`: E ↦ E − B⁻¹[M·B[E]] is self-adjoint (M is real and B⁻¹ is B's adjoint).
    [[nodiscard]] Field detector_field_adjoint(const Field& detector) const {
        return lyot_plane_field(lyot_plane_from_detector(detector));
    }
    /// The same optics at `ratio` times the wavelength: the disk, fixed in size, covers `ratio` times fewer λ/D,
    /// and the detector's pixels, fixed on the sky, `ratio` times fewer too.
    [[nodiscard]] LyotCoronagraph at_wavelength_ratio(double ratio) const {
        return {pupil_grid(), focal_grid().at_wavelength_ratio(ratio), fpm_.at_wavelength_ratio(ratio), lyot_stop()};
    }

private:
    OpaqueDisk fpm_;
    Mft to_fpm_;
    Image fpm_area_;
    detail::LowRankKernel kernel_y_, kernel_x_;
    Eigen::MatrixXcd vy_h_, vx_c_, ax_c_;
};

static_assert(AdjointCoronagraph<NoCoronagraph>);
static_assert(AdjointCoronagraph<PerfectCoronagraph>);
static_assert(AdjointCoronagraph<LyotCoronagraph>);

}  // namespace darkhole
