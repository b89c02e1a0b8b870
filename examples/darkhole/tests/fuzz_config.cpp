// Fuzz test of the configuration reader: random bytes, byte flips, deleted and repeated lines, and values replaced
// by wrong types and extremes in a shipped configuration, and random --set overrides. Each must be read into an
// experiment (its model built) or rejected with darkhole::Error; any other exception fails, and a crash or a
// sanitizer report fails the CTest run.
//
// Usage: fuzz_config CONFIG.toml WORK_FOLDER [cases] [max_seconds]

#include <chrono>
#include <cstdio>
#include <fstream>
#include <random>
#include <sstream>

#include "darkhole/experiment/spec.hpp"
#include "darkhole/experiment/toml.hpp"

namespace fs = std::filesystem;
using namespace darkhole;

namespace {

std::vector<std::string> lines_of(const std::string& text) {
    std::vector<std::string> lines;
    std::istringstream in(text);
    for (std::string line; std::getline(in, line);) lines.push_back(line);
    return lines;
}
std::string joined(const std::vector<std::string>& lines) {
    std::string out;
    for (const auto& l : lines) out += l + "\n";
    return out;
}

const char* const wrong_values[] = {"-1", "0", "nan", "inf", "-inf", "1e300", "1e-300", "2147483648", "-9223372036854775808",
                                    "\"text\"", "true", "[1, 2]", "[[1, 2], [3]]", "{ a = 1 }", "1979-05-27", "\"\"",
                                    "99999999999999999999", "\"missing.fits\"", "0.5", "1000000", "[]", "'''x'''"};

/// The shipped configuration with one mutation.
std::string mutate(const std::vector<std::string>& lines, std::mt19937_64& engine) {
    std::vector<std::string> out = lines;
    const auto pick = [&](std::size_t n) { return std::uniform_int_distribution<std::size_t>(0, n - 1)(engine); };
    switch (pick(5)) {
        case 0: {  // random bytes
            std::string bytes(pick(4000), '\0');
            for (char& c : bytes) c = static_cast<char>(engine());
            return bytes;
        }
        case 1: {  // flip a few bytes
            std::string text = joined(out);
            for (std::size_t k = 0, n = 1 + pick(8); k < n; ++k) text[pick(text.size())] = static_cast<char>(engine());
            return text;
        }
        case 2:  // delete or repeat a line
            if (pick(2) == 0) out.erase(out.begin() + static_cast<std::ptrdiff_t>(pick(out.size())));
            else out.insert(out.begin() + static_cast<std::ptrdiff_t>(pick(out.size())), out[pick(out.size())]);
            return joined(out);
        default: {  // a value replaced by a wrong type or an extreme
            for (int tries = 0; tries < 100; ++tries) {
                std::string& line = out[pick(out.size())];
                const auto eq = line.find(" = ");
                if (eq == std::string::npos || line.starts_with('#')) continue;
                line = line.substr(0, eq + 3) + wrong_values[pick(std::size(wrong_values))];
                break;
            }
            return joined(out);
        }
    }
}

}  // namespace

int main(int argc, char** argv) {
    if (argc < 3) {
        std::fprintf(stderr, "usage: fuzz_config CONFIG.toml WORK_FOLDER [cases] [max_seconds]\n");
        return 2;
    }
    const fs::path config = argv[1], work = argv[2];
    const long cases = argc > 3 ? std::stol(argv[3]) : 400;
    const double max_seconds = argc > 4 ? std::stod(argv[4]) : 120.0;
    fs::create_directories(work);
    std::ifstream in(config);
    const std::vector<std::string> lines = lines_of({std::istreambuf_iterator<char>(in), {}});
    // small arrays so that a case that is accepted builds its model in milliseconds
    const std::vector<std::string> small = {"optics.pupil_pixels=32", "detector.pixels=24", "dark_hole.depth_lambda_d=4",
                                            "dark_hole.width_lambda_d=6"};
    std::mt19937_64 engine(7);
    long tried = 0, accepted = 0, rejected = 0, failures = 0;
    const auto start = std::chrono::steady_clock::now();
    const fs::path file = work / "fuzzed.toml";
    for (long n = 0; n < cases; ++n) {
        if (std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count() > max_seconds) break;
        std::vector<std::string> overrides = small;
        if (n % 5 == 4) {  // a random override instead of a mutated file
            const char* keys[] = {"optics.wavelength_nm", "dm.actuators_across", "probes.count", "control.modes", "fpm.radius_lambda_d",
                                  "nosection.key", "dm", "control.gain", "dark_hole.shape", "noise.seed", "apodizer.iterations",
                                  "dm[2].distance_m", "dm[0].pitch", "dm[3].coupling", "optics[2].wavelength_nm", "dm[2.pitch"};
            overrides.push_back(std::string(keys[engine() % std::size(keys)]) + "=" + wrong_values[engine() % std::size(wrong_values)]);
            std::ofstream(file) << joined(lines);
        } else {
            std::ofstream(file, std::ios::binary) << mutate(lines, engine);
        }
        ++tried;
        try {
            const ConfigFile cfg(file, overrides);
            const ExperimentSpec x = spec_from_toml(cfg);
            if (x.fpm_kind == "opaque_disk") {
                const auto model = x.model<LyotCoronagraph>();
                (void)model.normalized_intensity(model.flat_command());
            } else {
                const auto model = x.model<PhaseMaskCoronagraph<AnyPhaseMask>>();
                (void)model.normalized_intensity(model.flat_command());
            }
            ++accepted;
        } catch (const Error&) {
            ++rejected;
        } catch (const std::exception& e) {
            ++failures;
            std::printf("FAIL: case %ld: not a darkhole::Error: %s\n", n, e.what());
            fs::copy_file(file, work / ("failure_" + std::to_string(n) + ".toml"), fs::copy_options::overwrite_existing);
        }
    }
    std::printf("%ld configurations tried in %.1f s: %ld read and built, %ld rejected with darkhole::Error, %ld other failures\n", tried,
                std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count(), accepted, rejected, failures);
    return failures == 0 && rejected > 0 && accepted > 0 ? 0 : 1;
}
