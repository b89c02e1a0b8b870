#pragma once
// Quick-look PNG images of an array through libpng: linear or log scale, a colour map and a colour bar with a
// tick at every decade. The scale, range and any caller's notes (e.g. the normalisation) are written into the
// file's text chunks, where image viewers and `pnginfo`/`identify -verbose` show them.

#include <png.h>

#include <array>
#include <cmath>
#include <csetjmp>
#include <cstdio>
#include <filesystem>
#include <limits>
#include <string>
#include <utility>
#include <vector>

#include "darkhole/core/types.hpp"
#include "darkhole/io/atomic_file.hpp"

namespace darkhole {

/// Colour maps for `write_png`.
enum class Colormap { inferno, gray };

/// How `write_png` renders an array.
struct PngOptions {
    /// Logarithmic scale.
    bool log_scale = true;
    /// Display range; NaN picks it from the data (log scale: max and max × `auto_dynamic_range`⁻¹).
    double min = std::numeric_limits<double>::quiet_NaN();
    /// The display range's top; NaN: from the data.
    double max = std::numeric_limits<double>::quiet_NaN();
    /// On a logarithmic scale without `min`: the range spans max / this to max.
    double auto_dynamic_range = 1e8;
    /// The colour map.
    Colormap colormap = Colormap::inferno;
    /// A colour bar on the right.
    bool colorbar = true;
    /// Each array pixel becomes zoom × zoom image pixels.
    int zoom = 1;
    /// Extra text chunks (key, text), e.g. {"Normalization", "peak of the off-axis PSF"}.
    std::vector<std::pair<std::string, std::string>> text = {};
};

namespace detail {

using Rgb = std::array<unsigned char, 3>;

/// Anchors of matplotlib's perceptually uniform "inferno" map at t = 0, 1/8, …, 1 (also gnuplot's palette).
inline constexpr std::array<std::array<double, 3>, 9> inferno_anchors = {{{0, 0, 4}, {31, 12, 72}, {85, 15, 109},
                                                                           {136, 34, 106}, {186, 54, 85}, {227, 89, 51},
                                                                           {249, 140, 10}, {249, 201, 50}, {252, 255, 164}}};

inline Rgb colormap_rgb(Colormap map, double t) {
    t = std::clamp(t, 0.0, 1.0);
    if (map == Colormap::gray) {
        const auto v = static_cast<unsigned char>(std::lround(255 * t));
        return {v, v, v};
    }
    const auto& anchors = inferno_anchors;
    const double s = t * 8.0;
    const int i = std::min(7, static_cast<int>(s));
    const double w = s - i;
    Rgb out{};
    for (int k = 0; k < 3; ++k)
        out[static_cast<std::size_t>(k)] = static_cast<unsigned char>(
            std::lround((1 - w) * anchors[static_cast<std::size_t>(i)][static_cast<std::size_t>(k)] +
                        w * anchors[static_cast<std::size_t>(i + 1)][static_cast<std::size_t>(k)]));
    return out;
}

/// libpng reports errors by longjmp; this function holds only trivially destructible locals around setjmp.
inline bool png_write_rgb(std::FILE* fp, int width, int height, const unsigned char* rgb, png_text* chunks,
                          int chunk_count) {
    png_structp png = png_create_write_struct(PNG_LIBPNG_VER_STRING, nullptr, nullptr, nullptr);
    if (!png) return false;
    png_infop info = png_create_info_struct(png);
    if (!info) {
        png_destroy_write_struct(&png, nullptr);
        return false;
    }
    if (setjmp(png_jmpbuf(png))) {
        png_destroy_write_struct(&png, &info);
        return false;
    }
    png_init_io(png, fp);
    png_set_IHDR(png, info, static_cast<png_uint_32>(width), static_cast<png_uint_32>(height), 8, PNG_COLOR_TYPE_RGB,
                 PNG_INTERLACE_NONE, PNG_COMPRESSION_TYPE_DEFAULT, PNG_FILTER_TYPE_DEFAULT);
    if (chunk_count > 0) png_set_text(png, info, chunks, chunk_count);
    png_write_info(png, info);
    for (int r = 0; r < height; ++r)
        png_write_row(png, const_cast<png_bytep>(rgb + static_cast<std::size_t>(r) * 3 * static_cast<std::size_t>(width)));
    png_write_end(png, nullptr);
    png_destroy_write_struct(&png, &info);
    return true;
}

}  // namespace detail

/// Writes `image` as a PNG quick look to `path` (atomically). Row 0 of the array is drawn at the bottom.
inline void write_png(const std::filesystem::path& path, const Image& image, const PngOptions& options = {}) {
    detail::require(image.rows() > 0 && image.cols() > 0, "write_png image", "a non-empty image");
    detail::require(options.zoom >= 1 && options.zoom <= 64, "PngOptions zoom", "between 1 and 64", options.zoom);
    detail::require(options.auto_dynamic_range > 1, "PngOptions auto_dynamic_range", "a range above 1");

    double lo = options.min, hi = options.max;
    double data_max = -std::numeric_limits<double>::infinity(), data_min_positive = std::numeric_limits<double>::infinity(),
           data_min = std::numeric_limits<double>::infinity();
    for (Eigen::Index i = 0; i < image.size(); ++i) {
        const double v = image.data()[i];
        if (!std::isfinite(v)) continue;
        data_max = std::max(data_max, v);
        data_min = std::min(data_min, v);
        if (v > 0) data_min_positive = std::min(data_min_positive, v);
    }
    if (std::isnan(hi)) hi = data_max;
    if (std::isnan(lo))
        lo = options.log_scale ? std::max(data_min_positive, hi / options.auto_dynamic_range) : data_min;
    if (options.log_scale) {
        detail::require(std::isfinite(hi) && hi > 0, "write_png image",
                        "some positive finite values for a log scale (or set PngOptions log_scale = false)");
        if (!std::isfinite(lo) || lo <= 0) lo = hi / options.auto_dynamic_range;
    }
    detail::require(std::isfinite(lo) && std::isfinite(hi), "write_png image", "some finite values");
    if (hi <= lo) hi = lo + (lo == 0 ? 1.0 : std::abs(lo) * 1e-12);
    const double a = options.log_scale ? std::log10(lo) : lo, b = options.log_scale ? std::log10(hi) : hi;
    const auto level = [&](double v) { return ((options.log_scale ? std::log10(std::max(v, lo)) : v) - a) / (b - a); };

    const int z = options.zoom;
    const int map_w = static_cast<int>(image.cols()) * z, map_h = static_cast<int>(image.rows()) * z;
    const int bar_gap = options.colorbar ? std::max(4, map_w / 40) : 0;
    const int bar_w = options.colorbar ? std::max(8, map_w / 16) : 0;
    const int tick_w = options.colorbar ? std::max(3, bar_w / 2) : 0;
    const int width = map_w + bar_gap + bar_w + tick_w, height = map_h;
    std::vector<unsigned char> rgb(static_cast<std::size_t>(width) * static_cast<std::size_t>(height) * 3, 255);
    const auto put = [&](int x, int y, detail::Rgb c) {
        const std::size_t at = (static_cast<std::size_t>(y) * static_cast<std::size_t>(width) + static_cast<std::size_t>(x)) * 3;
        rgb[at] = c[0], rgb[at + 1] = c[1], rgb[at + 2] = c[2];
    };
    const detail::Rgb not_finite = {0, 160, 160};
    for (int y = 0; y < map_h; ++y)
        for (int x = 0; x < map_w; ++x) {
            const double v = image(image.rows() - 1 - y / z, x / z);
            put(x, y, std::isfinite(v) ? detail::colormap_rgb(options.colormap, level(v)) : not_finite);
        }
    if (options.colorbar) {
        for (int y = 0; y < height; ++y) {
            const double t = 1.0 - (y + 0.5) / height;
            for (int x = 0; x < bar_w; ++x) put(map_w + bar_gap + x, y, detail::colormap_rgb(options.colormap, t));
        }
        if (options.log_scale)
            for (double d = std::ceil(a - 1e-12); d <= b + 1e-12; d += 1.0) {
                const int y = std::clamp(static_cast<int>(std::lround((1.0 - (d - a) / (b - a)) * (height - 1))), 0, height - 1);
                for (int x = map_w + bar_gap; x < width; ++x) put(x, y, {0, 0, 0});
            }
    }

    auto text = options.text;
    char range[128];
    std::snprintf(range, sizeof range, "%s scale from %.6g to %.6g%s", options.log_scale ? "log10" : "linear", lo, hi,
                  options.log_scale && options.colorbar ? "; colour-bar ticks at each decade" : "");
    text.emplace_back("Display range", range);
    text.emplace_back("Orientation", "array row 0 at the bottom; x to the right, y up");

    detail::AtomicFile file(path);
    std::FILE* fp = std::fopen(file.temporary().c_str(), "wb");
    if (!fp) detail::fail<FileError>(path.string(), "a writable PNG file");
    std::vector<png_text> chunks(text.size());
    for (std::size_t i = 0; i < text.size(); ++i) {
        chunks[i] = {};
        chunks[i].compression = PNG_TEXT_COMPRESSION_NONE;
        chunks[i].key = const_cast<char*>(text[i].first.c_str());
        chunks[i].text = const_cast<char*>(text[i].second.c_str());
    }
    const bool ok = detail::png_write_rgb(fp, width, height, rgb.data(), chunks.data(), static_cast<int>(chunks.size()));
    const bool closed = std::fclose(fp) == 0;
    if (!ok || !closed) detail::fail<FileError>(path.string(), "a PNG written completely (libpng or disk error)");
    file.commit();
}

}  // namespace darkhole
