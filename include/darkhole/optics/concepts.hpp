#pragma once
// The concept every coronagraph propagator policy satisfies.

#include <concepts>

#include "darkhole/core/grid.hpp"

namespace darkhole {

/// A coronagraph propagator: a linear map from an entrance-pupil field to a detector field.
///
/// Valid expressions, for `const C c` and an entrance field `e` on `c.pupil_grid()`:
/// - `c.pupil_grid()`, `c.focal_grid()`: the entrance sampling and the detector sampling;
/// - `c.lyot_plane_field(e)`: the field arriving on the Lyot stop (before it);
/// - `c.detector_field(e)`: the coronagraphic field on the detector, in the MFT's energy-conserving units;
/// - `c.off_axis_field(e)`: the same optics without the focal-plane mask (for the normalisation);
/// - `c.lyot_stop()`: the Lyot-stop transmission.
/// Semantics: every map is linear in `e`; `detector_field` = MFT[lyot_plane_field(e) · lyot_stop].
template <class C>
concept Coronagraph = requires(const C& c, const Field& e) {
    { c.pupil_grid() } -> std::convertible_to<PupilGrid>;
    { c.focal_grid() } -> std::convertible_to<FocalGrid>;
    { c.lyot_plane_field(e) } -> std::convertible_to<Field>;
    { c.detector_field(e) } -> std::convertible_to<Field>;
    { c.off_axis_field(e) } -> std::convertible_to<Field>;
    { c.lyot_stop() } -> std::convertible_to<const Image&>;
};

/// A coronagraph that also offers the adjoint of its detector map, for gradients through it (model calibration).
///
/// Valid expression, for `const C c` and a detector field `d` on `c.focal_grid()`:
/// - `c.detector_field_adjoint(d)`: an entrance-pupil field with ⟨c.detector_field(e), d⟩ = ⟨e, c.detector_field_adjoint(d)⟩
///   for every entrance field `e` (⟨a, b⟩ = Σ conj(a)·b).
template <class C>
concept AdjointCoronagraph = Coronagraph<C> && requires(const C& c, const Field& d) {
    { c.detector_field_adjoint(d) } -> std::convertible_to<Field>;
};

/// A coronagraph that can be seen at another wavelength: the physical optics kept, the sampled ones rescaled.
///
/// Valid expression, for `const C c` and a wavelength ratio `r` (new wavelength / this one's):
/// - `c.at_wavelength_ratio(r)`: the same pupil grid, stops and masks at r times the wavelength; on its detector
///   grid a pixel spans the same angle (so r times more pixels per λ/D), and a focal-plane mask of fixed size spans
///   r times fewer λ/D.
template <class C>
concept ChromaticCoronagraph = Coronagraph<C> && requires(const C& c, double r) {
    { c.at_wavelength_ratio(r) } -> std::convertible_to<C>;
};

}  // namespace darkhole
