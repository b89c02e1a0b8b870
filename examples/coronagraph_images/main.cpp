// Writes the SPHERE APLC's masks and images, for the internal source and for the VLT pupil on sky, as FITS
// and PNG, and prints the mean normalised intensity in the half dark hole with and without aberrations.

#include <CLI/CLI.hpp>

#include <cstdio>
#include <filesystem>

#include "darkhole/darkhole.hpp"
#include "darkhole/io/io.hpp"

namespace fs = std::filesystem;
using namespace darkhole;

namespace {

double mean_in(const Region& region, const Image& image) {
    return region.map().select(image, 0.0).sum() / static_cast<double>(region.count());
}

void write_pupil_map(const fs::path& dir, const std::string& name, const std::string& title, const Image& map,
                     const sphere::Bench& bench, const FitsHeader& header) {
    write_fits(dir / (name + ".fits"), map, header);
    plot_image(dir / (name + ".png"), map,
               {.title = title, .colorbar_label = "transmission", .log_scale = false, .min = 0.0, .max = 1.0,
                .axes = PlotAxes::of(bench.pupil_grid)});
}

void write_focal_image(const fs::path& dir, const std::string& name, const std::string& title, const Image& image,
                       const sphere::Bench& bench, const Region& dark_hole, FitsHeader header) {
    header.push_back({"NORMALIZ", std::string("peak of off-axis PSF"), "image / off-axis PSF peak (no FPM)"});
    write_fits(dir / (name + ".fits"), image, header);
    plot_image(dir / (name + ".png"), image,
               {.title = title, .colorbar_label = "normalised intensity (off-axis PSF peak = 1)", .min = 1e-10, .max = 1.0,
                .axes = PlotAxes::of(bench.detector), .outline = dark_hole});
}

void run(sphere::Source source, const fs::path& dir, int pupil_pixels, std::uint64_t seed) {
    fs::create_directories(dir);
    const sphere::Bench bench = sphere::bench({.source = source, .pupil_pixels = pupil_pixels});
    const auto model = bench.aplc_model();
    const auto truth = model.with_aberrations(sphere::paper_aberrations(bench, seed));
    const Region dark_hole = half_dark_hole(bench.detector);
    const std::string what = source == sphere::Source::internal ? "internal source" : "VLT pupil";
    const AngularScale scale = sphere::angular_scale();
    const FitsHeader header = {
        {"WAVELEN", sphere::wavelength_m, "wavelength [m]"},
        {"PIXLAMD", bench.detector.pixels_per_lambda_d(), "detector pixels per lambda/D"},
        {"PIXSCALE", scale.mas_per_lambda_d() / bench.detector.pixels_per_lambda_d(), "detector pixel scale [mas]"},
        {"SOURCE", what, "light source"}};
    const FitsHeader pupil_header = {{"PUPPIX", static_cast<long>(bench.pupil_grid.pixels_across()), "pixels across D"},
                                     {"SOURCE", what, "light source"}};

    write_pupil_map(dir, "pupil", "Entrance pupil (" + what + ")", bench.pupil, bench, pupil_header);
    write_pupil_map(dir, "apodizer", "APLC apodizer (VLT-designed, 1 power iteration)", bench.apodizer, bench, pupil_header);
    write_pupil_map(dir, "lyot_stop", "Lyot stop (96 %, 20 % obstruction, 2.5 % spiders, 6 patches)", bench.lyot_stop,
                    bench, pupil_header);

    const Vector flat = model.flat_command();
    const Image psf = model.off_axis_psf();
    const Image clean = model.normalized_intensity(flat);
    const Image aberrated = truth.normalized_intensity(flat);
    write_focal_image(dir, "off_axis_psf", "Off-axis PSF (" + what + ")", psf, bench, dark_hole, header);
    write_focal_image(dir, "coronagraph_unaberrated", "APLC image, no aberrations (" + what + ")", clean, bench,
                      dark_hole, header);
    write_focal_image(dir, "coronagraph_aberrated", "APLC image, 70 nm rms phase + 8 % amplitude (" + what + ")",
                      aberrated, bench, dark_hole, header);

    std::printf("%-16s throughput %.3f | mean normalised intensity in the half dark hole: unaberrated %.3e, "
                "aberrated %.3e\n",
                what.c_str(), model.off_axis_throughput(bench.pupil), mean_in(dark_hole, clean),
                mean_in(dark_hole, aberrated));
}

}  // namespace

int main(int argc, char** argv) {
    CLI::App app{"SPHERE APLC masks and coronagraphic images (Potier et al. 2020 set-up)"};
    fs::path out = "out/coronagraph_images";
    int pupil_pixels = 256;
    std::uint64_t seed = 1;
    app.add_option("--out", out, "output folder")->capture_default_str();
    app.add_option("--pupil-pixels", pupil_pixels, "pixels across the pupil")->check(CLI::Range(32, 2048))->capture_default_str();
    app.add_option("--seed", seed, "seed of the aberration screens")->capture_default_str();
    CLI11_PARSE(app, argc, argv);
    try {
        run(sphere::Source::internal, out / "internal", pupil_pixels, seed);
        run(sphere::Source::on_sky, out / "vlt", pupil_pixels, seed);
        std::printf("images written to %s/{internal,vlt}\n", out.c_str());
    } catch (const darkhole::Error& e) {
        std::fprintf(stderr, "coronagraph_images: %s\n", e.what());
        return 1;
    }
}
