// Kill-and-resume test of `darkhole run`: one run goes through uninterrupted; a second is killed with SIGKILL
// three times (before its first checkpoint, in the middle of an iteration, and while an iteration re-computes
// the Jacobian) and resumed with --resume
// each time. Both must end with the same records, commands, images and estimates, bit for bit.
//
// With --bench KILLS the runs drive a bench behind files, `darkhole simulate-bench` on their own folders (started
// once per run, so it lives through the loop's deaths): the second run is killed KILLS times at random moments (a
// seeded draw of how many commands it may send after starting, then of a delay of up to 30 ms) and resumed each
// time. A noiseless bench answers each command the same, so the records must still be the uninterrupted run's:
// no image is taken for the wrong command, and nothing is applied twice unless the resume says so.
//
// Usage: kill_and_resume DARKHOLE CONFIG WORK_FOLDER [--bench KILLS] [darkhole options...]

#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include "darkhole/io/checkpoint.hpp"

namespace fs = std::filesystem;
using namespace darkhole;

namespace {

int failures = 0;
void check(bool ok, const std::string& what) {
    std::printf("%s: %s\n", ok ? "ok  " : "FAIL", what.c_str());
    if (!ok) ++failures;
}

pid_t spawn(const std::vector<std::string>& args) {
    const pid_t pid = ::fork();
    if (pid == 0) {
        std::vector<char*> argv;
        for (const auto& a : args) argv.push_back(const_cast<char*>(a.c_str()));
        argv.push_back(nullptr);
        ::execv(argv[0], argv.data());
        std::perror("execv");
        ::_exit(127);
    }
    return pid;
}
int wait_for(pid_t pid) {
    int status = 0;
    ::waitpid(pid, &status, 0);
    return status;
}

/// The checkpoint's last iteration, or −1 if there is none (yet).
int checkpoint_iteration(const fs::path& file, double* last_seconds = nullptr) {
    std::error_code ec;
    if (!fs::is_regular_file(file, ec)) return -1;
    const CheckpointFile c = read_checkpoint(file);
    if (last_seconds) *last_seconds = c.state.records.back().seconds;
    return c.state.iteration();
}

/// Starts a run and kills it with SIGKILL: right away (`after_iteration` < 0) or a fraction of an iteration after
/// the checkpoint of `after_iteration` appears. Returns the checkpoint's iteration after the kill.
int run_and_kill(const std::vector<std::string>& args, const fs::path& checkpoint, int after_iteration, double fraction) {
    // a run writes config.toml once it has set up and is about to loop: a resumed run, whose checkpoint is there from
    // the start, is timed from then, not from its spawn (under load its set-up can take longer than the fraction)
    const fs::path config = checkpoint.parent_path() / "config.toml";
    const auto written = [&config] {
        std::error_code ec;
        const auto t = fs::last_write_time(config, ec);
        return ec ? fs::file_time_type::min() : t;
    };
    const auto before = written();
    const pid_t pid = spawn(args);
    double seconds = 0;
    if (after_iteration < 0) {
        std::this_thread::sleep_for(std::chrono::milliseconds(30));
    } else {
        while (written() == before || checkpoint_iteration(checkpoint, &seconds) < after_iteration) {
            int status = 0;
            if (::waitpid(pid, &status, WNOHANG) == pid) {
                check(false, "the run to be killed ended before iteration " + std::to_string(after_iteration));
                return -2;
            }
            std::this_thread::sleep_for(std::chrono::milliseconds(1));
        }
        // timed from when the checkpoint was written, not from when this loop saw it: under load the poll (which
        // parses the FITS file) can notice it late
        std::error_code ec;
        const auto at = fs::last_write_time(checkpoint, ec);
        const auto until = at + std::chrono::duration_cast<fs::file_time_type::duration>(std::chrono::duration<double>(fraction * seconds));
        if (ec) std::this_thread::sleep_for(std::chrono::duration<double>(fraction * seconds));
        else
            while (fs::file_time_type::clock::now() < until) std::this_thread::sleep_for(std::chrono::microseconds(200));
    }
    ::kill(pid, SIGKILL);
    const int status = wait_for(pid);
    check(WIFSIGNALED(status) && WTERMSIG(status) == SIGKILL,
          "run killed by SIGKILL " + (after_iteration < 0 ? std::string("at start") : "after checkpoint " + std::to_string(after_iteration)));
    return checkpoint_iteration(checkpoint);
}

/// The number of the last command the loop sent through `outbox` (its `sequence` file), 0 before the first.
long last_sent(const fs::path& outbox) {
    std::ifstream in(outbox / "sequence");
    long n = 0;
    return in >> n ? n : 0;
}

/// Starts a run on a bench and kills it with SIGKILL once it has sent `commands` more commands than the folders
/// held when it started, and `delay_s` after that. False if the run ended on its own first (it was not killed).
bool run_on_bench_and_kill(const std::vector<std::string>& args, const fs::path& outbox, long commands, double delay_s) {
    const long start = last_sent(outbox);
    const pid_t pid = spawn(args);
    while (last_sent(outbox) < start + commands) {
        int status = 0;
        if (::waitpid(pid, &status, WNOHANG) == pid) return false;
        std::this_thread::sleep_for(std::chrono::microseconds(500));
    }
    std::this_thread::sleep_for(std::chrono::duration<double>(delay_s));
    ::kill(pid, SIGKILL);
    const int status = wait_for(pid);
    if (WIFEXITED(status)) return false;  // it ended within the delay
    check(WIFSIGNALED(status) && WTERMSIG(status) == SIGKILL, "run killed by SIGKILL after command " + std::to_string(start + commands));
    return true;
}

bool same_state(const LoopCheckpoint& a, const LoopCheckpoint& b) {
    if (a.records.size() != b.records.size() || a.command != b.command || a.best_command != b.best_command ||
        a.best_mean != b.best_mean || a.gain != b.gain || a.images_taken != b.images_taken)
        return false;
    for (std::size_t i = 0; i < a.records.size(); ++i) {
        const auto &x = a.records[i], &y = b.records[i];
        if (x.iteration != y.iteration || x.mean_normalized_intensity != y.mean_normalized_intensity || x.valid_pixels != y.valid_pixels ||
            x.bad_pixels != y.bad_pixels || x.clipped_actuators != y.clipped_actuators || x.step_scale != y.step_scale ||
            x.relinearized != y.relinearized || x.reverted != y.reverted || x.command != y.command || !(x.image == y.image).all() ||
            x.estimate.field.size() != y.estimate.field.size())
            return false;
        if (x.estimate.field.size() > 0 &&
            (!(x.estimate.field.array() == y.estimate.field.array()).all() || !(x.estimate.valid == y.estimate.valid).all()))
            return false;
    }
    return true;
}

bool same_planes(const fs::path& a, const fs::path& b) {
    const FitsData x = read_fits(a), y = read_fits(b);
    if (x.planes.size() != y.planes.size()) return false;
    for (std::size_t i = 0; i < x.planes.size(); ++i)
        if (x.planes[i].rows() != y.planes[i].rows() || x.planes[i].cols() != y.planes[i].cols() ||
            !((x.planes[i] == y.planes[i]) || (x.planes[i].isNaN() && y.planes[i].isNaN())).all())
            return false;
    return true;
}

}  // namespace

int main(int argc, char** argv) {
    if (argc < 4) {
        std::fprintf(stderr, "usage: kill_and_resume DARKHOLE CONFIG WORK_FOLDER [--bench KILLS] [darkhole options...]\n");
        return 2;
    }
    const std::string program = argv[1], config = argv[2];
    const fs::path work = argv[3];
    fs::remove_all(work);
    fs::create_directories(work);
    std::vector<std::string> extra(argv + 4, argv + argc);
    int bench_kills = 0;
    if (extra.size() >= 2 && extra[0] == "--bench") {
        bench_kills = std::stoi(extra[1]);
        extra.erase(extra.begin(), extra.begin() + 2);
    }
    // a run's bench folders, under its output folder's name
    const auto box = [&](const fs::path& out, const char* which) { return work / (out.filename().string() + "_bench") / which; };
    const auto folders = [&](const fs::path& out) {
        return std::vector<std::string>{"--set", "instrument.outbox=\"" + box(out, "outbox").string() + "\"", "--set",
                                        "instrument.inbox=\"" + box(out, "inbox").string() + "\""};
    };
    const auto args = [&](const fs::path& out, bool resume) {
        // one Jacobian cache: the uninterrupted run computes the Jacobian, every later start reads it (the same doubles)
        std::vector<std::string> a = {program, "run", config, "--out", out.string(), "--quiet", "--cache-dir", (work / "cache").string()};
        a.insert(a.end(), extra.begin(), extra.end());
        if (bench_kills > 0)
            for (const auto& f : folders(out)) a.push_back(f);
        if (resume) a.push_back("--resume");
        return a;
    };
    const auto start_bench = [&](const fs::path& out) {
        fs::create_directories(box(out, "outbox"));
        fs::create_directories(box(out, "inbox"));
        std::vector<std::string> a = {program, "simulate-bench", config, "--outbox", box(out, "outbox").string(), "--inbox",
                                      box(out, "inbox").string(), "--timeout", "600", "--quiet"};
        a.insert(a.end(), extra.begin(), extra.end());
        return spawn(a);
    };
    try {
        const fs::path whole = work / "whole", killed = work / "killed";
        const pid_t whole_bench = bench_kills > 0 ? start_bench(whole) : 0;
        const int status = wait_for(spawn(args(whole, false)));
        check(WIFEXITED(status) && WEXITSTATUS(status) == 0, "uninterrupted run");
        if (bench_kills > 0) {
            const int bench_status = wait_for(whole_bench);
            check(WIFEXITED(bench_status) && WEXITSTATUS(bench_status) == 0, "the uninterrupted run's bench stopped by its loop");
        }
        const int iterations = checkpoint_iteration(whole / "checkpoint.fits");

        const fs::path checkpoint = killed / "checkpoint.fits";
        if (bench_kills > 0) {
            const long sent_whole = last_sent(box(whole, "outbox"));
            const pid_t bench = start_bench(killed);
            std::mt19937 rng(20261224);
            // at most two iterations' commands per start (2 x count + 1 images each, read off the uninterrupted run)
            const long per_iteration = std::max<long>(2, sent_whole / std::max(1, iterations));
            std::uniform_int_distribution<long> commands(1, 2 * per_iteration);
            std::uniform_real_distribution<double> delay(0.0, 0.03);
            int kills = 0;
            for (int k = 0; k < bench_kills; ++k) {
                const long n = commands(rng);
                if (!run_on_bench_and_kill(args(killed, k > 0), box(killed, "outbox"), n, delay(rng))) break;
                ++kills;
            }
            check(kills == bench_kills, std::to_string(kills) + " of " + std::to_string(bench_kills) + " kills before the run could finish");
            const int resumed = wait_for(spawn(args(killed, true)));
            check(WIFEXITED(resumed) && WEXITSTATUS(resumed) == 0, "resumed run finished");
            const int bench_status = wait_for(bench);
            check(WIFEXITED(bench_status) && WEXITSTATUS(bench_status) == 0, "the killed run's bench lived through it and was stopped by its loop");
            const CheckpointFile a = read_checkpoint(whole / "checkpoint.fits"), b = read_checkpoint(checkpoint);
            check(a.state.iteration() == iterations && b.state.iteration() == iterations, "both runs reached iteration " + std::to_string(iterations));
            // the bench saw more commands (each resume sends the checkpoint's command again), the records are the same
            LoopCheckpoint same_count = b.state;
            same_count.images_taken = a.state.images_taken;
            check(same_state(a.state, same_count), "same records, commands, images, estimates and gain");
            for (const char* f : {"images.fits", "dm_surfaces.fits", "contrast_curves.fits", "final_image.fits", "placement.json"})
                if (std::string(f).ends_with(".json")) {
                    std::ifstream x(whole / f), y(killed / f);
                    const std::string tx((std::istreambuf_iterator<char>(x)), {}), ty((std::istreambuf_iterator<char>(y)), {});
                    check(!tx.empty() && tx == ty, std::string("same ") + f);
                } else {
                    check(same_planes(whole / f, killed / f), std::string("same ") + f);
                }
            std::printf("%d kills; commands sent: %ld uninterrupted, %ld killed and resumed; final mean normalised intensity %.6e and %.6e\n", kills,
                        sent_whole, last_sent(box(killed, "outbox")), a.state.records.back().mean_normalized_intensity,
                        b.state.records.back().mean_normalized_intensity);
            return failures == 0 ? 0 : 1;
        }
        int at = run_and_kill(args(killed, false), checkpoint, -1, 0);
        check(at < iterations, "first kill before the run ended (checkpoint " + std::to_string(at) + ")");
        at = run_and_kill(args(killed, true), checkpoint, 2, 0.5);
        check(at == 2, "second kill in the middle of iteration 3 (checkpoint still " + std::to_string(at) + ")");
        check(!fs::exists(killed / "summary.json"), "no summary.json from a killed run");
        at = run_and_kill(args(killed, true), checkpoint, 3, 0.3);
        check(at == 3, "third kill in the middle of iteration 4, a re-linearising one (checkpoint still " + std::to_string(at) + ")");
        const int resumed = wait_for(spawn(args(killed, true)));
        check(WIFEXITED(resumed) && WEXITSTATUS(resumed) == 0, "resumed run finished");

        const CheckpointFile a = read_checkpoint(whole / "checkpoint.fits"), b = read_checkpoint(checkpoint);
        check(a.state.iteration() == iterations && b.state.iteration() == iterations, "both runs reached iteration " + std::to_string(iterations));
        check(same_state(a.state, b.state), "same records, commands, images, estimates, gain and image count");
        for (const char* f : {"images.fits", "dm_surfaces.fits", "estimated_fields.fits", "contrast_curves.fits", "final_image.fits"})
            check(same_planes(whole / f, killed / f), std::string("same ") + f);
        bool temporaries = false;
        for (const auto& e : fs::directory_iterator(killed)) temporaries |= e.path().filename().string().find(".tmp-") != std::string::npos;
        check(!temporaries, "no temporary files left in the resumed run's folder");
        std::printf("final mean normalised intensity (measured): %.6e uninterrupted, %.6e killed 3 times and resumed\n",
                    a.state.records.back().mean_normalized_intensity, b.state.records.back().mean_normalized_intensity);
    } catch (const std::exception& e) {
        check(false, e.what());
    }
    return failures == 0 ? 0 : 1;
}
