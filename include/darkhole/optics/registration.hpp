#pragma once
// Registration: the model's focal grid placed on the detector through the star's pixel, the sampling and the
// rotation (a `DetectorPlacement`, e.g. measured with satellite spots), so that model fields and measured images
// share pixels. The model is resampled, never the data: its fields are band-limited (their frequencies are the
// Lyot stop's open pupil coordinates), so 8 taps of band-limited interpolation per axis match the exact transform
// to about 1e-6 rms (a few 1e-5 at the worst pixel) at SPHERE's sampling.

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include "darkhole/core/parallel.hpp"
#include "darkhole/masks/dark_hole.hpp"
#include "darkhole/optics/optical_model.hpp"

namespace darkhole {

namespace detail {

/// Weights of the `taps` samples at integer positions first, first + 1, … that best interpolate, at position
/// `t`, every signal whose frequencies lie within ±`band` cycles per sample: least squares over the band, whose
/// normal equations have the sinc kernel G(d) = sinc(2·band·d) (the prolate problem). Measured worst error over
/// the band, at SPHERE's 0.137 cycles per pixel: 1.5e-4 with 6 taps, 7e-6 with 8, 3e-7 with 10.
inline Eigen::VectorXd band_limited_weights(int taps, Eigen::Index first, double t, double band) {
    // On a sample the fit is that sample (b is a column of G); solving would only add G's rounding error.
    const double nearest = std::round(t);
    if (std::abs(t - nearest) < 1e-9 && nearest >= static_cast<double>(first) && nearest < static_cast<double>(first + taps)) {
        Eigen::VectorXd unit = Eigen::VectorXd::Zero(taps);
        unit(static_cast<Eigen::Index>(nearest) - first) = 1.0;
        return unit;
    }
    const auto sinc = [](double x) { return x == 0 ? 1.0 : std::sin(pi * x) / (pi * x); };
    Eigen::MatrixXd g(taps, taps);
    Eigen::VectorXd b(taps);
    for (int i = 0; i < taps; ++i) {
        for (int j = 0; j < taps; ++j) g(i, j) = sinc(2 * band * (i - j));
        b(i) = sinc(2 * band * (static_cast<double>(first + i) - t));
    }
    return g.ldlt().solve(b);
}

/// The largest spatial frequency, in cycles per λ/D, of a model's detector fields: its largest pupil coordinate
/// that reaches the detector (open in the Lyot stop, and for policies without a mask also lit by the entrance).
template <Coronagraph C>
double detector_band_limit(const OpticalModel<C>& model) {
    const PupilGrid& grid = model.pupil_grid();
    const Eigen::ArrayXd x = grid.axis().coordinates();
    const Image& stop = model.coronagraph().lyot_stop();
    // a focal-plane mask spreads light across the whole Lyot plane; the reference policies leave it where it was
    const bool diffracts = !(std::is_same_v<C, NoCoronagraph> || std::is_same_v<C, PerfectCoronagraph>);
    double band = 0;
    for (Eigen::Index c = 0; c < stop.cols(); ++c)
        for (Eigen::Index r = 0; r < stop.rows(); ++r)
            if (stop(r, c) != 0 && (diffracts || model.entrance_amplitude()(r, c) != 0))
                band = std::max({band, std::abs(x(c)), std::abs(x(r))});
    require(band > 0, "OpticalModel", "a model whose Lyot stop lets some light through");
    return band;
}

}  // namespace detail

/// Resamples a model's detector fields at the pixels of a dark hole on a detector placed by `placement`. Each
/// detector pixel reads `taps` × `taps` model pixels around the model position it sees, with band-limited
/// interpolation weights per axis; `model_region()` is every model pixel read.
/// Immutable after construction.
class Registration {
public:
    /// Taps per axis by default: 8 keep the interpolation error near 1e-5 of the field at SPHERE's sampling.
    static constexpr int default_taps = 8;

    /// `dark_hole` on `placement.detector_grid(rows, cols)` of the detector; `model_grid` the model's focal grid,
    /// whose fields hold no frequency above `band_limit` cycles per λ/D.
    Registration(const FocalGrid& model_grid, double band_limit, const DetectorPlacement& placement, const Region& dark_hole,
                 int taps = default_taps)
        : placement_(placement), dark_hole_(dark_hole), model_region_(model_grid, BoolMap::Constant(model_grid.rows(), model_grid.cols(), false)) {
        placement.validate();
        detail::require(dark_hole.grid() == placement.detector_grid(dark_hole.grid().rows(), dark_hole.grid().cols()),
                        "Registration dark_hole", "a region on the placement's detector grid (DetectorPlacement::detector_grid)");
        detail::require(!dark_hole.empty(), "Registration dark_hole", "a region with at least one pixel");
        detail::require(taps >= 2 && taps <= 16, "Registration taps", "2 to 16 taps per axis", taps);
        const double band = band_limit * model_grid.pixel_size();  // cycles per model pixel
        detail::require(std::isfinite(band) && band > 0 && band < 0.4, "Registration model_grid",
                        "a model grid that samples its fields at 1.25× their Nyquist rate or finer (band limit ",
                        band_limit, " cycles per λ/D, sampling ", model_grid.pixels_per_lambda_d(), " px per λ/D)");

        // Model pixel coordinates (column, row) of each dark-hole pixel, the first tap of its stencil, its weights.
        const std::vector<Eigen::Index> pixels = dark_hole.indices();
        const auto n = static_cast<Eigen::Index>(pixels.size());
        const Eigen::Index rows = dark_hole.grid().rows(), model_rows = model_grid.rows();
        Eigen::Matrix<Eigen::Index, 2, Eigen::Dynamic> first(2, n);  // (column, row) of each stencil's first tap
        wx_.resize(taps, n);
        wy_.resize(taps, n);
        BoolMap footprint = BoolMap::Constant(model_rows, model_grid.cols(), false);
        for (Eigen::Index p = 0; p < n; ++p) {
            const Eigen::Index pixel = pixels[static_cast<std::size_t>(p)];
            const auto [u, v] = model_pixel(model_grid, placement, pixel % rows, pixel / rows);
            if (!stencil_inside(u, model_grid.cols(), taps) || !stencil_inside(v, model_rows, taps))
                detail::fail("Registration dark_hole",
                             "a dark hole whose footprint on the model, with " + std::to_string(taps / 2) +
                                 " pixels of margin, lies inside the model's focal grid of " + std::to_string(model_rows) + " x " +
                                 std::to_string(model_grid.cols()) + " pixels (a larger model grid, or a smaller dark hole)",
                             "detector pixel (", pixel % rows, ", ", pixel / rows, ") at model pixel (", v, ", ", u, ")");
            first(0, p) = static_cast<Eigen::Index>(std::floor(u)) - taps / 2 + 1;
            first(1, p) = static_cast<Eigen::Index>(std::floor(v)) - taps / 2 + 1;
            wx_.col(p) = detail::band_limited_weights(taps, first(0, p), u, band);
            wy_.col(p) = detail::band_limited_weights(taps, first(1, p), v, band);
            footprint.block(first(1, p), first(0, p), taps, taps).setConstant(true);
        }
        model_region_ = Region(model_grid, std::move(footprint));
        support_ = model_region_.indices();
        std::vector<Eigen::Index> position(static_cast<std::size_t>(model_grid.rows() * model_grid.cols()), -1);
        for (std::size_t i = 0; i < support_.size(); ++i) position[static_cast<std::size_t>(support_[i])] = static_cast<Eigen::Index>(i);
        // A stencil's column c is `taps` consecutive rows of the model grid, all in the region, so they are
        // consecutive in the region's column-major order too: each is one contiguous run.
        runs_.resize(taps, n);
        for (Eigen::Index p = 0; p < n; ++p)
            for (int c = 0; c < taps; ++c) runs_(c, p) = position[static_cast<std::size_t>((first(0, p) + c) * model_rows + first(1, p))];
    }

    /// The pixels of `detector` (a grid from `placement.detector_grid`) whose stencils of `taps` fall inside
    /// `model_grid`: every pixel a registration of that model grid can resample.
    static Region coverable_region(const FocalGrid& model_grid, const DetectorPlacement& placement, const FocalGrid& detector,
                                   int taps = default_taps) {
        placement.validate();
        detail::require(taps >= 2 && taps <= 16, "Registration taps", "2 to 16 taps per axis", taps);
        BoolMap map(detector.rows(), detector.cols());
        for (Eigen::Index c = 0; c < detector.cols(); ++c)
            for (Eigen::Index r = 0; r < detector.rows(); ++r) {
                const auto [u, v] = model_pixel(model_grid, placement, r, c);
                map(r, c) = stencil_inside(u, model_grid.cols(), taps) && stencil_inside(v, model_grid.rows(), taps);
            }
        detail::require(map.any(), "Registration placement", "a detector that overlaps the model's focal grid");
        return {detector, std::move(map)};
    }

    /// The registration of `model`'s focal grid (band limit from its Lyot stop) on a detector.
    template <Coronagraph C>
    static Registration of(const OpticalModel<C>& model, const DetectorPlacement& placement, const Region& dark_hole, int taps = default_taps) {
        return {model.focal_grid(), detail::detector_band_limit(model), placement, dark_hole, taps};
    }

    /// Over a band: the registration of each sub-band's model on one detector, `ratios` the sub-bands' centre
    /// wavelengths over the reference's. `model_grid` and `placement` are given at the reference wavelength; each
    /// sub-band sees its own sampling of both (`at_wavelength_ratio`: the pixels are fixed on the sky), the band limit
    /// in cycles per λ/D is every wavelength's, and `dark_hole` (on `placement`'s detector grid) keeps its pixels.
    static std::vector<Registration> over_band(const FocalGrid& model_grid, double band_limit, const DetectorPlacement& placement,
                                               const Region& dark_hole, const std::vector<double>& ratios, int taps = default_taps) {
        detail::require(!ratios.empty(), "Registration::over_band ratios", "one wavelength ratio per sub-band");
        std::vector<Registration> out;
        for (const double r : ratios) {
            const DetectorPlacement seen = placement.at_wavelength_ratio(r);
            out.emplace_back(model_grid.at_wavelength_ratio(r), band_limit, seen,
                             dark_hole.on(seen.detector_grid(static_cast<int>(dark_hole.grid().rows()), static_cast<int>(dark_hole.grid().cols()))), taps);
        }
        return out;
    }

    /// The detector placement it resamples to.
    [[nodiscard]] const DetectorPlacement& placement() const { return placement_; }
    /// The dark hole, on the detector.
    [[nodiscard]] const Region& dark_hole() const { return dark_hole_; }
    /// The model pixels the resampling reads, on the model's focal grid.
    [[nodiscard]] const Region& model_region() const { return model_region_; }
    /// Taps per axis of each pixel's stencil.
    [[nodiscard]] int taps() const { return static_cast<int>(wx_.rows()); }
    /// The interpolation weight of every model-region pixel for dark-hole pixel `p` (`indices()` order of both).
    [[nodiscard]] Eigen::VectorXd weights(Eigen::Index p) const {
        detail::require(p >= 0 && p < wx_.cols(), "Registration::weights pixel", "a dark-hole pixel index below " + std::to_string(wx_.cols()), p);
        Eigen::VectorXd w = Eigen::VectorXd::Zero(static_cast<Eigen::Index>(support_.size()));
        for (int c = 0; c < taps(); ++c) w.segment(runs_(c, p), taps()) = wx_(c, p) * wy_.col(p);
        return w;
    }

    /// A model field on the model's whole focal grid, at the dark hole's detector pixels.
    [[nodiscard]] ComplexVector resample(const Field& model_field) const {
        const FocalGrid& grid = model_region_.grid();
        detail::require_shape(model_field, grid.rows(), grid.cols(), "Registration::resample model_field");
        ComplexVector on_region(static_cast<Eigen::Index>(support_.size()));
        for (std::size_t i = 0; i < support_.size(); ++i) on_region(static_cast<Eigen::Index>(i)) = model_field(support_[i]);
        ComplexVector out(wx_.cols());
        apply(on_region.data(), out.data());
        return out;
    }
    /// The adjoint of `resample`: values at the dark hole's detector pixels spread back onto the model's focal grid
    /// with the same (real) weights.
    [[nodiscard]] Field resample_adjoint(const ComplexVector& values) const {
        detail::require_count<Eigen::Index>(values.size(), wx_.cols(), "Registration::resample_adjoint values", "values (one per dark-hole pixel)");
        const FocalGrid& grid = model_region_.grid();
        ComplexVector on_region = ComplexVector::Zero(static_cast<Eigen::Index>(support_.size()));
        const int t = taps();
        for (Eigen::Index p = 0; p < wx_.cols(); ++p)
            for (int c = 0; c < t; ++c) {
                Complex* run = on_region.data() + runs_(c, p);
                const Complex v = wx_(c, p) * values(p);
                for (int r = 0; r < t; ++r) run[r] += wy_(r, p) * v;
            }
        Field out = Field::Zero(grid.rows(), grid.cols());
        for (std::size_t i = 0; i < support_.size(); ++i) out(support_[i]) = on_region(static_cast<Eigen::Index>(i));
        return out;
    }
    /// Columns over the model region (rows in its `indices()` order), e.g. a Jacobian's, at the dark hole's pixels.
    [[nodiscard]] Eigen::MatrixXcd resample_rows(const Eigen::MatrixXcd& on_model_region) const {
        detail::require_count<Eigen::Index>(on_model_region.rows(), static_cast<Eigen::Index>(support_.size()), "Registration::resample_rows rows",
                                            "rows (one per model-region pixel)");
        Eigen::MatrixXcd out(wx_.cols(), on_model_region.cols());
        detail::advise_huge_pages(out.data(), static_cast<std::size_t>(out.size()) * sizeof(Complex));
#pragma omp parallel for schedule(static)
        for (Eigen::Index c = 0; c < on_model_region.cols(); ++c) apply(on_model_region.col(c).data(), out.col(c).data());
        return out;
    }

private:
    /// The model-grid pixel coordinates (column, row) that detector pixel (`row`, `col`) sees.
    static std::pair<double, double> model_pixel(const FocalGrid& model_grid, const DetectorPlacement& placement, Eigen::Index row,
                                                 Eigen::Index col) {
        const auto to_model_pixel = [](double lambda_d, const Axis& axis) {
            return (lambda_d - axis.offset) / axis.step + 0.5 * static_cast<double>(axis.size - 1);
        };
        const FocalPosition at = placement.lambda_d(static_cast<double>(col), static_cast<double>(row));
        return {to_model_pixel(at.x, model_grid.x_axis()), to_model_pixel(at.y, model_grid.y_axis())};
    }
    /// The stencil [floor(t) − taps/2 + 1, floor(t) + taps/2] lies inside [0, size); checked before any cast.
    static bool stencil_inside(double t, Eigen::Index size, int taps) {
        return t >= taps / 2 - 1 && t < static_cast<double>(size - taps / 2);
    }

    /// Separable interpolation of one column over the model region: per pixel, `taps` contiguous runs weighted by
    /// w_y, summed with w_x (real weights on complex values: 2 multiply-adds each).
    void apply(const Complex* in, Complex* out) const {
        const int t = taps();
        for (Eigen::Index p = 0; p < wx_.cols(); ++p) {
            Complex sum = 0;
            for (int c = 0; c < t; ++c) {
                const Complex* run = in + runs_(c, p);
                Complex column = 0;
                for (int r = 0; r < t; ++r) column += wy_(r, p) * run[r];
                sum += wx_(c, p) * column;
            }
            out[p] = sum;
        }
    }

    DetectorPlacement placement_;
    Region dark_hole_;
    Region model_region_;
    std::vector<Eigen::Index> support_;
    Eigen::Matrix<Eigen::Index, Eigen::Dynamic, Eigen::Dynamic> runs_;  // taps × pixels: first region position of each stencil column
    Eigen::MatrixXd wx_, wy_;                                           // taps × pixels
};

}  // namespace darkhole
