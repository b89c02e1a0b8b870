#pragma once
// An instrument for any bench that can exchange files. For image n the loop writes the DM command as
// `command-<n>.fits` (a 1 × actuators image, keyword SEQUENCE = n) into the outbox and waits for the bench to
// write `image-<n>.fits` (the detector image, SEQUENCE = n: normalised intensity, or counts for a `CountingCamera`)
// into the inbox. Both sides write through a temporary name and rename, so a half-written file never carries a
// name the other side reads. `stop` in the outbox tells the bench to finish.
//
// With several DMs the row holds every DM's heights in turn, and the header says where each DM's are: NDM = the
// number of DMs, DM<k>FRST = the first column of DM k (from 0) and DM<k>CNT = its actuators, k from 1. A bench reads
// them with `next_command` (`SequencedCommand::dm_actuators`) and can refuse a command laid out for other DMs.
//
// Over a band with a camera per sub-band, each image is a cube with one plane per sub-band, in the band's order, its
// spectral axis given by the FITS world-coordinate keywords: CTYPE3 = 'WAVE', CUNIT3 = 'm', CRPIX3 = 1, CRVAL3 = the
// centre of the first sub-band's filter and CDELT3 = the step between sub-bands (the band is cut into equal
// sub-bands, so a linear axis is exact; per-plane keywords would stop at nine planes in FITS's eight-character names).
// The loop refuses a cube whose planes or wavelengths are not its sub-bands', by name (`FileExchangeOptions::wavelengths`).
//
// A bench may echo CMDHASH, the digest of the command's values (`detail::values_digest`), in each image's header, as
// `serve_commands` does: the loop then refuses an image made for another command under the right number (a stale
// frame), by name.
//
// Numbers only rise. The loop keeps the last number it used in `sequence` in the outbox (written before the
// command), so a loop started again on the same folders (a resumed run, or a run after a centring) numbers above
// every command sent before; the bench answers the lowest-numbered command above the last it answered.

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <numeric>
#include <optional>
#include <string>
#include <thread>
#include <type_traits>
#include <utility>
#include <vector>

#include "darkhole/core/concepts.hpp"
#include "darkhole/core/digest.hpp"
#include "darkhole/io/atomic_file.hpp"
#include "darkhole/io/fits.hpp"

namespace darkhole {

/// The file names of the exchange.
namespace exchange {
/// "stem-nnnnnn.fits", the exchange's name of number `n`.
inline std::string sequence_name(const char* stem, long n) {
    char buffer[32];
    std::snprintf(buffer, sizeof buffer, "%s-%06ld.fits", stem, n);
    return buffer;
}
/// The name of command number `n` in the outbox.
inline std::string command_name(long n) { return sequence_name("command", n); }
/// The name of image number `n` in the inbox.
inline std::string image_name(long n) { return sequence_name("image", n); }
/// A file of this name in the outbox tells the bench to stop.
inline constexpr const char* stop_name = "stop";
/// The outbox's record of the last number sent (a resumed run numbers on above it).
inline constexpr const char* sequence_file = "sequence";
/// The number of `name` if it is an exchange file of `stem` (`stem-<n>.fits`), else −1.
inline long sequence_number(const std::string& name, const std::string& stem) {
    if (!name.starts_with(stem + "-") || !name.ends_with(".fits")) return -1;
    const std::string digits = name.substr(stem.size() + 1, name.size() - stem.size() - 6);
    if (digits.empty() || digits.size() > 12 || digits.find_first_not_of("0123456789") != std::string::npos) return -1;
    return std::stol(digits);
}
}  // namespace exchange

namespace detail {

/// Waits until `path` exists; false if `stop` (when given) appears first. After `timeout_s`, throws `FileError`
/// saying what was `expected`.
inline bool wait_for_file(const std::filesystem::path& path, double timeout_s, double poll_interval_s, const std::string& expected,
                          const std::filesystem::path& stop = {}) {
    const auto start = std::chrono::steady_clock::now();
    std::error_code ec;
    while (!std::filesystem::exists(path, ec)) {
        if (!stop.empty() && std::filesystem::exists(stop, ec)) return false;
        if (std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count() > timeout_s)
            fail<FileError>(path.string(), expected);
        std::this_thread::sleep_for(std::chrono::duration<double>(poll_interval_s));
    }
    return true;
}

/// Reads exchange file `path`, checks its planes with `check_planes` and that it carries SEQUENCE = `n`, then
/// removes it.
template <class CheckPlanes>
FitsData take_sequenced(const std::filesystem::path& path, long n, CheckPlanes check_planes) {
    FitsData data = read_fits(path);
    check_planes(data.planes);
    if (data.number("SEQUENCE") != static_cast<double>(n)) fail<FileError>(path.string(), "SEQUENCE = " + std::to_string(n), data.text("SEQUENCE"));
    std::error_code ec;
    std::filesystem::remove(path, ec);
    return data;
}

}  // namespace detail

/// Options of a `FileExchangeInstrument`.
struct FileExchangeOptions {
    /// How long to wait for each image before giving up.
    double timeout_s = 60.0;
    /// How often to look for it.
    double poll_interval_s = 0.002;
    /// Each DM's actuators, in the command's order, written into every command's header (empty: no DM ranges; a
    /// command through a command map is the bench's own vector and carries none).
    std::vector<Eigen::Index> dm_actuators = {};
    /// The centre of each sub-band camera's filter [m], evenly spaced and rising: every image is then a cube of one
    /// plane per sub-band with this spectral axis (empty: one image per command).
    std::vector<double> wavelengths = {};
};

namespace detail {

/// The header keywords of each DM's range in a command (NDM, DM<k>FRST, DM<k>CNT).
inline FitsHeader dm_range_keywords(const std::vector<Eigen::Index>& dm_actuators) {
    FitsHeader header;
    if (dm_actuators.empty()) return header;
    header.push_back({"NDM", static_cast<long>(dm_actuators.size()), "DMs in this command"});
    Eigen::Index first = 0;
    for (std::size_t k = 0; k < dm_actuators.size(); ++k) {
        const std::string dm = "DM" + std::to_string(k + 1);
        header.push_back({dm + "FRST", static_cast<long>(first), "first column of DM " + std::to_string(k + 1) + "'s heights"});
        header.push_back({dm + "CNT", static_cast<long>(dm_actuators[k]), "its actuators"});
        first += dm_actuators[k];
    }
    return header;
}

/// Each DM's actuators as the header of command `path` (`length` values) gives them; empty without NDM. A layout
/// that does not tile the command in order is refused by name.
inline std::vector<Eigen::Index> dm_ranges_of(const FitsData& data, const std::filesystem::path& path, Eigen::Index length) {
    std::vector<Eigen::Index> counts;
    if (!data.keywords.contains("NDM")) return counts;
    const auto number = [&](const std::string& key) {
        if (!data.keywords.contains(key)) fail<FileError>(path.string() + " " + key, "present in the header (NDM = " + data.text("NDM") + " DMs)");
        return data.number(key);
    };
    const double ndm = number("NDM");
    if (!(ndm >= 1 && ndm <= 9 && ndm == std::floor(ndm))) fail<FileError>(path.string() + " NDM", "a number of DMs from 1 to 9", data.text("NDM"));
    Eigen::Index first = 0;
    for (int k = 1; k <= static_cast<int>(ndm); ++k) {
        const std::string dm = "DM" + std::to_string(k);
        const double at = number(dm + "FRST"), count = number(dm + "CNT");
        if (at != static_cast<double>(first))
            fail<FileError>(path.string() + " " + dm + "FRST", "column " + std::to_string(first) + " (each DM's heights after the last's)", data.text(dm + "FRST"));
        if (!(count >= 1 && count == std::floor(count) && first + count <= static_cast<double>(length)))
            fail<FileError>(path.string() + " " + dm + "CNT", "a count of actuators within the command's " + std::to_string(length) + " values", data.text(dm + "CNT"));
        counts.push_back(static_cast<Eigen::Index>(count));
        first += counts.back();
    }
    if (first != length)
        fail<FileError>(path.string() + " NDM", "DM ranges covering all " + std::to_string(length) + " values", std::to_string(first) + " covered");
    return counts;
}

/// The spectral axis of a cube of sub-band images (CTYPE3, CUNIT3, CRPIX3, CRVAL3, CDELT3) for `wavelengths` [m],
/// evenly spaced; nothing for none.
inline FitsHeader spectral_axis_keywords(const std::vector<double>& wavelengths) {
    FitsHeader header;
    if (wavelengths.empty()) return header;
    header.push_back({"CTYPE3", std::string("WAVE"), "the cube's planes are sub-bands"});
    header.push_back({"CUNIT3", std::string("m"), ""});
    header.push_back({"CRPIX3", 1.0, "plane of CRVAL3 (from 1)"});
    header.push_back({"CRVAL3", wavelengths.front(), "centre of the first sub-band's filter [m]"});
    if (wavelengths.size() > 1)
        header.push_back({"CDELT3", (wavelengths.back() - wavelengths.front()) / static_cast<double>(wavelengths.size() - 1), "step between sub-bands [m]"});
    return header;
}

/// Checks that cube `data` from `path` carries the spectral axis of `wavelengths` (relative 1e-6), by name.
inline void check_spectral_axis(const FitsData& data, const std::filesystem::path& path, const std::vector<double>& wavelengths) {
    const auto expected_axis = [&] {
        std::string text = "the sub-bands' centre wavelengths";
        for (const double w : wavelengths) text += " " + std::to_string(w * 1e9);
        return text + " nm in order (CTYPE3 = 'WAVE', CUNIT3 = 'm', CRPIX3, CRVAL3, CDELT3)";
    };
    for (const char* key : {"CTYPE3", "CRVAL3"})
        if (!data.keywords.contains(key)) fail<FileError>(path.string() + " " + key, "present: " + expected_axis());
    if (!data.text("CTYPE3").starts_with("WAVE")) fail<FileError>(path.string() + " CTYPE3", "'WAVE': " + expected_axis(), data.text("CTYPE3"));
    if (data.keywords.contains("CUNIT3") && data.text("CUNIT3") != "m")
        fail<FileError>(path.string() + " CUNIT3", "'m' (wavelengths in metres)", data.text("CUNIT3"));
    if (wavelengths.size() > 1 && !data.keywords.contains("CDELT3")) fail<FileError>(path.string() + " CDELT3", "present: " + expected_axis());
    const double reference = data.keywords.contains("CRPIX3") ? data.number("CRPIX3") : 1.0;
    const double first = data.number("CRVAL3"), step = wavelengths.size() > 1 ? data.number("CDELT3") : 0.0;
    for (std::size_t k = 0; k < wavelengths.size(); ++k) {
        const double at = first + (static_cast<double>(k) + 1 - reference) * step;
        if (!(std::abs(at - wavelengths[k]) <= 1e-6 * wavelengths[k]))
            fail<FileError>(path.string() + " CRVAL3, CDELT3", expected_axis(),
                            "plane " + std::to_string(k + 1) + " at " + std::to_string(at * 1e9) + " nm");
    }
}

}  // namespace detail

/// An `Instrument` whose images come from another process through two folders (see the header comment).
class FileExchangeInstrument {
public:
    /// Numbering goes on above the outbox's `sequence` if a loop used these folders before; commands it left
    /// unread and images it left untaken (numbers up to that) are removed, as nobody will read them now.
    FileExchangeInstrument(std::filesystem::path outbox, std::filesystem::path inbox, FocalGrid detector,
                           FileExchangeOptions options = {})
        : outbox_(std::move(outbox)), inbox_(std::move(inbox)), detector_(detector), options_(options) {
        std::error_code ec;
        for (const auto* dir : {&outbox_, &inbox_})
            if (!std::filesystem::is_directory(*dir, ec)) detail::fail<FileError>(dir->string(), "an existing folder for the exchange");
        detail::require(std::isfinite(options_.timeout_s) && options_.timeout_s > 0 && options_.timeout_s <= 1e6,
                        "FileExchangeOptions timeout_s", "a timeout from 0 to 1e6 s", options_.timeout_s);
        detail::require(std::isfinite(options_.poll_interval_s) && options_.poll_interval_s > 0 && options_.poll_interval_s <= 10,
                        "FileExchangeOptions poll_interval_s", "an interval from 0 to 10 s", options_.poll_interval_s);
        detail::require(options_.dm_actuators.size() <= 9, "FileExchangeOptions dm_actuators", "at most 9 DMs (the header's DM<k> keywords)",
                        options_.dm_actuators.size());
        for (const Eigen::Index count : options_.dm_actuators)
            detail::require(count > 0, "FileExchangeOptions dm_actuators", "a positive count of actuators per DM", count);
        const std::vector<double>& w = options_.wavelengths;
        for (std::size_t k = 0; k < w.size(); ++k) {
            detail::require(std::isfinite(w[k]) && w[k] > 0, "FileExchangeOptions wavelengths", "positive wavelengths in m", w[k]);
            if (k >= 1)
                detail::require(w[k] > w[k - 1] && std::abs((w[k] - w[k - 1]) - (w[1] - w[0])) <= 1e-9 * w[k], "FileExchangeOptions wavelengths",
                                "rising, evenly spaced centre wavelengths (the cube's linear spectral axis)", w[k]);
        }
        std::filesystem::remove(outbox_ / exchange::stop_name, ec);  // a stop left by a session before this one
        const std::filesystem::path kept = outbox_ / exchange::sequence_file;
        if (std::filesystem::exists(kept, ec)) {
            std::ifstream in(kept);
            long last = -1;
            if (!(in >> last) || last < 0) detail::fail<FileError>(kept.string(), "the number of the last command sent (a non-negative integer)");
            sequence_ = last;
            for (const auto& [dir, stem] : {std::pair{&outbox_, "command"}, std::pair{&inbox_, "image"}})
                for (const auto& entry : std::filesystem::directory_iterator(*dir, ec)) {
                    const long n = exchange::sequence_number(entry.path().filename().string(), stem);
                    if (n >= 0 && n <= last) std::filesystem::remove(entry.path(), ec);
                }
        }
    }

    /// The bench's detector grid.
    [[nodiscard]] FocalGrid focal_grid() const { return detector_; }
    /// Images taken: by this instrument, after the count `resume_after` restored.
    [[nodiscard]] long images_taken() const { return images_; }
    /// The number of the last command sent through these folders.
    [[nodiscard]] long sequence() const { return sequence_; }
    /// Restores the image count of a resumed run (numbering goes on above both it and the folders' last number).
    void resume_after(long images) {
        detail::require(images >= 0, "FileExchangeInstrument::resume_after images", "a non-negative count", images);
        images_ = images;
        sequence_ = std::max(sequence_, images);
    }

    /// Sends `command`, waits for the bench's image and returns it (the image file is removed once read). One image
    /// per command: a cube of sub-band images comes through `images`.
    [[nodiscard]] Image image(const Vector& command) {
        detail::require(options_.wavelengths.empty(), "FileExchangeInstrument::image", "one image per command (FileExchangeOptions wavelengths "
                        "empty); a cube of sub-band images comes through images()", std::to_string(options_.wavelengths.size()) + " sub-bands");
        return std::move(images(command).front());
    }

    /// Sends `command`, waits for the bench's answer and returns its planes: one image, or one per sub-band camera
    /// (`FileExchangeOptions::wavelengths`), each on the detector grid.
    [[nodiscard]] std::vector<Image> images(const Vector& command) {
        detail::require(command.size() > 0 && command.allFinite(), "FileExchangeInstrument command", "finite heights");
        if (!options_.dm_actuators.empty())
            detail::require_count<Eigen::Index>(command.size(), std::accumulate(options_.dm_actuators.begin(), options_.dm_actuators.end(), Eigen::Index{0}),
                                                "FileExchangeInstrument command", "heights (every DM's of FileExchangeOptions dm_actuators)");
        const long n = ++sequence_;
        // the number first: a loop killed between the two still numbers above this command when started again
        write_text_file(outbox_ / exchange::sequence_file, std::to_string(n) + "\n");
        FitsHeader header = {{"SEQUENCE", static_cast<double>(n), "image number of the exchange"},
                             {"BUNIT", std::string("m"), "DM surface heights, one per actuator"}};
        for (auto& keyword : detail::dm_range_keywords(options_.dm_actuators)) header.push_back(std::move(keyword));
        write_fits(outbox_ / exchange::command_name(n), Image(command.transpose().array()), header);
        const std::filesystem::path path = inbox_ / exchange::image_name(n);
        try {
            detail::wait_for_file(path, options_.timeout_s, options_.poll_interval_s,
                                  "the bench's image within " + std::to_string(options_.timeout_s) + " s (is the bench running?)");
        } catch (const FileError&) {
            // withdrawn if still unread: a bench started later must not answer a command its loop gave up on
            std::error_code ec;
            std::filesystem::remove(outbox_ / exchange::command_name(n), ec);
            throw;
        }
        const std::size_t planes_expected = std::max<std::size_t>(1, options_.wavelengths.size());
        FitsData answer = detail::take_sequenced(path, n, [&](const std::vector<Image>& planes) {
            const std::string size = std::to_string(detector_.rows()) + " x " + std::to_string(detector_.cols());
            bool fits = planes.size() == planes_expected;
            for (const Image& plane : planes) fits = fits && plane.rows() == detector_.rows() && plane.cols() == detector_.cols();
            if (!fits)
                detail::fail<FileError>(path.string(), options_.wavelengths.empty()
                                                           ? "one " + size + " image on the detector grid"
                                                           : "a cube of " + std::to_string(planes_expected) + " " + size + " planes on the detector grid, one per sub-band",
                                        (planes.size() == 1 ? std::string("one ") : std::to_string(planes.size()) + " planes of ") +
                                            std::to_string(planes.front().rows()) + " x " + std::to_string(planes.front().cols()));
        });
        if (!options_.wavelengths.empty()) detail::check_spectral_axis(answer, path, options_.wavelengths);
        if (answer.keywords.contains("CMDHASH")) {
            const std::string sent = detail::values_digest(command);
            if (answer.text("CMDHASH") != sent)
                detail::fail<FileError>(path.string() + " CMDHASH", sent + ", the digest of command " + std::to_string(n) + " (an image made for it)",
                                        answer.text("CMDHASH"));
        }
        ++images_;
        return std::move(answer.planes);
    }

    /// Tells the bench to finish (writes `stop` into the outbox).
    void stop_bench() const { write_fits(outbox_ / exchange::stop_name, Image::Zero(1, 1)); }

private:
    std::filesystem::path outbox_, inbox_;
    FocalGrid detector_;
    FileExchangeOptions options_;
    long sequence_ = 0, images_ = 0;
};

static_assert(Instrument<FileExchangeInstrument>);

/// A command as the bench receives it: its number and the heights (or the bench's own commands).
struct SequencedCommand {
    /// The command's sequence number.
    long number = 0;
    /// The heights (or the bench's own commands, through a command map).
    Vector values;
    /// Each DM's actuators in `values`, in order, as the header gives them (empty: the header gives none).
    std::vector<Eigen::Index> dm_actuators = {};
};

/// The bench's side of the exchange: waits for the lowest-numbered command above `after` in `outbox` (or `stop`),
/// for at most `timeout_s`. Returns it, or nothing once told to stop; the command file is removed once read.
inline std::optional<SequencedCommand> next_command(const std::filesystem::path& outbox, long after, double timeout_s,
                                                    double poll_interval_s = 0.002) {
    const auto start = std::chrono::steady_clock::now();
    std::error_code ec;
    for (;;) {
        long n = -1;
        for (const auto& entry : std::filesystem::directory_iterator(outbox, ec)) {
            const long k = exchange::sequence_number(entry.path().filename().string(), "command");
            if (k > after && (n < 0 || k < n)) n = k;
        }
        if (n >= 0) {
            const std::filesystem::path path = outbox / exchange::command_name(n);
            const FitsData data = detail::take_sequenced(path, n, [&](const std::vector<Image>& planes) {
                if (planes.size() != 1 || planes[0].rows() != 1) detail::fail<FileError>(path.string(), "a 1 x actuators command image");
            });
            Vector values = data.planes[0].row(0).transpose().matrix();
            std::vector<Eigen::Index> ranges = detail::dm_ranges_of(data, path, values.size());
            return SequencedCommand{n, std::move(values), std::move(ranges)};
        }
        if (ec) detail::fail<FileError>(outbox.string(), "a readable folder for the exchange", ec.message());
        if (std::filesystem::exists(outbox / exchange::stop_name, ec)) return std::nullopt;
        if (std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count() > timeout_s)
            detail::fail<FileError>((outbox / exchange::command_name(after + 1)).string(),
                                    "a command from the loop (numbered above " + std::to_string(after) + ") within " + std::to_string(timeout_s) + " s");
        std::this_thread::sleep_for(std::chrono::duration<double>(poll_interval_s));
    }
}

/// The bench's answer to command `n`: its planes (one image, or a cube of one per sub-band at `wavelengths` [m]),
/// written atomically into `inbox` as image `n`, with the digest of the command it answers (`detail::values_digest`)
/// when given. Its SEQUENCE is `n` unless `sequence` says otherwise (a bench made to misbehave).
inline void send_images(const std::filesystem::path& inbox, long n, const std::vector<Image>& planes, const std::vector<double>& wavelengths = {},
                        const std::string& command_digest = {}, long sequence = -1) {
    FitsHeader header = {{"SEQUENCE", static_cast<double>(sequence < 0 ? n : sequence), "image number of the exchange"}};
    if (!command_digest.empty()) header.push_back({"CMDHASH", command_digest, "digest of the command this image answers"});
    for (auto& keyword : detail::spectral_axis_keywords(wavelengths)) header.push_back(std::move(keyword));
    write_fits(inbox / exchange::image_name(n), planes, header);
}
/// The same for one image.
inline void send_image(const std::filesystem::path& inbox, long n, const Image& image, const std::string& command_digest = {},
                       long sequence = -1) {
    send_images(inbox, n, {image}, {}, command_digest, sequence);
}

/// What a bench's `answer` may return instead of an image: the image (or a cube of sub-band images and their
/// wavelengths) with the number and command digest to write in its header (−1 and empty: the command's own), so that
/// a bench can be made to misbehave on purpose.
struct BenchAnswer {
    /// The planes: one image, or one per sub-band.
    std::vector<Image> planes;
    /// Each plane's centre wavelength [m] for a cube of sub-band images (empty: one image).
    std::vector<double> wavelengths = {};
    /// The SEQUENCE written (−1: the command's number).
    long sequence = -1;
    /// The CMDHASH written (empty: the digest of the command).
    std::string command_digest = {};
};

/// How a bench's serving ended: the images it sent, and whether the loop told it to stop.
struct ServedImages {
    /// Images sent.
    long images = 0;
    /// The loop wrote `stop` (else the bench stopped on its image count or timeout).
    bool stopped = false;
};

/// The bench's side of a session: answers each command (the lowest-numbered above the last answered) with the image
/// `answer(command)` returns (or a `BenchAnswer`), its header carrying the command's number and digest, until the
/// loop writes `stop`, or after `max_images` images (0: no limit). A stop an earlier session left is removed first.
template <class Answer>
ServedImages serve_commands(const std::filesystem::path& outbox, const std::filesystem::path& inbox, double timeout_s, long max_images,
                            Answer&& answer) {
    std::error_code ec;
    std::filesystem::remove(outbox / exchange::stop_name, ec);
    ServedImages served;
    for (long last = 0; max_images == 0 || served.images < max_images; ++served.images) {
        const auto command = next_command(outbox, last, timeout_s);
        if (!command) return served.stopped = true, served;
        last = command->number;
        auto given = answer(*command);
        BenchAnswer a;
        if constexpr (std::is_same_v<std::decay_t<decltype(given)>, BenchAnswer>) a = std::move(given);
        else a.planes.push_back(Image(std::move(given)));
        send_images(inbox, last, a.planes, a.wavelengths, a.command_digest.empty() ? detail::values_digest(command->values) : a.command_digest,
                    a.sequence);
    }
    return served;
}

}  // namespace darkhole
