#pragma once
// The optical model of a coronagraph bench: entrance field A·exp(α + iβ) through one or more DMs (in the pupil
// or out of it, with Fresnel propagation between them) and a coronagraph policy to the detector, normalised by the
// peak of the off-axis PSF.

#include <algorithm>
#include <memory>
#include <numeric>
#include <span>
#include <string>
#include <utility>
#include <vector>

#include "darkhole/dm/deformable_mirror.hpp"
#include "darkhole/optics/aberrations.hpp"
#include "darkhole/optics/coronagraph.hpp"
#include "darkhole/optics/fresnel.hpp"

namespace darkhole {

/// A DM and the distance (m) of its plane from the entrance pupil plane along the beam: 0 in the pupil,
/// negative before it (the light meets the DM before the pupil plane), positive after it.
struct PlacedDm {
    /// The DM.
    DeformableMirror dm;
    /// Its distance from the pupil plane along the beam, m.
    double distance_m = 0.0;
};

/// A patch of a field on the pupil grid: `values` cover rows [row0, row0 + values.rows()) and columns
/// [col0, col0 + values.cols()).
struct FieldPatch {
    /// First pupil row the patch covers.
    int row0 = 0;
    /// First pupil column the patch covers.
    int col0 = 0;
    /// The field on the rows and columns it covers.
    Field values;
};

/// The light through the DMs for one command: `after[i]` the field just after DM i (command order), in DM i's
/// plane, and `phase_factor[i]` = exp(iφ_i) its phase factor. What the Jacobian of an out-of-pupil DM linearises around.
struct DmPlaneFields {
    /// The field just after each DM, in its plane.
    std::vector<Field> after;
    /// Each DM's phase factor exp(iφ).
    std::vector<Field> phase_factor;
    /// Whether DM i is flat (its phase factor 1 everywhere).
    std::vector<bool> flat;
};

/// A coronagraph, the pupil, an apodizer, DMs and aberrations at one wavelength. The light meets, in order: the
/// entrance pupil with its aberrations A_pupil·exp(α + iβ); each DM in the order of their planes along the beam
/// (ascending distance from the pupil; DMs in one plane in the order given), propagated from plane to plane
/// (`FresnelPropagator`), its phase exp(iφ) with φ = 4π/λ·surface; the propagation back to the pupil plane; the
/// apodizer; the coronagraph. A command is the DMs' commands concatenated in the order given (DM 0's actuators
/// first), whatever order the light meets them in (`light_order`).
/// Detector fields are normalised so that |E|² is the normalised intensity: image / peak of the off-axis PSF
/// (same pupil, apodizer and Lyot stop, no focal-plane mask), the peak taken on the optical axis.
/// Immutable after construction, so it can be shared between threads for reading.
template <Coronagraph C>
class OpticalModel {
public:
    /// One DM in the pupil plane, `entrance_amplitude` the pupil times the apodizer.
    OpticalModel(C coronagraph, const Image& entrance_amplitude, DeformableMirror dm, double wavelength_m,
                 Aberrations aberrations = {})
        : OpticalModel(std::move(coronagraph), entrance_amplitude, Image(), {PlacedDm{std::move(dm), 0.0}}, 0.0,
                       wavelength_m, std::move(aberrations), "OpticalModel entrance_amplitude") {}

    /// DMs `dms` in command order, between the pupil and the apodizer (an empty apodizer: none).
    /// `beam_diameter_m` is the pupil's diameter on the DMs, needed (positive) once a DM is out of the pupil;
    /// `pupil_argument` is how errors about the pupil name it.
    OpticalModel(C coronagraph, const Image& pupil, const Image& apodizer, std::vector<PlacedDm> dms,
                 double beam_diameter_m, double wavelength_m, Aberrations aberrations = {},
                 std::string_view pupil_argument = "OpticalModel pupil")
        : coronagraph_(std::move(coronagraph)),
          pupil_(transmission_map(pupil, coronagraph_.pupil_grid(), pupil_argument)),
          dms_(std::move(dms)), beam_diameter_m_(beam_diameter_m), wavelength_m_(wavelength_m) {
        detail::require(std::isfinite(wavelength_m) && wavelength_m > 0, "OpticalModel wavelength_m",
                        "a positive wavelength in metres", wavelength_m);
        if (apodizer.size() > 0) apodizer_ = transmission_map(apodizer, coronagraph_.pupil_grid(), "OpticalModel apodizer");
        amplitude_ = apodizer_.size() > 0 ? Image(pupil_ * apodizer_) : pupil_;
        set_dms();
        set_aberrations(std::move(aberrations));
        // The off-axis PSF peaks on the axis for a real, centred amplitude; the MFT to the axis is a plain sum.
        const FocalGrid& focal = coronagraph_.focal_grid();
        const double scale = coronagraph_.pupil_grid().pixel_size() * focal.pixel_size();
        const double peak_field = scale * (amplitude_ * coronagraph_.lyot_stop()).sum();
        detail::require(peak_field > 0, pupil_argument,
                        "an amplitude that passes the Lyot stop (zero off-axis peak)");
        field_scale_ = 1.0 / peak_field;
    }

    /// The coronagraph policy.
    [[nodiscard]] const C& coronagraph() const { return coronagraph_; }
    /// DM 0, the first of the command (the only one of a one-DM model).
    [[nodiscard]] const DeformableMirror& dm() const { return dms_.front().dm; }
    /// DM `i`, in command order.
    [[nodiscard]] const DeformableMirror& dm(std::size_t i) const { return dms_.at(checked_dm(i)).dm; }
    /// The number of DMs.
    [[nodiscard]] std::size_t dm_count() const { return dms_.size(); }
    /// The DMs (command indices) in the order the light meets them.
    [[nodiscard]] const std::vector<std::size_t>& light_order() const { return light_; }
    /// DM `i`'s distance from the pupil plane (m).
    [[nodiscard]] double dm_distance_m(std::size_t i) const { return dms_.at(checked_dm(i)).distance_m; }
    /// The pupil's diameter on the DMs (m); 0 if never given (every DM in the pupil).
    [[nodiscard]] double beam_diameter_m() const { return beam_diameter_m_; }
    /// True when every DM sits in the pupil plane (no propagation between them).
    [[nodiscard]] bool dms_in_pupil() const { return in_pupil_; }
    /// Where DM `i`'s heights start in a command.
    [[nodiscard]] int command_offset(std::size_t i) const { return offsets_.at(checked_dm(i)); }
    /// The length of a command: all actuators of all DMs.
    [[nodiscard]] int actuator_count() const { return offsets_.back(); }
    /// Command indices of the actuators that follow their command, DM by DM, ascending.
    [[nodiscard]] const std::vector<int>& active_actuators() const { return active_; }
    /// DM `i`'s part of `command`.
    [[nodiscard]] Vector dm_command(const Vector& command, std::size_t i) const {
        require_command(command, "OpticalModel::dm_command command");
        return command.segment(command_offset(i), dm(i).actuator_count());
    }
    /// `dm_command` for DM `i` placed in an otherwise flat command of this model.
    [[nodiscard]] Vector command_for_dm(const Vector& dm_command, std::size_t i) const {
        detail::require_count<Eigen::Index>(dm_command.size(), dm(i).actuator_count(), "OpticalModel::command_for_dm dm_command",
                                            "heights (one per actuator of the DM)");
        Vector full = flat_command();
        full.segment(command_offset(i), dm_command.size()) = dm_command;
        return full;
    }

    /// The pupil grid.
    [[nodiscard]] const PupilGrid& pupil_grid() const { return coronagraph_.pupil_grid(); }
    /// The detector grid.
    [[nodiscard]] const FocalGrid& focal_grid() const { return coronagraph_.focal_grid(); }
    /// The pupil times the apodizer.
    [[nodiscard]] const Image& entrance_amplitude() const { return amplitude_; }
    /// The amplitude of the field before the DMs: the pupil times the apodizer when every DM is in the pupil (it
    /// commutes with them), the pupil alone otherwise (the apodizer comes after the DMs).
    [[nodiscard]] const Image& amplitude_before_dms() const { return in_pupil_ ? amplitude_ : pupil_; }
    /// The model's aberrations (none for the controller's ideal model).
    [[nodiscard]] const Aberrations& aberrations() const { return aberrations_; }
    /// The wavelength, m.
    [[nodiscard]] double wavelength_m() const { return wavelength_m_; }
    /// Multiplies a raw detector field into normalised units (1 / field at the off-axis peak).
    [[nodiscard]] double field_scale() const { return field_scale_; }
    /// A command of all zeros (the DMs at rest).
    [[nodiscard]] Vector flat_command() const { return Vector::Zero(actuator_count()); }

    /// This model with other aberrations: the simulated "truth" shares everything else with the model.
    [[nodiscard]] OpticalModel with_aberrations(Aberrations aberrations) const {
        OpticalModel copy = *this;
        copy.set_aberrations(std::move(aberrations));
        return copy;
    }

    /// The same pupil, apodizer, DMs (with their distances) and aberrations in front of another coronagraph
    /// policy `coronagraph` on the same pupil grid: the same optics imaged on a placed detector, say.
    template <Coronagraph D>
    [[nodiscard]] OpticalModel<D> with_coronagraph(D coronagraph) const {
        detail::require(coronagraph.pupil_grid() == pupil_grid(), "OpticalModel::with_coronagraph coronagraph", "a coronagraph on the model's pupil grid");
        return {std::move(coronagraph), pupil_, apodizer_, dms_, beam_diameter_m_, wavelength_m_, aberrations_};
    }

    /// The same bench at `wavelength_m`: pupil, apodizer, stops, masks, DMs and their distances are physical and
    /// stay; what is sampled in λ/D follows (see `ChromaticCoronagraph`); the aberration phase, an optical path,
    /// scales as this wavelength over the new one, and the log-amplitude stays. The normalisation is the new
    /// wavelength's own off-axis peak.
    [[nodiscard]] OpticalModel at_wavelength(double wavelength_m) const
        requires ChromaticCoronagraph<C>
    {
        detail::require(std::isfinite(wavelength_m) && wavelength_m > 0, "OpticalModel::at_wavelength wavelength_m",
                        "a positive wavelength in metres", wavelength_m);
        const double ratio = wavelength_m / wavelength_m_;
        return {coronagraph_.at_wavelength_ratio(ratio), pupil_, apodizer_, dms_, beam_diameter_m_, wavelength_m,
                {.log_amplitude = aberrations_.log_amplitude, .phase = aberrations_.phase / ratio}};
    }

    /// DM phase φ = 4π/λ · surface (reflection doubles the surface), every DM's summed: only for DMs in the pupil.
    [[nodiscard]] Image dm_phase(const Vector& command) const {
        detail::require(in_pupil_, "OpticalModel::dm_phase", "a model whose DMs are all in the pupil (else use dm_phase(command, i))");
        if (dms_.size() == 1) return dm().surface(command) * (4.0 * pi / wavelength_m_);
        Image phi = Image::Zero(pupil_grid().size(), pupil_grid().size());
        for (std::size_t i = 0; i < dms_.size(); ++i) phi += dm_phase(command, i);
        return phi;
    }
    /// DM `i`'s phase, in its own plane.
    [[nodiscard]] Image dm_phase(const Vector& command, std::size_t i) const {
        return dm(i).surface(dm_command(command, i)) * (4.0 * pi / wavelength_m_);
    }
    /// The aberrated entrance field without the DMs, A·exp(α + iβ) (A the pupil times the apodizer when every DM
    /// is in the pupil, the pupil alone otherwise).
    [[nodiscard]] const Field& aberrated_field() const { return aberrated_; }
    /// The field entering the coronagraph with the DMs at `command`.
    [[nodiscard]] Field entrance_field(const Vector& command) const {
        if (in_pupil_) {
            const Image phi = dm_phase(command);
            return aberrated_ * (Complex(0.0, 1.0) * phi.cast<Complex>()).exp();
        }
        const DmPlaneFields through = dm_plane_fields(command);
        return after_dms(through.after[light_.back()], dms_.size(), through);
    }
    /// A field `u` in the pupil plane before the DMs, carried through every DM (`phase_factor[i]` = exp(iφ_i), in
    /// command order) and back to the pupil plane, then through the apodizer if it comes after them: the entrance
    /// field is `through_dms(aberrated_field(), dm_plane_fields(command).phase_factor)`.
    [[nodiscard]] Field through_dms(Field u, std::span<const Field> phase_factor) const {
        detail::require_count(phase_factor.size(), dms_.size(), "OpticalModel::through_dms phase_factor", "phase factors (one per DM)");
        return carry_through(std::move(u), 0, phase_factor);
    }
    /// The adjoint of `through_dms` in its field, for the same phase factors.
    [[nodiscard]] Field through_dms_adjoint(Field g, std::span<const Field> phase_factor) const {
        detail::require_count(phase_factor.size(), dms_.size(), "OpticalModel::through_dms_adjoint phase_factor", "phase factors (one per DM)");
        if (apodize_after_dms()) g *= apodizer_;
        if (to_plane_.back()) g = to_plane_.back()->adjoint(g);
        for (std::size_t k = dms_.size(); k-- > 0;) {
            g *= phase_factor[light_[k]].conjugate();
            if (to_plane_[k]) g = to_plane_[k]->adjoint(g);
        }
        return g;
    }
    /// The field after each DM and each DM's phase factor, for `command`.
    [[nodiscard]] DmPlaneFields dm_plane_fields(const Vector& command) const {
        require_command(command, "OpticalModel::dm_plane_fields command");
        const std::size_t n = dms_.size();
        DmPlaneFields out{std::vector<Field>(n), std::vector<Field>(n), std::vector<bool>(n)};
        Field u = aberrated_;
        for (std::size_t k = 0; k < n; ++k) {
            const std::size_t i = light_[k];
            if (to_plane_[k]) u = (*to_plane_[k])(u);
            const Image phi = dm_phase(command, i);
            out.flat[i] = (phi == 0.0).all();
            out.phase_factor[i] = (Complex(0.0, 1.0) * phi.template cast<Complex>()).exp();
            u *= out.phase_factor[i];
            out.after[i] = u;
        }
        return out;
    }
    /// The change of the field entering the coronagraph per metre of surface on actuator `index` (a command
    /// index), divided by i·4π/λ, on the whole pupil grid: DM i's influence times the field after DM i, carried
    /// through the DMs the light meets later and the propagations. The reference for `actuator_patch`.
    [[nodiscard]] Field actuator_field(const DmPlaneFields& through, int index) const {
        const auto [i, local] = locate(index);
        const InfluencePatch& patch = dms_[i].dm.influence(local);
        const int n = pupil_grid().size();
        Field x = Field::Zero(n, n);
        x.block(patch.row0, patch.col0, patch.values.rows(), patch.values.cols()) =
            through.after[i].block(patch.row0, patch.col0, patch.values.rows(), patch.values.cols()) * patch.values;
        return after_dms(x, position_[i] + 1, through);
    }
    /// `actuator_field` where it is not zero: an influence function spreads over z by at most the propagations'
    /// lateral walk, so the change lives in a box around the actuator of `box_size(i)` pixels, propagated with
    /// FFTs of that size (what the fast Jacobian of an out-of-pupil DM does per actuator). In the pupil it is
    /// exactly the influence patch times the field.
    [[nodiscard]] FieldPatch actuator_patch(const DmPlaneFields& through, int index) const {
        const auto [i, local] = locate(index);
        const InfluencePatch& patch = dms_[i].dm.influence(local);
        const Eigen::Index rows = patch.values.rows(), cols = patch.values.cols();
        if (rows == 0 || cols == 0) return {patch.row0, patch.col0, Field()};
        const Field x = through.after[i].block(patch.row0, patch.col0, rows, cols) * patch.values;
        // From a DM in the pupil through flat DMs back to the pupil the propagations cancel (P₋z·P_z = 1, up to the
        // little light the array loses at its edge): the column is the patch, as for a DM in the pupil.
        const std::size_t at = position_[i];
        bool propagates = false, later_flat = true;
        for (std::size_t k = at + 1; k <= dms_.size(); ++k) propagates = propagates || to_plane_[k];
        for (std::size_t k = at + 1; k < dms_.size(); ++k) later_flat = later_flat && through.flat[light_[k]];
        if (!propagates || (dms_[i].distance_m == 0.0 && later_flat)) {
            FieldPatch out{patch.row0, patch.col0, x};
            for (std::size_t k = at + 1; k < dms_.size(); ++k) out.values *= through.phase_factor[light_[k]].block(patch.row0, patch.col0, rows, cols);
            if (apodize_after_dms()) out.values *= apodizer_.block(patch.row0, patch.col0, rows, cols);
            return out;
        }
        // the box, centred on the patch, spans [r0, r0 + m) × [c0, c0 + m) of the (unbounded) pupil plane
        const PropagationBox& pbox = boxes_[i];
        const int m = pbox.size, n = pupil_grid().size();
        const int r0 = patch.row0 + static_cast<int>(rows) / 2 - m / 2, c0 = patch.col0 + static_cast<int>(cols) / 2 - m / 2;
        const int rr0 = std::max(r0, 0), rr1 = std::min(r0 + m, n), cc0 = std::max(c0, 0), cc1 = std::min(c0 + m, n);
        Field box = Field::Zero(m, m);
        box.block(patch.row0 - r0, patch.col0 - c0, rows, cols) = x;
        const auto on_grid = [&](const Field& map) { return map.block(rr0, cc0, rr1 - rr0, cc1 - cc0); };
        const auto crop = [&] {  // light outside the grid is lost, as in the full propagation
            Field kept = box.block(rr0 - r0, cc0 - c0, rr1 - rr0, cc1 - cc0);
            box.setZero();
            box.block(rr0 - r0, cc0 - c0, rr1 - rr0, cc1 - cc0) = kept;
        };
        const auto propagate = [&](std::size_t step) {
            pbox.fft->forward(box);
            box *= *pbox.transfer[step];
            pbox.fft->backward(box);
            box /= static_cast<double>(m) * m;
            crop();
        };
        for (std::size_t k = at + 1; k < dms_.size(); ++k) {
            if (to_plane_[k]) propagate(k);
            box.block(rr0 - r0, cc0 - c0, rr1 - rr0, cc1 - cc0) *= on_grid(through.phase_factor[light_[k]]);
        }
        if (to_plane_.back()) propagate(dms_.size());
        FieldPatch out{rr0, cc0, box.block(rr0 - r0, cc0 - c0, rr1 - rr0, cc1 - cc0)};
        if (apodize_after_dms()) out.values *= on_grid(apodizer_);
        return out;
    }
    /// The change of the field entering the coronagraph, divided by i·4π/λ, for small changes `surfaces[i]` (m) of
    /// each DM's surface (command order) around the light of `through`: each change times the field after its DM,
    /// carried through the DMs the light meets later and back to the pupil plane, all summed. One pass with one
    /// propagation per plane: `actuator_field` for every actuator at once, weighted by its height.
    [[nodiscard]] Field surface_change_field(const DmPlaneFields& through, std::span<const Image> surfaces) const {
        detail::require_count(surfaces.size(), dms_.size(), "OpticalModel::surface_change_field surfaces", "surface maps (one per DM)");
        const int n = pupil_grid().size();
        Field u = Field::Zero(n, n);
        for (std::size_t k = 0; k < dms_.size(); ++k) {
            const std::size_t i = light_[k];
            detail::require_shape(surfaces[i], n, n, "OpticalModel::surface_change_field surfaces");
            if (to_plane_[k]) u = (*to_plane_[k])(u);
            u *= through.phase_factor[i];
            u += through.after[i] * surfaces[i];
        }
        if (to_plane_.back()) u = (*to_plane_.back())(u);
        if (apodize_after_dms()) u *= apodizer_;
        return u;
    }
    /// The adjoint of `surface_change_field` for real surfaces: per DM (command order), the map w_i with
    /// Re⟨surface_change_field(through, s), g⟩ = Σ_i Σ s_i·w_i for every set of surfaces s (⟨a, b⟩ = Σ conj(a)·b).
    [[nodiscard]] std::vector<Image> surface_change_adjoint(const DmPlaneFields& through, Field g) const {
        detail::require_shape(g, pupil_grid().size(), pupil_grid().size(), "OpticalModel::surface_change_adjoint field");
        std::vector<Image> w(dms_.size());
        if (apodize_after_dms()) g *= apodizer_;
        if (to_plane_.back()) g = to_plane_.back()->adjoint(g);
        for (std::size_t k = dms_.size(); k-- > 0;) {
            const std::size_t i = light_[k];
            w[i] = (through.after[i].conjugate() * g).real();
            if (k == 0) break;  // nothing is read before the first DM
            g *= through.phase_factor[i].conjugate();
            if (to_plane_[k]) g = to_plane_[k]->adjoint(g);
        }
        return w;
    }

    /// The side of the boxes `actuator_patch` propagates DM `i`'s actuators in (0 when the light meets no
    /// propagation after DM `i`).
    [[nodiscard]] int box_size(std::size_t i) const { return boxes_.empty() ? 0 : boxes_.at(checked_dm(i)).size; }

    /// The normalised coronagraphic field on the detector for `command`.
    [[nodiscard]] Field detector_field(const Vector& command) const {
        return coronagraph_.detector_field(entrance_field(command)) * field_scale_;
    }
    /// Normalised coronagraphic intensity for `command`.
    [[nodiscard]] Image normalized_intensity(const Vector& command) const {
        return detector_field(command).abs2();
    }
    /// The normalised off-axis PSF (no focal-plane mask, no aberrations, DMs at rest): 1 on the axis.
    [[nodiscard]] Image off_axis_psf() const {
        return (coronagraph_.off_axis_field(amplitude_.cast<Complex>()) * field_scale_).abs2();
    }
    /// Fraction of the entrance pupil's energy an off-axis source keeps through apodizer and Lyot stop.
    [[nodiscard]] double off_axis_throughput(const Image& pupil) const {
        transmission_map(pupil, pupil_grid(), "off_axis_throughput pupil");
        detail::require(pupil.sum() > 0, "off_axis_throughput pupil", "a pupil with some transmission");
        return (amplitude_ * coronagraph_.lyot_stop()).square().sum() / pupil.square().sum();
    }

private:
    [[nodiscard]] std::size_t checked_dm(std::size_t i) const {
        detail::require(i < dms_.size(), "OpticalModel DM index", "an index below the model's " + std::to_string(dms_.size()) + " DMs", i);
        return i;
    }
    void require_command(const Vector& command, std::string_view argument) const {
        detail::require_count<Eigen::Index>(command.size(), actuator_count(), argument, "heights (one per actuator of every DM)");
    }
    /// With a DM out of the pupil the apodizer comes after the DMs; in the pupil it is folded into the entrance field.
    [[nodiscard]] bool apodize_after_dms() const { return !in_pupil_ && apodizer_.size() > 0; }
    /// The DM and its actuator for command index `index`.
    [[nodiscard]] std::pair<std::size_t, int> locate(int index) const {
        detail::require(index >= 0 && index < actuator_count(), "OpticalModel actuator index", "a command index in [0, actuator_count)", index);
        std::size_t i = 0;
        while (index >= offsets_[i + 1]) ++i;
        return {i, index - offsets_[i]};
    }
    /// A field just after the DM the light meets at position `first − 1` carried through the DMs at positions
    /// first.. and back to the pupil plane, then through the apodizer.
    [[nodiscard]] Field after_dms(Field u, std::size_t first, const DmPlaneFields& through) const {
        return carry_through(std::move(u), first, through.phase_factor);
    }
    /// `after_dms` with the DMs' phase factors in command order.
    [[nodiscard]] Field carry_through(Field u, std::size_t first, std::span<const Field> phase_factor) const {
        for (std::size_t k = first; k < dms_.size(); ++k) {
            if (to_plane_[k]) u = (*to_plane_[k])(u);
            u *= phase_factor[light_[k]];
        }
        if (to_plane_.back()) u = (*to_plane_.back())(u);
        if (apodize_after_dms()) u *= apodizer_;
        return u;
    }

    void set_dms() {
        detail::require(!dms_.empty(), "OpticalModel dms", "at least one DM");
        offsets_ = {0};
        in_pupil_ = true;
        for (std::size_t i = 0; i < dms_.size(); ++i) {
            const PlacedDm& d = dms_[i];
            detail::require(d.dm.grid() == coronagraph_.pupil_grid(), "OpticalModel dm", "a DM on the coronagraph's pupil grid");
            detail::require(std::isfinite(d.distance_m), "OpticalModel dm distance_m", "a finite distance in metres", d.distance_m);
            in_pupil_ = in_pupil_ && d.distance_m == 0.0;
            for (int k : d.dm.active_actuators()) active_.push_back(offsets_.back() + k);
            offsets_.push_back(offsets_.back() + d.dm.actuator_count());
        }
        light_.resize(dms_.size());
        std::iota(light_.begin(), light_.end(), std::size_t{0});
        std::stable_sort(light_.begin(), light_.end(), [&](std::size_t a, std::size_t b) { return dms_[a].distance_m < dms_[b].distance_m; });
        position_.resize(dms_.size());
        for (std::size_t k = 0; k < light_.size(); ++k) position_[light_[k]] = k;
        if (in_pupil_) {
            to_plane_.assign(dms_.size() + 1, nullptr);
            return;
        }
        detail::require(std::isfinite(beam_diameter_m_) && beam_diameter_m_ > 0, "OpticalModel beam_diameter_m",
                        "a positive beam diameter on the DMs (m) when a DM is out of the pupil", beam_diameter_m_);
        // one propagation into each DM's plane from the previous one, and one back to the pupil plane
        double at = 0.0;
        const auto step = [&](double to) -> std::shared_ptr<const FresnelPropagator> {
            const double z = to - at;
            at = to;
            if (z == 0.0) return nullptr;
            return std::make_shared<const FresnelPropagator>(pupil_grid(), beam_diameter_m_, wavelength_m_, z);
        };
        for (std::size_t i : light_) to_plane_.push_back(step(dms_[i].distance_m));
        to_plane_.push_back(step(0.0));
        // DM i's actuators go through the propagations after it: its boxes hold the patch and all their walks
        for (std::size_t i = 0; i < dms_.size(); ++i) {
            int walk = 0, largest_patch = 0;
            for (std::size_t k = position_[i] + 1; k < to_plane_.size(); ++k)
                if (to_plane_[k]) walk += to_plane_[k]->margin();
            for (int k = 0; k < dms_[i].dm.actuator_count(); ++k) {
                const auto& v = dms_[i].dm.influence(k).values;
                largest_patch = std::max(largest_patch, static_cast<int>(std::max(v.rows(), v.cols())));
            }
            PropagationBox box;
            if (walk == 0) {  // no propagation after this DM: its columns are patches
                boxes_.push_back(std::move(box));
                continue;
            }
            box.size = fast_fft_size(largest_patch + 2 * walk + 2);
            detail::require(box.size <= PupilGrid::max_pixels, "OpticalModel dm distance_m", "distances whose propagation boxes fit in memory");
            box.fft = std::make_shared<const Fft2>(box.size);
            for (const auto& p : to_plane_)
                box.transfer.push_back(p ? std::make_shared<const Field>(fresnel_transfer_function(box.size, p->pixel_m(), wavelength_m_, p->z_m()))
                                         : nullptr);
            boxes_.push_back(std::move(box));
        }
    }

    void set_aberrations(Aberrations aberrations) {
        const int n = pupil_grid().size();
        for (Image* map : {&aberrations.log_amplitude, &aberrations.phase}) {
            if (map->size() == 0) *map = Image::Zero(n, n);
            detail::require_shape(*map, n, n, "Aberrations map");
            detail::require_finite(*map, "Aberrations map");
        }
        aberrations_ = std::move(aberrations);
        // with every DM in the pupil the apodizer commutes with them and is folded in here
        const Image& before = in_pupil_ ? amplitude_ : pupil_;
        aberrated_ = before.cast<Complex>() *
                     (aberrations_.log_amplitude.cast<Complex>() + Complex(0.0, 1.0) * aberrations_.phase.cast<Complex>()).exp();
    }

    C coronagraph_;
    Image pupil_;
    Image apodizer_;
    Image amplitude_;
    std::vector<PlacedDm> dms_;
    double beam_diameter_m_;
    double wavelength_m_;
    std::vector<int> offsets_;
    std::vector<int> active_;
    std::vector<std::size_t> light_;     // command index of the DM the light meets k-th
    std::vector<std::size_t> position_;  // where the light meets DM i
    bool in_pupil_ = true;
    std::vector<std::shared_ptr<const FresnelPropagator>> to_plane_;  // into the plane of the DM met k-th; last: to the pupil
    /// Where an out-of-pupil Jacobian column is propagated: a box, its FFT and every step's transfer function.
    struct PropagationBox {
        int size = 0;
        std::shared_ptr<const Fft2> fft;
        std::vector<std::shared_ptr<const Field>> transfer;
    };
    std::vector<PropagationBox> boxes_;  // one per DM (none with every DM in the pupil)
    Aberrations aberrations_;
    Field aberrated_;
    double field_scale_ = 1.0;
};

}  // namespace darkhole
