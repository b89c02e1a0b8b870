#include <doctest/doctest.h>
#include <png.h>

#include <filesystem>
#include <fstream>
#include <random>

#include "darkhole/io/io.hpp"
#include "test_support.hpp"

using namespace darkhole;
namespace fs = std::filesystem;

using test::files_in;
using test::scratch;

TEST_CASE("FITS image and cube round trip with keywords") {
    const fs::path dir = scratch("fits");
    Image image(3, 5);
    for (int r = 0; r < 3; ++r)
        for (int c = 0; c < 5; ++c) image(r, c) = 10 * r + c + 0.25;
    write_fits(dir / "image.fits", image,
               {{"WAVELEN", 1.667e-6, "wavelength [m]"}, {"NITER", 10L, ""}, {"NORM", std::string("off-axis PSF peak")},
                {"DEEP", true}});
    const FitsData data = read_fits(dir / "image.fits");
    REQUIRE(data.planes.size() == 1);
    CHECK((data.planes[0] - image).abs().maxCoeff() == 0.0);
    CHECK(data.number("WAVELEN") == doctest::Approx(1.667e-6).scale(0));
    CHECK(data.number("NITER") == 10);
    CHECK(data.number("NAXIS1") == 5);  // x runs along the columns
    CHECK(data.text("NORM") == "off-axis PSF peak");
    CHECK(data.text("DEEP") == "T");
    CHECK_THROWS_AS((void)data.number("NORM"), FileError);
    CHECK_THROWS_AS((void)data.number("ABSENT"), FileError);

    const std::vector<Image> cube = {image, 2 * image, 3 * image};
    write_fits(dir / "cube.fits", cube);
    const FitsData back = read_fits(dir / "cube.fits");
    REQUIRE(back.planes.size() == 3);
    CHECK((back.planes[2] - 3 * image).abs().maxCoeff() == 0.0);
    CHECK_THROWS_WITH_AS(read_fits_image(dir / "cube.fits"), doctest::Contains("cube"), FileError);
    CHECK(files_in(dir) == 2);  // no temporary files left behind
}

TEST_CASE("FITS reading names the file and the problem") {
    const fs::path dir = scratch("fits_bad");
    CHECK_THROWS_WITH_AS(read_fits(dir / "missing.fits"), doctest::Contains("missing.fits"), FileError);
    {
        std::ofstream junk(dir / "junk.fits", std::ios::binary);
        std::mt19937 engine(1);
        for (int i = 0; i < 5000; ++i) junk.put(static_cast<char>(engine() & 0xff));
    }
    CHECK_THROWS_WITH_AS(read_fits(dir / "junk.fits"), doctest::Contains("junk.fits"), FileError);
    write_fits(dir / "small.fits", Image::Ones(4, 4));
    CHECK_THROWS_WITH_AS(read_fits_image(dir / "small.fits", 8, 8), doctest::Contains("small.fits: expected an image of 8x8 pixels, got 4x4"),
                         FileError);
    write_fits(dir / "cube2.fits", std::vector<Image>{Image::Ones(2, 2), Image::Ones(2, 2)});
    CHECK_THROWS_WITH_AS(read_fits_image(dir / "cube2.fits"), doctest::Contains("cube2.fits: expected a 2-D image, got a cube of 2 planes"),
                         FileError);
    CHECK_THROWS_WITH_AS(write_fits(dir / "no_such_dir" / "x.fits", Image::Ones(2, 2)), doctest::Contains("no_such_dir"),
                         FileError);
    CHECK_THROWS_WITH_AS(write_fits(dir / "k.fits", Image::Ones(2, 2), {{"TOOLONGKEY", 1.0}}), doctest::Contains("keyword"),
                         Error);
    CHECK_THROWS_WITH_AS(write_fits(dir / "cube.fits", std::vector<Image>{Image::Ones(2, 2), Image::Ones(3, 2)}),
                         doctest::Contains("cube plane"), Error);
    CHECK(!fs::exists(dir / "k.fits"));
    CHECK(files_in(dir) == 3);
}

TEST_CASE("PNG quick look: size, colour bar, orientation and text chunks") {
    const fs::path dir = scratch("png");
    Image image = Image::Constant(10, 20, 1e-6);
    image(0, 0) = 1.0;  // bottom-left pixel of the picture
    write_png(dir / "img.png", image, {.zoom = 2, .text = {{"Normalization", "off-axis PSF peak"}}});

    png_image decoded{};
    decoded.version = PNG_IMAGE_VERSION;
    REQUIRE(png_image_begin_read_from_file(&decoded, (dir / "img.png").c_str()));
    decoded.format = PNG_FORMAT_RGB;
    std::vector<unsigned char> rgb(PNG_IMAGE_SIZE(decoded));
    REQUIRE(png_image_finish_read(&decoded, nullptr, rgb.data(), 0, nullptr));
    CHECK(decoded.height == 20);
    CHECK(decoded.width > 40);  // map plus colour bar
    const auto pixel = [&](unsigned x, unsigned y) {
        const std::size_t at = (static_cast<std::size_t>(y) * decoded.width + x) * 3;
        return std::array<int, 3>{rgb[at], rgb[at + 1], rgb[at + 2]};
    };
    CHECK(pixel(0, 19) == std::array<int, 3>{252, 255, 164});  // the maximum, top colour of inferno, bottom-left
    CHECK(pixel(10, 5) == std::array<int, 3>{0, 0, 4});        // 1e-6 is the bottom of the auto log range
    png_image_free(&decoded);

    // text chunks
    std::FILE* fp = std::fopen((dir / "img.png").c_str(), "rb");
    png_structp png = png_create_read_struct(PNG_LIBPNG_VER_STRING, nullptr, nullptr, nullptr);
    png_infop info = png_create_info_struct(png);
    png_init_io(png, fp);
    png_read_info(png, info);
    png_textp text = nullptr;
    int count = 0;
    png_get_text(png, info, &text, &count);
    bool found = false;
    for (int i = 0; i < count; ++i) found |= std::string(text[i].key) == "Normalization";
    png_destroy_read_struct(&png, &info, nullptr);
    std::fclose(fp);
    CHECK(found);
    CHECK(files_in(dir) == 1);
}

TEST_CASE("PNG writing rejects what it cannot draw") {
    const fs::path dir = scratch("png_bad");
    CHECK_THROWS_WITH_AS(write_png(dir / "a.png", Image(0, 0)), doctest::Contains("non-empty"), Error);
    CHECK_THROWS_WITH_AS(write_png(dir / "b.png", Image::Constant(4, 4, -1.0)), doctest::Contains("log scale"), Error);
    CHECK_THROWS_WITH_AS(write_png(dir / "c.png", Image::Ones(4, 4), {.zoom = 0}), doctest::Contains("zoom"), Error);
    CHECK_THROWS_WITH_AS(write_png(dir / "missing" / "d.png", Image::Ones(4, 4)), doctest::Contains("missing"), FileError);
    write_png(dir / "linear.png", Image::Constant(4, 4, -1.0), {.log_scale = false});
    CHECK(files_in(dir) == 1);
}

TEST_CASE("figures through gnuplot: an image with its outline, curves, and panels side by side") {
    const fs::path dir = scratch("figures");
    const FocalGrid grid(3.5, 40);
    Image image = Image::Constant(40, 40, 1e-7);
    image(20, 20) = 1.0;
    const ImagePlot plot{.title = "a_title with ^ and _", .colorbar_label = "intensity", .axes = PlotAxes::of(grid),
                         .outline = half_dark_hole(grid, Side::right, 2.0, 3.0, 6.0)};
    const CurvePlot curves{.title = "curves", .x_label = "x", .y_label = "y",
                           .curves = {{"one", {1, 2, 3}, {1e-3, 1e-4, 1e-5}, true}, {"two", {1, 2, 3}, {1e-4, 1e-5, 1e-6}}}};
    plot_image(dir / "image.png", image, plot);
    plot_curves(dir / "curves.png", curves);
    plot_panels(dir / "panels.png", "three_panels", {ImagePanel{image, plot}, ImagePanel{image, plot}, curves}, 1500, 500);
    const auto size_of = [](const fs::path& path) {
        png_image decoded{};
        decoded.version = PNG_IMAGE_VERSION;
        REQUIRE(png_image_begin_read_from_file(&decoded, path.c_str()));
        const std::pair<unsigned, unsigned> size{decoded.width, decoded.height};
        png_image_free(&decoded);
        return size;
    };
    CHECK(size_of(dir / "image.png") == std::pair<unsigned, unsigned>{720, 600});
    CHECK(size_of(dir / "curves.png") == std::pair<unsigned, unsigned>{800, 560});
    CHECK(size_of(dir / "panels.png") == std::pair<unsigned, unsigned>{1500, 500});
    CHECK(files_in(dir) == 3);  // no temporary left
    CHECK_THROWS_WITH_AS(plot_panels(dir / "none.png", "t", {}, 800, 600), doctest::Contains("at least one panel"), Error);
    CHECK_THROWS_WITH_AS(plot_curves(dir / "empty.png", CurvePlot{}), doctest::Contains("at least one curve"), Error);
    CHECK(files_in(dir) == 3);
}

TEST_CASE("gnuplot text is shown literally: enhanced-text markup is escaped") {
    CHECK(detail::gnuplot_text("sphere_internal_half") == "\"sphere\\\\_internal\\\\_half\"");
    CHECK(detail::gnuplot_text("10^3 {x} \"q\"") == "\"10\\\\^3 \\\\{x\\\\} \\\"q\\\"\"");
}
