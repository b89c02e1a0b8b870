// Runs the same PW + EFC loop twice: against `file_bench_simulator` in another process through the file exchange,
// and against the in-process simulated instrument with the same truth and noise. The two must reach the same
// contrast (the images cross the exchange as IEEE doubles, so the runs agree to the last bit).
// Usage: two_processes <file_bench_simulator> <work folder> <pupil pixels> <iterations>

#include <spawn.h>
#include <sys/wait.h>

#include <cstdio>
#include <string>
#include <vector>

#include "../bench.hpp"
#include "darkhole/io/file_exchange.hpp"

extern char** environ;
using namespace darkhole;
namespace fs = std::filesystem;

namespace {

template <class I>
std::vector<IterationRecord> run(I& instrument, const OpticalModel<LyotCoronagraph>& model, const Region& dark_hole, int iterations) {
    PairwiseEstimator estimator(model, dark_hole, probes_below_obstruction(model.dm(), 0.20, sphere::probe_height_m));
    Efc<TruncatedSvd> controller(jacobian(model, dark_hole, model.flat_command()), {sphere::modes_half_dark_hole},
                                 {.gain = sphere::loop_gain});
    controller.use_pixels(estimator.usable());
    return run_dark_hole_loop(instrument, estimator, controller, model.flat_command(), LoopOptions<TruncatedSvd>{.iterations = iterations});
}

}  // namespace

int main(int argc, char** argv) {
    if (argc != 5) {
        std::fprintf(stderr, "usage: two_processes <file_bench_simulator> <work folder> <pupil pixels> <iterations>\n");
        return 2;
    }
    try {
        const fs::path work = argv[2];
        file_bench::BenchSettings s;
        s.pupil_pixels = std::stoi(argv[3]);
        const int iterations = std::stoi(argv[4]);
        fs::remove_all(work);
        fs::create_directories(work / "outbox");
        fs::create_directories(work / "inbox");

        const std::string pupil = std::to_string(s.pupil_pixels);
        std::vector<std::string> args = {argv[1], "--outbox", (work / "outbox").string(), "--inbox", (work / "inbox").string(),
                                         "--pupil-pixels", pupil, "--timeout", "300"};
        std::vector<char*> c_args;
        for (auto& a : args) c_args.push_back(a.data());
        c_args.push_back(nullptr);
        pid_t bench_pid = 0;
        if (posix_spawn(&bench_pid, argv[1], nullptr, nullptr, c_args.data(), environ) != 0) {
            std::fprintf(stderr, "two_processes: cannot start %s\n", argv[1]);
            return 1;
        }

        const sphere::Bench b = file_bench::bench(s);
        const auto model = b.aplc_model();
        const Region dark_hole = half_dark_hole(b.detector);
        FileExchangeInstrument remote(work / "outbox", work / "inbox", b.detector, {.timeout_s = 300});
        const auto through_files = run(remote, model, dark_hole, iterations);
        remote.stop_bench();
        int status = 0;
        waitpid(bench_pid, &status, 0);
        if (!WIFEXITED(status) || WEXITSTATUS(status) != 0) {
            std::fprintf(stderr, "two_processes: the bench process failed (status %d)\n", status);
            return 1;
        }

        SimulatedInstrument local(file_bench::truth(b, s), file_bench::noise(s));
        const auto in_process = run(local, model, dark_hole, iterations);
        bool same = through_files.size() == in_process.size();
        for (std::size_t i = 0; same && i < in_process.size(); ++i) {
            std::printf("iteration %zu: %.6e through files, %.6e in process\n", i, through_files[i].mean_normalized_intensity,
                        in_process[i].mean_normalized_intensity);
            same = through_files[i].mean_normalized_intensity == in_process[i].mean_normalized_intensity &&
                   (through_files[i].command.array() == in_process[i].command.array()).all();
        }
        std::error_code ec;
        const bool clean = fs::is_empty(work / "inbox", ec) && fs::exists(work / "outbox" / exchange::stop_name) &&
                           std::distance(fs::directory_iterator(work / "outbox"), fs::directory_iterator()) == 1;
        std::printf("%s; %ld images exchanged; folders %s\n", same ? "same records and commands" : "RECORDS DIFFER", remote.images_taken(),
                    clean ? "left clean" : "NOT CLEAN");
        return same && clean && through_files.back().mean_normalized_intensity < 0.5 * through_files.front().mean_normalized_intensity ? 0 : 1;
    } catch (const std::exception& e) {
        std::fprintf(stderr, "two_processes: %s\n", e.what());
        return 1;
    }
}
