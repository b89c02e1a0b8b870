#pragma once
// Room `experiment`: the standard outputs of a run, on top of `io` (FITS through cfitsio, PNG and gnuplot figures):
// the keywords every focal-plane file carries, the Jacobian cube, the pair-wise invertibility map, the calibrated
// maps and their comparison with a simulation's truth.

#include <nlohmann/json.hpp>

#include <filesystem>
#include <limits>
#include <string>
#include <utility>
#include <vector>

#include "darkhole/experiment/spec.hpp"
#include "darkhole/io/fits.hpp"
#include "darkhole/io/plot.hpp"

namespace darkhole::detail::experiment {

using json = nlohmann::json;
namespace fs = std::filesystem;

/// Keywords every focal-plane FITS file carries.
inline FitsHeader focal_header(const ExperimentSpec& x) {
    const double lambda_d_per_pixel = x.image_grid().pixel_size();
    return {{"WAVELEN", x.wavelength_m, "wavelength [m]"},
            {"PIXSCLLD", lambda_d_per_pixel, "pixel scale [lambda/D per pixel]"},
            {"PIXSCALE", lambda_d_per_pixel * x.angular_scale().mas_per_lambda_d(), "pixel scale [mas per pixel]"},
            {"NORMALIZ", std::string("peak of off-axis PSF"), "intensities / off-axis PSF peak (no FPM)"},
            {"CFGHASH", x.config_hash, "FNV-1a of the configuration"}};
}
inline FitsHeader with(FitsHeader h, std::initializer_list<FitsKeyword> more) {
    h.insert(h.end(), more.begin(), more.end());
    return h;
}


/// Writes a Jacobian as a FITS cube: plane 0 the real part, plane 1 the imaginary part (rows: dark-hole pixels,
/// columns: active actuators).
inline void write_jacobian(const fs::path& path, const Jacobian& j, const ExperimentSpec& x) {
    write_fits(path, std::vector<Image>{j.matrix.real().array(), j.matrix.imag().array()},
               with(focal_header(x), {{"JACKEY", x.jacobian_key(), "digest of what the model depends on"},
                                      {"BUNIT", std::string("normalized field per m"), "per metre of DM surface"},
                                      {"PLANES", std::string("real, imaginary"), ""}}));
}

/// A field over the dark hole's pixels placed on the detector, NaN elsewhere and where not valid.
inline std::pair<Image, Image> on_detector(const FieldEstimate& e, const Region& dark_hole) {
    const auto& grid = dark_hole.grid();
    Image re = Image::Constant(grid.rows(), grid.cols(), std::numeric_limits<double>::quiet_NaN()), im = re;
    const auto pixels = dark_hole.indices();
    for (std::size_t p = 0; p < pixels.size(); ++p) {
        const auto i = static_cast<Eigen::Index>(p);
        if (i < e.field.size() && e.valid(i)) re(pixels[p]) = e.field(i).real(), im(pixels[p]) = e.field(i).imag();
    }
    return {re, im};
}

inline void write_invertibility(const fs::path& out, const Image& map, const ExperimentSpec& x) {
    write_fits(out / "invertibility.fits", map, with(focal_header(x), {{"BUNIT", std::string("1/normalized field"), "1 / smallest singular value of M"}}));
    plot_image(out / "invertibility.png", map,
               {.title = "PW invertibility: 1 / smallest singular value of M",
                .colorbar_label = "1 / smallest singular value of M (normalised field units)", .min = map.maxCoeff() * 1e-3,
                .axes = PlotAxes::of(x.image_grid()), .outline = x.dark_hole});
}

inline ImagePlot focal_plot(const ExperimentSpec& x, const std::string& title) {
    return {.title = title, .colorbar_label = "intensity / off-axis PSF peak", .min = 1e-11, .max = 1e-3,
            .axes = PlotAxes::of(x.image_grid()), .outline = x.dark_hole};
}

/// Writes the calibrated maps (phase in nm, log-amplitude) on the pupil grid, oriented as the input maps are read.
inline void write_calibrated_maps(const fs::path& out, const Aberrations& calibrated, const ExperimentSpec& x) {
    const FitsHeader pupil = {{"WAVELEN", x.wavelength_m, "wavelength [m]"}, {"PIXSCLD", x.pupil_grid.pixel_size(), "pupil sampling [D per pixel]"},
                              {"CFGHASH", x.config_hash, "FNV-1a of the configuration"}};
    write_fits(out / "calibrated_phase_nm.fits", Image(calibrated.phase * (x.wavelength_m / (2 * pi) * 1e9)),
               with(pupil, {{"BUNIT", std::string("nm"), "calibrated wavefront error (phase x lambda / 2 pi)"}}));
    write_fits(out / "calibrated_log_amplitude.fits", calibrated.log_amplitude,
               with(pupil, {{"BUNIT", std::string("log-amplitude"), "calibrated alpha: amplitude = exp(alpha)"}}));
}

/// A simulation's calibrated maps against its true ones, over the open Lyot stop, piston removed, at 3 to 15 cycles
/// per pupil (what the detector sees outside the mask and inside its field; less if the detector is smaller).
inline json calibration_against_truth(const Aberrations& calibrated, const ExperimentSpec& x) {
    const auto or_zero = [&](const Image& m) { return m.size() > 0 ? m : Image(Image::Zero(x.pupil_grid.size(), x.pupil_grid.size())); };
    const double detector_edge = 0.5 * std::min(x.detector.rows(), x.detector.cols()) * x.detector.pixel_size();
    const double f_max = std::min({15.0, detector_edge, 0.5 * x.pupil_grid.pixels_across()});
    const MapComparison phase = compare_in_band(calibrated.phase, or_zero(x.truth_aberrations.phase), x.pupil_grid, x.lyot_stop, 3.0, f_max);
    const MapComparison amplitude = compare_in_band(calibrated.log_amplitude, or_zero(x.truth_aberrations.log_amplitude), x.pupil_grid,
                                                    x.lyot_stop, 3.0, f_max);
    const double nm = x.wavelength_m / (2 * pi) * 1e9;
    return {{"band_cycles_per_pupil", {3.0, f_max}},
            {"phase_true_rms_nm", phase.true_rms * nm}, {"phase_error_rms_nm", phase.error_rms * nm}, {"phase_relative_error", phase.relative_error},
            {"log_amplitude_true_rms", amplitude.true_rms}, {"log_amplitude_error_rms", amplitude.error_rms},
            {"log_amplitude_relative_error", amplitude.relative_error}};
}


}  // namespace darkhole::detail::experiment
