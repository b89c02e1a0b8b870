// Test helper for the `darkhole` program's tests, reading through cfitsio (darkhole::read_fits):
//   fits_tool check FILE KEY...        exit 0 if FILE opens as FITS and carries every KEY, else 1 with the reason
//   fits_tool write FILE ROWS COLS     write a ROWS x COLS image of ones (a map of the wrong size, on purpose)
//   fits_tool junk FILE                write bytes that are not FITS
//   fits_tool screen FILE PIXELS RMS POWER SEED
//                                      write a random screen on a PIXELS-wide pupil, rms RMS over the disk, PSD ∝ f^-POWER
//   fits_tool command-map FILE OUTPUTS HEIGHTS SEED
//                                      write a random OUTPUTS x HEIGHTS command map of full column rank (2 on the diagonal,
//                                      uniform ±0.5 / sqrt(HEIGHTS) elsewhere): heights to a bench's own commands
//   fits_tool deeper INITIAL FINAL FACTOR
//                                      exit 0 if INITIAL / FINAL ≥ FACTOR (two mean intensities from a summary), else 1
//   fits_tool same A B TOLERANCE       exit 0 if A and B differ by at most TOLERANCE relative to the larger, else 1
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <random>
#include <string>

#include "darkhole/io/fits.hpp"
#include "darkhole/masks/shapes.hpp"
#include "darkhole/optics/aberrations.hpp"

int main(int argc, char** argv) {
    if (argc < 3) {
        std::fprintf(stderr, "usage: fits_tool check FILE KEY... | write FILE ROWS COLS | junk FILE | screen FILE PIXELS RMS POWER SEED | command-map FILE OUTPUTS HEIGHTS SEED | deeper INITIAL FINAL FACTOR | same A B TOLERANCE\n");
        return 2;
    }
    const std::string mode = argv[1];
    try {
        if (mode == "check") {
            const darkhole::FitsData data = darkhole::read_fits(argv[2]);
            for (int i = 3; i < argc; ++i)
                if (!data.keywords.contains(argv[i])) {
                    std::fprintf(stderr, "%s: keyword %s missing\n", argv[2], argv[i]);
                    return 1;
                }
            std::printf("%s: %zu plane(s) of %ldx%ld, keywords present\n", argv[2], data.planes.size(),
                        static_cast<long>(data.planes.front().rows()), static_cast<long>(data.planes.front().cols()));
            return 0;
        }
        if (mode == "write" && argc == 5) {
            darkhole::write_fits(argv[2], darkhole::Image::Ones(std::stol(argv[3]), std::stol(argv[4])));
            return 0;
        }
        if (mode == "screen" && argc == 7) {
            const darkhole::PupilGrid grid(std::stoi(argv[3]), 8.0);
            const darkhole::ScreenOptions options{.power_law = std::stod(argv[5]), .seed = std::stoull(argv[6])};
            darkhole::write_fits(argv[2], darkhole::power_law_screen(grid, darkhole::circular_aperture(grid), std::stod(argv[4]), options));
            return 0;
        }
        if (mode == "command-map" && argc == 6) {
            const long outputs = std::stol(argv[3]), heights = std::stol(argv[4]);
            std::mt19937_64 engine(std::stoull(argv[5]));
            std::uniform_real_distribution<double> uniform(-0.5, 0.5);
            darkhole::Image m(outputs, heights);
            for (long c = 0; c < heights; ++c)
                for (long r = 0; r < outputs; ++r) m(r, c) = (r == c ? 2.0 : 0.0) + uniform(engine) / std::sqrt(static_cast<double>(heights));
            darkhole::write_fits(argv[2], m);
            return 0;
        }
        if (mode == "deeper" && argc == 5) {
            const double initial = std::stod(argv[2]), final = std::stod(argv[3]), factor = std::stod(argv[4]);
            const bool deeper = final > 0 && initial / final >= factor;
            std::fprintf(deeper ? stdout : stderr, "mean normalised intensity %.3e -> %.3e: %.1fx deeper (%s %.1fx)\n", initial, final,
                         initial / final, deeper ? "at least" : "expected at least", factor);
            return deeper ? 0 : 1;
        }
        if (mode == "same" && argc == 5) {  // two values equal to a relative tolerance
            const double a = std::stod(argv[2]), b = std::stod(argv[3]), tolerance = std::stod(argv[4]);
            const double apart = std::abs(a - b) / std::max(std::abs(a), std::abs(b));
            const bool same = a == b || apart <= tolerance;
            std::fprintf(same ? stdout : stderr, "%.17g and %.17g: %.2e apart (%s %.1e)\n", a, b, a == b ? 0.0 : apart,
                         same ? "within" : "expected at most", tolerance);
            return same ? 0 : 1;
        }
        if (mode == "junk") {
            std::ofstream(argv[2]) << "SIMPLE? not really a FITS file\n";
            return 0;
        }
    } catch (const std::exception& e) {
        std::fprintf(stderr, "%s\n", e.what());
        return 1;
    }
    std::fprintf(stderr, "fits_tool: unknown mode %s\n", argv[1]);
    return 2;
}
