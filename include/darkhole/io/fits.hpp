#pragma once
// FITS files through cfitsio: 2-D images and 3-D cubes of doubles with header keywords.
// Axis order: FITS NAXIS1 is x (our columns), NAXIS2 is y (our rows), so row 0 is the bottom row as in DS9.

#include <fitsio.h>

#include <filesystem>
#include <map>
#include <string>
#include <variant>
#include <vector>

#include "darkhole/core/types.hpp"
#include "darkhole/io/atomic_file.hpp"

namespace darkhole {

/// One header keyword to write: a number, an integer, a flag or text, with a comment.
struct FitsKeyword {
    /// The keyword's name, 1 to 8 characters.
    std::string key;
    /// Its value.
    std::variant<double, long, bool, std::string> value;
    /// Its comment.
    std::string comment = {};
};
/// The keywords of one header, in order.
using FitsHeader = std::vector<FitsKeyword>;

/// What a FITS file holds: its planes (one for an image) and its keywords as written in the file.
struct FitsData {
    /// The data: one plane for an image, several for a cube.
    std::vector<Image> planes;
    /// Every keyword as written in the file (values as text).
    std::map<std::string, std::string> keywords;

    /// The value of a numeric keyword; throws `FileError` if it is absent or not a number.
    [[nodiscard]] double number(const std::string& key) const {
        const auto it = keywords.find(key);
        if (it == keywords.end()) detail::fail<FileError>("FITS keyword " + key, "present in the header");
        try {
            std::size_t used = 0;
            const double v = std::stod(it->second, &used);
            if (used == it->second.size()) return v;
        } catch (const std::exception&) {
        }
        detail::fail<FileError>("FITS keyword " + key, "a number", it->second);
    }
    /// The value of a text keyword without its quotes.
    [[nodiscard]] std::string text(const std::string& key) const {
        const auto it = keywords.find(key);
        if (it == keywords.end()) detail::fail<FileError>("FITS keyword " + key, "present in the header");
        return it->second;
    }
};

namespace detail {

/// Throws `FileError` naming `path` with cfitsio's message for `status`.
[[noreturn]] inline void fits_fail(const std::filesystem::path& path, int status, std::string_view doing) {
    char text[FLEN_STATUS] = {};
    fits_get_errstatus(status, text);
    fits_clear_errmsg();
    fail<FileError>(path.string(), std::string("a valid FITS file (") + std::string(doing) + " failed: " + text + ")");
}

inline void require_planes(const std::vector<Image>& planes, const FitsHeader& header) {
    require(!planes.empty(), "write_fits planes", "at least one plane");
    const auto rows = planes.front().rows(), cols = planes.front().cols();
    require(rows > 0 && cols > 0, "write_fits image", "a non-empty image");
    for (const auto& p : planes) require_shape(p, rows, cols, "write_fits cube plane");
    for (const auto& k : header)
        require(!k.key.empty() && k.key.size() <= 8, "FITS keyword name", "1 to 8 characters", k.key);
}

/// Appends an HDU holding `planes` (none: a header-only HDU) with `header` to the open file `f`.
inline void fits_append_hdu(fitsfile* f, const std::vector<Image>& planes, const FitsHeader& header, int& status) {
    const auto rows = planes.empty() ? 0 : planes.front().rows(), cols = planes.empty() ? 0 : planes.front().cols();
    long naxes[3] = {static_cast<long>(cols), static_cast<long>(rows), static_cast<long>(planes.size())};
    const int naxis = planes.empty() ? 0 : planes.size() == 1 ? 2 : 3;
    fits_create_img(f, DOUBLE_IMG, naxis, naxes, &status);
    if (!planes.empty()) {
        std::vector<double> buffer(static_cast<std::size_t>(rows * cols * static_cast<Eigen::Index>(planes.size())));
        std::size_t at = 0;
        for (const auto& p : planes)
            for (Eigen::Index r = 0; r < rows; ++r)
                for (Eigen::Index c = 0; c < cols; ++c) buffer[at++] = p(r, c);
        if (!status) fits_write_img(f, TDOUBLE, 1, static_cast<LONGLONG>(buffer.size()), buffer.data(), &status);
    }
    for (const auto& k : header) {
        if (status) break;
        char* comment = const_cast<char*>(k.comment.c_str());
        char* key = const_cast<char*>(k.key.c_str());
        std::visit(
            [&](const auto& v) {
                using T = std::decay_t<decltype(v)>;
                if constexpr (std::is_same_v<T, double>) {
                    double value = v;
                    fits_update_key(f, TDOUBLE, key, &value, comment, &status);
                } else if constexpr (std::is_same_v<T, long>) {
                    long value = v;
                    fits_update_key(f, TLONG, key, &value, comment, &status);
                } else if constexpr (std::is_same_v<T, bool>) {
                    int value = v ? 1 : 0;
                    fits_update_key(f, TLOGICAL, key, &value, comment, &status);
                } else {
                    fits_update_key(f, TSTRING, key, const_cast<char*>(v.c_str()), comment, &status);
                }
            },
            k.value);
    }
}

/// Writes a file of HDUs atomically: `write(f, status)` appends them to the open temporary file.
template <class Write>
void fits_write_file(const std::filesystem::path& path, Write&& write) {
    AtomicFile file(path);
    fitsfile* f = nullptr;
    int status = 0;
    std::string name(1, '!');  // cfitsio: overwrite
    name += file.temporary().string();
    fits_create_file(&f, name.c_str(), &status);
    if (status) fits_fail(path, status, "create");
    write(f, status);
    int close_status = 0;
    fits_close_file(f, &close_status);
    if (status) fits_fail(path, status, "write");
    if (close_status) fits_fail(path, close_status, "close");
    file.commit();
}

inline void fits_write_planes(const std::filesystem::path& path, const std::vector<Image>& planes, const FitsHeader& header) {
    require_planes(planes, header);
    fits_write_file(path, [&](fitsfile* f, int& status) { fits_append_hdu(f, planes, header, status); });
}

/// Reads the current HDU of `f` (an image, a cube, or header only) with its keywords.
inline FitsData fits_read_hdu(const std::filesystem::path& path, fitsfile* f, bool header_only_allowed) {
    int status = 0, naxis = 0;
    long naxes[3] = {0, 0, 0};
    fits_get_img_dim(f, &naxis, &status);
    if (status) fits_fail(path, status, "read dimensions");
    FitsData data;
    if (naxis == 0 && header_only_allowed) {
    } else {
        if (naxis < 2 || naxis > 3)
            fail<FileError>(path.string(), "a 2-D image or 3-D cube in the primary HDU, got NAXIS = ", naxis);
        fits_get_img_size(f, naxis, naxes, &status);
        if (status) fits_fail(path, status, "read sizes");
        const long cols = naxes[0], rows = naxes[1], planes = naxis == 3 ? naxes[2] : 1;
        constexpr long max_elements = 1L << 28;
        if (cols <= 0 || rows <= 0 || planes <= 0 || cols > max_elements / rows / planes)
            fail<FileError>(path.string(), "positive image dimensions below 2^28 elements");
        std::vector<double> buffer(static_cast<std::size_t>(cols * rows * planes));
        double null_value = std::numeric_limits<double>::quiet_NaN();
        int any_null = 0;
        fits_read_img(f, TDOUBLE, 1, static_cast<LONGLONG>(buffer.size()), &null_value, buffer.data(), &any_null, &status);
        if (status) fits_fail(path, status, "read data");
        std::size_t at = 0;
        for (long p = 0; p < planes; ++p) {
            Image plane(rows, cols);
            for (long r = 0; r < rows; ++r)
                for (long c = 0; c < cols; ++c) plane(r, c) = buffer[at++];
            data.planes.push_back(std::move(plane));
        }
    }
    int count = 0;
    fits_get_hdrspace(f, &count, nullptr, &status);
    for (int i = 1; i <= count && !status; ++i) {
        char key[FLEN_KEYWORD] = {}, value[FLEN_VALUE] = {}, comment[FLEN_COMMENT] = {};
        fits_read_keyn(f, i, key, value, comment, &status);
        if (status || value[0] == '\0') continue;
        std::string v = value;
        if (v.size() >= 2 && v.front() == '\'') {
            char text[FLEN_VALUE] = {};
            int s = 0;
            fits_read_key(f, TSTRING, key, text, nullptr, &s);
            v = s ? v.substr(1, v.size() - 2) : std::string(text);
            while (!v.empty() && v.back() == ' ') v.pop_back();
        }
        data.keywords[key] = v;
    }
    if (status) fits_fail(path, status, "read header");
    return data;
}

/// Opens `path` for reading and calls `read(f)`; the file is closed whatever happens.
template <class Read>
auto fits_read_file(const std::filesystem::path& path, Read&& read) {
    std::error_code ec;
    if (!std::filesystem::is_regular_file(path, ec)) fail<FileError>(path.string(), "an existing FITS file");
    fitsfile* f = nullptr;
    int status = 0;
    fits_open_diskfile(&f, path.c_str(), READONLY, &status);
    if (status) fits_fail(path, status, "open");
    struct Closer {
        fitsfile* f;
        ~Closer() {
            int s = 0;
            fits_close_file(f, &s);
        }
    } closer{f};
    return read(f);
}

}  // namespace detail

/// Writes `image` to `path` (atomically) with `header` keywords.
inline void write_fits(const std::filesystem::path& path, const Image& image, const FitsHeader& header = {}) {
    detail::fits_write_planes(path, {image}, header);
}
/// Writes a cube of equally sized planes (NAXIS3 = planes.size()) to `path` (atomically).
inline void write_fits(const std::filesystem::path& path, const std::vector<Image>& planes,
                       const FitsHeader& header = {}) {
    detail::fits_write_planes(path, planes, header);
}

/// Reads the primary image or cube of `path`, with its keywords. Throws `FileError` naming the file.
inline FitsData read_fits(const std::filesystem::path& path) {
    return detail::fits_read_file(path, [&](fitsfile* f) { return detail::fits_read_hdu(path, f, false); });
}

/// A named image extension of a multi-extension FITS file (EXTNAME = `name`).
struct FitsExtension {
    /// EXTNAME.
    std::string name;
    /// The extension's planes.
    std::vector<Image> planes;
    /// Its own keywords.
    FitsHeader header = {};
};

/// Writes a multi-extension FITS file atomically: a header-only primary HDU with `primary` keywords, then one
/// image extension per entry.
inline void write_fits_extensions(const std::filesystem::path& path, const FitsHeader& primary,
                                  const std::vector<FitsExtension>& extensions) {
    for (const auto& k : primary) detail::require(!k.key.empty() && k.key.size() <= 8, "FITS keyword name", "1 to 8 characters", k.key);
    for (const auto& e : extensions) {
        detail::require(!e.name.empty() && e.name.size() <= 68, "FITS extension name", "1 to 68 characters", e.name);
        detail::require_planes(e.planes, e.header);
    }
    detail::fits_write_file(path, [&](fitsfile* f, int& status) {
        detail::fits_append_hdu(f, {}, primary, status);
        for (const auto& e : extensions) {
            FitsHeader header = e.header;
            header.push_back({"EXTNAME", e.name, ""});
            detail::fits_append_hdu(f, e.planes, header, status);
        }
    });
}

/// What a multi-extension FITS file holds: the primary header's keywords and the extensions by name.
struct FitsExtensions {
    /// The primary header's keywords, as text.
    std::map<std::string, std::string> primary;
    /// The extensions by EXTNAME.
    std::map<std::string, FitsData> extensions;

    /// Whether there is an extension called `name`.
    [[nodiscard]] bool has(const std::string& name) const { return extensions.contains(name); }
    /// The extension called `name`; throws `FileError` naming `file` if there is none.
    [[nodiscard]] const FitsData& at(const std::string& name, const std::filesystem::path& file) const {
        const auto it = extensions.find(name);
        if (it == extensions.end()) detail::fail<FileError>(file.string(), "a FITS extension named " + name);
        return it->second;
    }
};

/// Reads every HDU of a multi-extension FITS file; throws `FileError` naming the file.
inline FitsExtensions read_fits_extensions(const std::filesystem::path& path) {
    return detail::fits_read_file(path, [&](fitsfile* f) {
        FitsExtensions out;
        int status = 0, count = 0;
        fits_get_num_hdus(f, &count, &status);
        if (status) detail::fits_fail(path, status, "count HDUs");
        out.primary = detail::fits_read_hdu(path, f, true).keywords;
        for (int h = 2; h <= count; ++h) {
            int type = 0;
            fits_movabs_hdu(f, h, &type, &status);
            if (status) detail::fits_fail(path, status, "move to HDU " + std::to_string(h));
            if (type != IMAGE_HDU) detail::fail<FileError>(path.string(), "image extensions only", "HDU ", h, " of another type");
            FitsData data = detail::fits_read_hdu(path, f, true);
            const auto name = data.keywords.find("EXTNAME");
            if (name == data.keywords.end()) detail::fail<FileError>(path.string(), "an EXTNAME in every extension", "none in HDU ", h);
            out.extensions[name->second] = std::move(data);
        }
        return out;
    });
}

/// Reads a 2-D image from `path`; throws `FileError` if the file holds a cube or is not FITS.
inline Image read_fits_image(const std::filesystem::path& path) {
    FitsData data = read_fits(path);
    if (data.planes.size() != 1)
        detail::fail<FileError>(path.string(), "a 2-D image", "a cube of ", data.planes.size(), " planes");
    return std::move(data.planes.front());
}

/// Reads a 2-D map from `path` and checks its size against `rows` × `cols`.
inline Image read_fits_image(const std::filesystem::path& path, Eigen::Index rows, Eigen::Index cols) {
    Image image = read_fits_image(path);
    if (image.rows() != rows || image.cols() != cols)
        detail::fail<FileError>(path.string(), "an image of " + std::to_string(rows) + "x" + std::to_string(cols) + " pixels", image.rows(), "x",
                                image.cols());
    return image;
}

}  // namespace darkhole
