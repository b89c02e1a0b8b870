// Plays a SPHERE bench for the file-exchange instrument: watches the outbox for DM commands, images them with
// the true aberrations and noise, and writes each image into the inbox. Run it beside a loop that uses
// `FileExchangeInstrument` on the same two folders; it stops on the loop's `stop` file or when no command
// comes for --timeout seconds. --offset-x, --offset-y and --rotation place its detector where the loop's model
// does not expect it (the exact transform, `PlacedDetector`), for the loop to find by centring.

#include <CLI/CLI.hpp>

#include <cstdio>

#include "bench.hpp"
#include "darkhole/io/file_exchange.hpp"

using namespace darkhole;

int main(int argc, char** argv) {
    std::filesystem::path outbox, inbox;
    file_bench::BenchSettings s;
    double timeout = 120.0;
    CLI::App app{"A simulated SPHERE bench behind a file exchange (commands in --outbox, images out to --inbox)"};
    app.add_option("--outbox", outbox, "folder the loop writes commands into")->required();
    app.add_option("--inbox", inbox, "folder this bench writes images into")->required();
    app.add_option("--pupil-pixels", s.pupil_pixels, "pupil sampling")->check(CLI::Range(32, 2048))->capture_default_str();
    app.add_option("--seed", s.seed, "seed of the true aberrations and of the noise")->capture_default_str();
    app.add_option("--photons", s.photons_per_second, "photons per second in the off-axis PSF's peak pixel (0: no noise)")
        ->check(CLI::NonNegativeNumber)->capture_default_str();
    app.add_option("--read-noise", s.read_noise_e, "read noise, electrons rms")->check(CLI::NonNegativeNumber)->capture_default_str();
    app.add_option("--timeout", timeout, "seconds to wait for each command")->check(CLI::PositiveNumber)->capture_default_str();
    app.add_option("--offset-x", s.offset_x_px, "the star's offset on the detector along columns, pixels (unknown to the loop)")
        ->check(CLI::Range(-20.0, 20.0))->capture_default_str();
    app.add_option("--offset-y", s.offset_y_px, "the star's offset along rows, pixels")->check(CLI::Range(-20.0, 20.0))->capture_default_str();
    app.add_option("--rotation", s.rotation_deg, "the detector's rotation against the DM, degrees counter-clockwise")
        ->check(CLI::Range(-10.0, 10.0))->capture_default_str();
    app.add_flag("--remove-tip-tilt", s.remove_tip_tilt, "take tip and tilt out of the true phase (the star held on the mask)");
    CLI11_PARSE(app, argc, argv);
    try {
        long images = 0;
        file_bench::with_instrument(s, [&](auto& instrument) {
            const Eigen::Index actuators = instrument.truth().dm().actuator_count();
            images = serve_commands(outbox, inbox, timeout, 0, [&](const SequencedCommand& command) {
                         detail::require_count<Eigen::Index>(command.values.size(), actuators, "command " + std::to_string(command.number),
                                                             "heights (one per actuator)");
                         return instrument.image(command.values);
                     }).images;
        });
        std::printf("file_bench_simulator: %ld images, stopped by the loop\n", images);
    } catch (const Error& e) {
        std::fprintf(stderr, "file_bench_simulator: %s\n", e.what());
        return 1;
    }
    return 0;
}
