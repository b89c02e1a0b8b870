#pragma once
// Loop checkpoints as multi-extension FITS files, written atomically (temporary file, then rename), so a run
// killed at any moment leaves either the previous checkpoint or the new one, never half of one.
//
// Extensions: STATE (best mean, rising count, gain, image count, flags), COMMAND, BEST, JACCMD and ESTCMD
// (1 × actuators), RECORDS (one row per iteration, columns as `record_columns`), COMMANDS (iterations ×
// actuators), IMAGES (one plane per iteration), FIELD (planes: real part, imaginary part, valid flag; one row per
// iteration, row 0 empty); a calibrating loop adds CALIB (1 × coefficients), EXPCMD (exposures × actuators) and
// EXPIMG (one plane per exposure), and with a camera per sub-band EXPSUB (the exposures' sub-band images, exposure by
// exposure, SUBBANDS planes each). Doubles are stored as IEEE doubles, so a checkpoint reads back bit for bit.

#include <array>
#include <cmath>
#include <filesystem>
#include <string>

#include "darkhole/io/fits.hpp"
#include "darkhole/loop/dark_hole_loop.hpp"

namespace darkhole {

namespace detail {

/// The columns of the RECORDS extension, in order.
inline constexpr std::array<const char*, 18> record_columns = {
    "iteration", "mean_normalized_intensity", "valid_pixels", "valid_fraction", "bad_pixels", "clipped_actuators", "step_scale",
    "relinearized", "reverted", "seconds_linearization", "seconds_estimation", "seconds_control", "seconds", "calibrated",
    "calibration_cost", "calibration_iterations", "probe_scale", "seconds_calibration"};

inline Image as_row(const Vector& v) { return v.transpose().array(); }

inline Vector row_vector(const FitsData& d, const std::string& name, Eigen::Index size, const std::filesystem::path& path) {
    if (d.planes.size() != 1 || d.planes[0].rows() != 1 || d.planes[0].cols() != size)
        fail<FileError>(path.string(), "extension " + name + " of 1 x " + std::to_string(size) + " values");
    return d.planes[0].row(0).transpose().matrix();
}

}  // namespace detail

/// Writes `state` to `path` atomically, with `header` keywords (e.g. a configuration digest) in the primary HDU.
/// The probe images of the records (`estimate.images`) are not kept.
inline void write_checkpoint(const std::filesystem::path& path, const LoopCheckpoint& state, FitsHeader header = {}) {
    detail::require(!state.records.empty(), "write_checkpoint state", "at least the record of iteration 0");
    const auto n = state.command.size();
    const auto r = static_cast<Eigen::Index>(state.records.size());
    const Image& first = state.records.front().image;
    Eigen::Index field_size = 0;
    for (const auto& rec : state.records) {
        detail::require_count(rec.command.size(), n, "write_checkpoint record command", "heights (as many as the command)");
        detail::require_shape(rec.image, first.rows(), first.cols(), "write_checkpoint record image");
        if (rec.estimate.field.size() > 0) {
            if (field_size == 0) field_size = rec.estimate.field.size();
            detail::require_count(rec.estimate.field.size(), field_size, "write_checkpoint record estimate", "values (the same in every record)");
            detail::require_count(rec.estimate.valid.size(), field_size, "write_checkpoint record estimate", "flags (one per value)");
        }
    }
    const double nan = std::numeric_limits<double>::quiet_NaN();
    const std::size_t sub_bands = state.exposures.empty() ? 0 : state.exposures.front().sub_band_images.size();
    for (const auto& e : state.exposures) {
        detail::require_count(e.command.size(), n, "write_checkpoint exposure command", "heights (as many as the command)");
        detail::require_shape(e.image, first.rows(), first.cols(), "write_checkpoint exposure image");
        detail::require_count(e.sub_band_images.size(), sub_bands, "write_checkpoint exposure sub_band_images", "images (as many in every exposure)");
        for (const Image& image : e.sub_band_images) detail::require_shape(image, first.rows(), first.cols(), "write_checkpoint exposure sub-band image");
    }
    Image state_row(1, 7);
    state_row << state.best_mean, state.rising, state.gain, static_cast<double>(state.images_taken),
        state.jacobian_command ? 1.0 : 0.0, state.estimator_command ? 1.0 : 0.0, static_cast<double>(state.exposures.size());
    Image records(r, static_cast<Eigen::Index>(detail::record_columns.size())), commands(r, n);
    std::vector<Image> images, field{Image::Constant(r, std::max<Eigen::Index>(field_size, 1), nan)};
    field.push_back(field[0]);
    field.push_back(Image::Zero(r, field[0].cols()));
    for (Eigen::Index i = 0; i < r; ++i) {
        const IterationRecord& rec = state.records[static_cast<std::size_t>(i)];
        records.row(i) << rec.iteration, rec.mean_normalized_intensity, static_cast<double>(rec.valid_pixels), rec.valid_fraction,
            static_cast<double>(rec.bad_pixels), static_cast<double>(rec.clipped_actuators), rec.step_scale, rec.relinearized ? 1.0 : 0.0,
            rec.reverted ? 1.0 : 0.0, rec.seconds_linearization, rec.seconds_estimation, rec.seconds_control, rec.seconds,
            rec.calibrated ? 1.0 : 0.0, rec.calibration_cost, static_cast<double>(rec.calibration_iterations), rec.probe_scale,
            rec.seconds_calibration;
        commands.row(i) = rec.command.transpose().array();
        images.push_back(rec.image);
        if (rec.estimate.field.size() > 0) {
            field[0].row(i) = rec.estimate.field.real().transpose().array();
            field[1].row(i) = rec.estimate.field.imag().transpose().array();
            field[2].row(i) = rec.estimate.valid.cast<double>().transpose();
        }
    }
    std::string columns;
    for (const char* c : detail::record_columns) columns += std::string(columns.empty() ? "" : ",") + c;
    std::vector<FitsExtension> ext = {{"STATE", {state_row}, {{"COLUMNS", std::string("best_mean,rising,gain,images_taken,has_jaccmd,has_estcmd,exposures"), ""}}},
                                      {"COMMAND", {detail::as_row(state.command)}},
                                      {"BEST", {detail::as_row(state.best_command)}},
                                      {"RECORDS", {records}, {{"COLUMNS", columns, "one row per iteration"}}},
                                      {"COMMANDS", {commands}},
                                      {"IMAGES", images},
                                      {"FIELD", field, {{"PLANES", std::string("real, imaginary, valid"), "row 0: no estimate"}}}};
    if (state.jacobian_command) ext.push_back({"JACCMD", {detail::as_row(*state.jacobian_command)}});
    if (state.estimator_command) ext.push_back({"ESTCMD", {detail::as_row(*state.estimator_command)}});
    if (state.calibration) ext.push_back({"CALIB", {detail::as_row(*state.calibration)}, {{"CONTENT", std::string("calibration state"), "coefficients"}}});
    if (!state.exposures.empty()) {
        Image exposure_commands(static_cast<Eigen::Index>(state.exposures.size()), n);
        std::vector<Image> exposure_images;
        for (std::size_t i = 0; i < state.exposures.size(); ++i) {
            exposure_commands.row(static_cast<Eigen::Index>(i)) = state.exposures[i].command.transpose().array();
            exposure_images.push_back(state.exposures[i].image);
        }
        ext.push_back({"EXPCMD", {exposure_commands}, {{"CONTENT", std::string("commands of the kept exposures"), "oldest first"}}});
        ext.push_back({"EXPIMG", exposure_images, {{"CONTENT", std::string("images of the kept exposures"), "oldest first"}}});
        if (sub_bands > 0) {
            std::vector<Image> sub_band_images;
            for (const auto& e : state.exposures) sub_band_images.insert(sub_band_images.end(), e.sub_band_images.begin(), e.sub_band_images.end());
            ext.push_back({"EXPSUB", sub_band_images,
                           {{"SUBBANDS", static_cast<long>(sub_bands), "sub-band images per exposure"},
                            {"CONTENT", std::string("sub-band images of the kept exposures"), "exposure by exposure"}}});
        }
    }
    header.push_back({"CHECKPNT", std::string("darkhole loop"), "written after every iteration"});
    header.push_back({"ITERATIO", static_cast<long>(state.iteration()), "last completed iteration"});
    header.push_back({"FIELDSIZ", static_cast<long>(field_size), "dark-hole pixels per estimate"});
    write_fits_extensions(path, header, ext);
}

/// A checkpoint read back, with the keywords of its primary header.
struct CheckpointFile {
    /// The loop's state.
    LoopCheckpoint state;
    /// The primary header's keywords (CFGHASH among them), as text.
    std::map<std::string, std::string> keywords;
};

/// Reads a checkpoint written by `write_checkpoint`; throws `FileError` naming the file if it is not one.
inline CheckpointFile read_checkpoint(const std::filesystem::path& path) {
    const FitsExtensions file = read_fits_extensions(path);
    if (!file.primary.contains("CHECKPNT")) detail::fail<FileError>(path.string(), "a darkhole loop checkpoint (keyword CHECKPNT)");
    const auto number = [&](const char* key) {
        FitsData d;
        d.keywords = file.primary;
        return d.number(key);
    };
    const auto field_size = static_cast<Eigen::Index>(number("FIELDSIZ"));
    const FitsData& records = file.at("RECORDS", path);
    if (records.planes.size() != 1 || records.planes[0].cols() != static_cast<Eigen::Index>(detail::record_columns.size()))
        detail::fail<FileError>(path.string(), "extension RECORDS with " + std::to_string(detail::record_columns.size()) + " columns");
    const Image& table = records.planes[0];
    const Eigen::Index r = table.rows();
    const FitsData& commands = file.at("COMMANDS", path);
    const FitsData& images = file.at("IMAGES", path);
    const FitsData& field = file.at("FIELD", path);
    if (commands.planes.size() != 1 || commands.planes[0].rows() != r)
        detail::fail<FileError>(path.string(), "extension COMMANDS with one row per record");
    const Eigen::Index n = commands.planes[0].cols();
    if (static_cast<Eigen::Index>(images.planes.size()) != r) detail::fail<FileError>(path.string(), "extension IMAGES with one plane per record");
    if (field.planes.size() != 3 || field.planes[0].rows() != r || (field_size > 0 && field.planes[0].cols() != field_size))
        detail::fail<FileError>(path.string(), "extension FIELD of 3 planes with one row per record");
    const FitsData& st = file.at("STATE", path);
    if (st.planes.size() != 1 || st.planes[0].rows() != 1 || st.planes[0].cols() != 7)
        detail::fail<FileError>(path.string(), "extension STATE of 1 x 7 values (a checkpoint of this darkhole version)");
    const Image& s = st.planes[0];

    CheckpointFile out;
    out.keywords = file.primary;
    LoopCheckpoint& state = out.state;
    state.best_mean = s(0, 0);
    state.rising = static_cast<int>(s(0, 1));
    state.gain = s(0, 2);
    state.images_taken = static_cast<long>(s(0, 3));
    state.command = detail::row_vector(file.at("COMMAND", path), "COMMAND", n, path);
    state.best_command = detail::row_vector(file.at("BEST", path), "BEST", n, path);
    if (s(0, 4) != 0) state.jacobian_command = detail::row_vector(file.at("JACCMD", path), "JACCMD", n, path);
    if (s(0, 5) != 0) state.estimator_command = detail::row_vector(file.at("ESTCMD", path), "ESTCMD", n, path);
    if (file.has("CALIB")) {
        const FitsData& c = file.at("CALIB", path);
        if (c.planes.size() != 1 || c.planes[0].rows() != 1) detail::fail<FileError>(path.string(), "extension CALIB of one row");
        state.calibration = c.planes[0].row(0).transpose().matrix();
    }
    if (!(s(0, 6) >= 0 && s(0, 6) <= 1e7 && s(0, 6) == std::floor(s(0, 6))))
        detail::fail<FileError>(path.string(), "a whole, non-negative exposure count in extension STATE");
    const auto exposures = static_cast<Eigen::Index>(s(0, 6));
    if (exposures > 0) {
        const FitsData& commands_kept = file.at("EXPCMD", path);
        const FitsData& images_kept = file.at("EXPIMG", path);
        if (commands_kept.planes.size() != 1 || commands_kept.planes[0].rows() != exposures || commands_kept.planes[0].cols() != n ||
            static_cast<Eigen::Index>(images_kept.planes.size()) != exposures)
            detail::fail<FileError>(path.string(), "extensions EXPCMD and EXPIMG with " + std::to_string(exposures) + " exposures");
        const FitsData* sub_bands_kept = file.has("EXPSUB") ? &file.at("EXPSUB", path) : nullptr;
        std::size_t sub_bands = 0;
        if (sub_bands_kept) {
            const double count = sub_bands_kept->number("SUBBANDS");
            if (!(count >= 1 && count <= 1e4 && count == std::floor(count) &&
                  sub_bands_kept->planes.size() == static_cast<std::size_t>(count) * static_cast<std::size_t>(exposures)))
                detail::fail<FileError>(path.string(), "extension EXPSUB with SUBBANDS planes for each of the " + std::to_string(exposures) + " exposures");
            sub_bands = static_cast<std::size_t>(count);
        }
        for (Eigen::Index i = 0; i < exposures; ++i) {
            Exposure e{commands_kept.planes[0].row(i).transpose().matrix(), images_kept.planes[static_cast<std::size_t>(i)]};
            for (std::size_t b = 0; b < sub_bands; ++b) e.sub_band_images.push_back(sub_bands_kept->planes[static_cast<std::size_t>(i) * sub_bands + b]);
            state.exposures.push_back(std::move(e));
        }
    }
    for (Eigen::Index i = 0; i < r; ++i) {
        IterationRecord rec;
        rec.iteration = static_cast<int>(table(i, 0));
        rec.mean_normalized_intensity = table(i, 1);
        rec.valid_pixels = static_cast<Eigen::Index>(table(i, 2));
        rec.valid_fraction = table(i, 3);
        rec.bad_pixels = static_cast<Eigen::Index>(table(i, 4));
        rec.clipped_actuators = static_cast<Eigen::Index>(table(i, 5));
        rec.step_scale = table(i, 6);
        rec.relinearized = table(i, 7) != 0;
        rec.reverted = table(i, 8) != 0;
        rec.seconds_linearization = table(i, 9);
        rec.seconds_estimation = table(i, 10);
        rec.seconds_control = table(i, 11);
        rec.seconds = table(i, 12);
        rec.calibrated = table(i, 13) != 0;
        rec.calibration_cost = table(i, 14);
        rec.calibration_iterations = static_cast<int>(table(i, 15));
        rec.probe_scale = table(i, 16);
        rec.seconds_calibration = table(i, 17);
        rec.command = commands.planes[0].row(i).transpose().matrix();
        rec.image = images.planes[static_cast<std::size_t>(i)];
        if (rec.iteration > 0 && field_size > 0) {
            rec.estimate.field.resize(field_size);
            rec.estimate.field.real() = field.planes[0].row(i).transpose().matrix();
            rec.estimate.field.imag() = field.planes[1].row(i).transpose().matrix();
            rec.estimate.valid = field.planes[2].row(i).transpose() != 0;
            rec.estimate.bad_pixels = rec.bad_pixels;
        }
        state.records.push_back(std::move(rec));
    }
    return out;
}

}  // namespace darkhole
