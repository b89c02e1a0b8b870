#pragma once
// Annotated figures drawn by gnuplot (Debian package gnuplot-nox): images with axes, a labelled colour bar and
// a dashed dark-hole outline, and curve plots. The data go to a temporary folder, gnuplot renders with its
// pngcairo terminal, and the PNG is renamed onto its target only when complete.

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <optional>
#include <sstream>
#include <string>
#include <variant>
#include <vector>

#include "darkhole/core/grid.hpp"
#include "darkhole/io/atomic_file.hpp"
#include "darkhole/io/png.hpp"
#include "darkhole/masks/dark_hole.hpp"

namespace darkhole {

/// Axes of an image plot: the sample spacing and the coordinate of the array's centre, in `unit`.
struct PlotAxes {
    /// Sample spacing, in `unit`.
    double step = 1.0;
    /// x of the array's centre, in `unit`.
    double center_x = 0.0;
    /// y of the array's centre, in `unit`.
    double center_y = 0.0;
    /// The axes' unit ("λ/D", "D", "mas").
    std::string unit = "λ/D";

    /// Axes of a focal grid, in λ/D.
    static PlotAxes of(const FocalGrid& g) { return {g.pixel_size(), g.center_x(), g.center_y(), "λ/D"}; }
    /// Axes of a pupil grid, in units of D.
    static PlotAxes of(const PupilGrid& g) { return {g.pixel_size(), 0.0, 0.0, "D"}; }
};

/// How `plot_image` draws an array.
struct ImagePlot {
    /// The title above the image.
    std::string title;
    /// The colour bar's label.
    std::string colorbar_label;
    /// Logarithmic colour scale.
    bool log_scale = true;
    /// Colour range; NaN takes it from the data (log: max and max / 1e8).
    double min = std::numeric_limits<double>::quiet_NaN();
    /// The colour range's top; NaN: from the data.
    double max = std::numeric_limits<double>::quiet_NaN();
    /// The axes.
    PlotAxes axes = {};
    /// A region whose outline is drawn dashed (must share the image's shape).
    std::optional<Region> outline = std::nullopt;
    /// The figure's width, pixels.
    int width_px = 720;
    /// The figure's height, pixels.
    int height_px = 600;
};

/// One curve of a `CurvePlot`.
struct Curve {
    /// The legend's label.
    std::string label;
    /// Abscissae.
    std::vector<double> x;
    /// Ordinates (as many as `x`).
    std::vector<double> y;
    /// Drawn dashed.
    bool dashed = false;
};

/// How `plot_curves` draws curves.
struct CurvePlot {
    /// The title above the plot.
    std::string title = {};
    /// The x axis's label.
    std::string x_label = {};
    /// The y axis's label.
    std::string y_label = {};
    /// Logarithmic y axis.
    bool log_y = true;
    /// The curves, each with its legend entry.
    std::vector<Curve> curves = {};
    /// The figure's width, pixels.
    int width_px = 800;
    /// The figure's height, pixels.
    int height_px = 560;
};

namespace detail {

/// A gnuplot single-quoted string.
inline std::string gnuplot_quote(const std::string& s) {
    std::string out(1, '\'');
    for (char c : s) {
        out.push_back(c);
        if (c == '\'') out.push_back('\'');
    }
    out.push_back('\'');
    return out;
}
/// A gnuplot double-quoted string shown literally by the enhanced-text terminal (no sub- or superscripts).
inline std::string gnuplot_text(const std::string& s) {
    std::string out(1, '"');
    for (char c : s) {
        if (c == '"' || c == '\\') out.push_back('\\');
        else if (c == '_' || c == '^' || c == '@' || c == '&' || c == '~' || c == '{' || c == '}') out += "\\\\";
        out.push_back(c);
    }
    out.push_back('"');
    return out;
}

/// A temporary folder, removed with everything in it when this goes out of scope.
class ScratchFolder {
public:
    ScratchFolder() {
        std::string pattern = (std::filesystem::temp_directory_path() / "darkhole-plot-XXXXXX").string();
        if (!::mkdtemp(pattern.data())) fail<FileError>("plot scratch folder", "a writable temporary directory");
        path_ = pattern;
    }
    ScratchFolder(const ScratchFolder&) = delete;
    ScratchFolder& operator=(const ScratchFolder&) = delete;
    ~ScratchFolder() {
        std::error_code ec;
        std::filesystem::remove_all(path_, ec);
    }
    [[nodiscard]] const std::filesystem::path& path() const { return path_; }

private:
    std::filesystem::path path_;
};

/// gnuplot's palette from the same "inferno" anchors as `write_png`.
inline std::string gnuplot_palette() {
    std::ostringstream out;
    out << "set palette defined (";
    for (std::size_t i = 0; i < inferno_anchors.size(); ++i) {
        char rgb[16];
        std::snprintf(rgb, sizeof rgb, "'#%02x%02x%02x'", static_cast<int>(inferno_anchors[i][0]),
                      static_cast<int>(inferno_anchors[i][1]), static_cast<int>(inferno_anchors[i][2]));
        out << (i ? ", " : "") << i << ' ' << rgb;
    }
    out << ")\n";
    return out.str();
}

/// The lines every figure script starts with: PNG terminal and output file.
inline void gnuplot_preamble(std::ostream& s, const AtomicFile& file, int width, int height) {
    s << "set terminal pngcairo enhanced size " << width << "," << height << " font 'DejaVu Sans,11'\n"
      << "set output " << gnuplot_quote(file.temporary().string()) << "\n";
}

/// Saves `script` (which writes `file.temporary()`) in `scratch`, runs gnuplot on it, then commits the file.
inline void run_gnuplot_script(const std::string& script_text, AtomicFile& file, const ScratchFolder& scratch) {
    const auto script = scratch.path() / "plot.gp";
    std::ofstream(script) << script_text;
    const std::string log = (scratch.path() / "gnuplot.log").string();
    const std::string command = "gnuplot " + gnuplot_quote(script.string()) + " > " + gnuplot_quote(log) + " 2>&1";
    const int rc = std::system(command.c_str());
    std::error_code ec;
    if (rc != 0 || !std::filesystem::exists(file.temporary(), ec) || std::filesystem::file_size(file.temporary(), ec) == 0) {
        std::ifstream in(log);
        std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
        if (text.size() > 400) text = text.substr(text.size() - 400);
        fail<FileError>(file.target().string(),
                        "a figure drawn by gnuplot (is the Debian package gnuplot-nox installed?); gnuplot said: ",
                        text.empty() ? std::string("nothing") : text);
    }
    file.commit();
}

/// Segments along the pixel edges where membership of `region` changes, as gnuplot line data; collinear
/// edges are merged so a dashed line stays dashed.
inline std::string outline_segments(const Region& region, const PlotAxes& axes) {
    const BoolMap& m = region.map();
    const Eigen::Index rows = m.rows(), cols = m.cols();
    const double x0 = axes.center_x - 0.5 * cols * axes.step, y0 = axes.center_y - 0.5 * rows * axes.step;
    const auto at = [&](Eigen::Index r, Eigen::Index c) { return r >= 0 && r < rows && c >= 0 && c < cols && m(r, c); };
    std::ostringstream out;
    const auto segment = [&](double xa, double ya, double xb, double yb) {
        out << xa << ' ' << ya << '\n' << xb << ' ' << yb << "\n\n";
    };
    for (Eigen::Index r = 0; r <= rows; ++r)  // horizontal edges, below row r
        for (Eigen::Index c = 0; c < cols;) {
            if (at(r, c) == at(r - 1, c)) { ++c; continue; }
            const Eigen::Index start = c;
            while (c < cols && at(r, c) != at(r - 1, c)) ++c;
            segment(x0 + start * axes.step, y0 + r * axes.step, x0 + c * axes.step, y0 + r * axes.step);
        }
    for (Eigen::Index c = 0; c <= cols; ++c)  // vertical edges, left of column c
        for (Eigen::Index r = 0; r < rows;) {
            if (at(r, c) == at(r, c - 1)) { ++r; continue; }
            const Eigen::Index start = r;
            while (r < rows && at(r, c) != at(r, c - 1)) ++r;
            segment(x0 + c * axes.step, y0 + start * axes.step, x0 + c * axes.step, y0 + r * axes.step);
        }
    return out.str();
}

/// The gnuplot commands that draw `image` (its data files go to `scratch`, named after `tag`).
inline void image_panel(std::ostream& s, const Image& image, const ImagePlot& plot, const ScratchFolder& scratch,
                        const std::string& tag) {
    require(image.rows() > 0 && image.cols() > 0, "plot_image image", "a non-empty image");
    require(plot.axes.step > 0, "ImagePlot axes step", "a positive sample spacing");
    require(plot.width_px >= 100 && plot.height_px >= 100, "ImagePlot size", "at least 100x100 pixels");
    if (plot.outline)
        require_shape(plot.outline->map(), image.rows(), image.cols(), "ImagePlot outline");
    double lo = plot.min, hi = plot.max;
    const Image finite = image.isFinite().select(image, std::numeric_limits<double>::quiet_NaN());
    double data_max = -INFINITY, data_min = INFINITY;
    for (Eigen::Index i = 0; i < image.size(); ++i)
        if (std::isfinite(image(i))) data_max = std::max(data_max, image(i)), data_min = std::min(data_min, image(i));
    require(std::isfinite(data_max), "plot_image image", "some finite values");
    if (std::isnan(hi)) hi = data_max;
    if (std::isnan(lo)) lo = plot.log_scale ? hi * 1e-8 : data_min;
    if (plot.log_scale) require(hi > 0 && lo > 0, "plot_image image", "positive values for a log scale");
    if (hi <= lo) hi = lo + (lo == 0 ? 1.0 : std::abs(lo) * 1e-6);

    const auto data = scratch.path() / (tag + ".bin");
    {
        std::ofstream out(data, std::ios::binary);
        for (Eigen::Index r = 0; r < image.rows(); ++r)
            for (Eigen::Index c = 0; c < image.cols(); ++c) {
                double v = finite(r, c);
                if (plot.log_scale && std::isfinite(v)) v = std::max(v, lo);
                out.write(reinterpret_cast<const char*>(&v), sizeof v);
            }
    }
    const auto& a = plot.axes;
    const double x0 = a.center_x - 0.5 * (image.cols() - 1) * a.step, y0 = a.center_y - 0.5 * (image.rows() - 1) * a.step;
    s.precision(10);
    s << "set title " << gnuplot_text(plot.title) << "\n";
    s << "set xlabel " << gnuplot_text("x [" + a.unit + "]") << "\n"
      << "set ylabel " << gnuplot_text("y [" + a.unit + "]") << "\n"
      << "set cblabel " << gnuplot_text(plot.colorbar_label) << "\n"
      << "set size ratio -1\nset tics out\nunset key\n"
      << "set xrange [" << x0 - 0.5 * a.step << ":" << x0 + (image.cols() - 0.5) * a.step << "]\n"
      << "set yrange [" << y0 - 0.5 * a.step << ":" << y0 + (image.rows() - 0.5) * a.step << "]\n"
      << "set cbrange [" << lo << ":" << hi << "]\n" << gnuplot_palette();
    if (plot.log_scale) s << "set logscale cb\nset format cb '10^{%L}'\n";
    s << "plot " << gnuplot_quote(data.string()) << " binary array=(" << image.cols() << "," << image.rows()
      << ") format='%float64' dx=" << a.step << " dy=" << a.step << " origin=(" << x0 << "," << y0 << ") with image";
    if (plot.outline) {
        const auto outline = scratch.path() / (tag + "-outline.dat");
        std::ofstream(outline) << outline_segments(*plot.outline, a);
        s << ", " << gnuplot_quote(outline.string()) << " with lines dt 2 lw 1.5 lc rgb '#40c0ff'";
    }
    s << "\n";
}

}  // namespace detail

/// Draws `image` (row 0 at the bottom) as a PNG figure at `path`.
inline void plot_image(const std::filesystem::path& path, const Image& image, const ImagePlot& plot) {
    const detail::ScratchFolder scratch;
    detail::AtomicFile file(path);
    std::ostringstream s;
    detail::gnuplot_preamble(s, file, plot.width_px, plot.height_px);
    detail::image_panel(s, image, plot, scratch, "image");
    detail::run_gnuplot_script(s.str(), file, scratch);
}

namespace detail {

/// The gnuplot commands that draw the curves of `plot` (data files to `scratch`, named after `tag`).
inline void curves_panel(std::ostream& s, const CurvePlot& plot, const ScratchFolder& scratch, const std::string& tag) {
    require(!plot.curves.empty(), "CurvePlot curves", "at least one curve");
    s << "set title " << gnuplot_text(plot.title) << "\n"
      << "set xlabel " << gnuplot_text(plot.x_label) << "\n"
      << "set ylabel " << gnuplot_text(plot.y_label) << "\n"
      << "set grid\nset key outside right top\n";
    if (plot.log_y) s << "set logscale y\nset format y '10^{%L}'\n";
    s << "plot ";
    for (std::size_t i = 0; i < plot.curves.size(); ++i) {
        const Curve& c = plot.curves[i];
        require(c.x.size() == c.y.size() && !c.x.empty(), "Curve x/y", "equally long, non-empty samples");
        const auto data = scratch.path() / (tag + "-curve" + std::to_string(i) + ".dat");
        std::ofstream out(data);
        out.precision(12);
        for (std::size_t k = 0; k < c.x.size(); ++k)
            if (std::isfinite(c.x[k]) && std::isfinite(c.y[k]) && (!plot.log_y || c.y[k] > 0)) out << c.x[k] << ' ' << c.y[k] << '\n';
        s << (i ? ", " : "") << gnuplot_quote(data.string()) << " with lines lw 2" << (c.dashed ? " dt 2" : "")
          << " title " << gnuplot_text(c.label);
    }
    s << "\n";
}

}  // namespace detail

/// Draws the curves of `plot` as a PNG figure at `path`.
inline void plot_curves(const std::filesystem::path& path, const CurvePlot& plot) {
    detail::require(plot.width_px >= 100 && plot.height_px >= 100, "CurvePlot size", "at least 100x100 pixels");
    const detail::ScratchFolder scratch;
    detail::AtomicFile file(path);
    std::ostringstream s;
    detail::gnuplot_preamble(s, file, plot.width_px, plot.height_px);
    detail::curves_panel(s, plot, scratch, "curves");
    detail::run_gnuplot_script(s.str(), file, scratch);
}

/// An image and how to draw it, as one panel of `plot_panels`.
struct ImagePanel {
    /// The array drawn.
    Image image;
    /// How it is drawn.
    ImagePlot plot;
};

/// One panel of a multi-panel figure.
using FigurePanel = std::variant<ImagePanel, CurvePlot>;

/// Draws `panels` side by side in one PNG figure under `title` (each panel keeps its own title and axes; their
/// own sizes are ignored).
inline void plot_panels(const std::filesystem::path& path, const std::string& title, const std::vector<FigurePanel>& panels,
                        int width_px, int height_px) {
    detail::require(!panels.empty(), "plot_panels panels", "at least one panel");
    detail::require(width_px >= 100 && height_px >= 100, "plot_panels size", "at least 100x100 pixels");
    const detail::ScratchFolder scratch;
    detail::AtomicFile file(path);
    std::ostringstream s;
    detail::gnuplot_preamble(s, file, width_px, height_px);
    s << "set multiplot layout 1," << panels.size() << " title " << detail::gnuplot_text(title) << " font ',14'\n";
    for (std::size_t i = 0; i < panels.size(); ++i) {
        if (i) s << "reset\n";  // keeps terminal and output, clears the previous panel's settings
        const std::string tag = "panel" + std::to_string(i);
        // margins (in characters) leave room for the y label, the colour bar label and the curve key
        if (const auto* image = std::get_if<ImagePanel>(&panels[i])) {
            s << "set lmargin 9\nset rmargin 13\n";
            detail::image_panel(s, image->image, image->plot, scratch, tag);
        } else {
            s << "set lmargin 11\nset rmargin 22\n";
            detail::curves_panel(s, std::get<CurvePlot>(panels[i]), scratch, tag);
        }
    }
    s << "unset multiplot\n";
    detail::run_gnuplot_script(s.str(), file, scratch);
}

}  // namespace darkhole
