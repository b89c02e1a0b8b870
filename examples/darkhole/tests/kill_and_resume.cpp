// Kill-and-resume test of `darkhole run`: one run goes through uninterrupted; a second is killed with SIGKILL
// three times (before its first checkpoint, in the middle of an iteration, and while an iteration re-computes
// the Jacobian) and resumed with --resume
// each time. Both must end with the same records, commands, images and estimates, bit for bit.
//
// Usage: kill_and_resume DARKHOLE CONFIG WORK_FOLDER [darkhole options...]

#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <filesystem>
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
        std::fprintf(stderr, "usage: kill_and_resume DARKHOLE CONFIG WORK_FOLDER [darkhole options...]\n");
        return 2;
    }
    const std::string program = argv[1], config = argv[2];
    const fs::path work = argv[3];
    fs::remove_all(work);
    fs::create_directories(work);
    std::vector<std::string> extra(argv + 4, argv + argc);
    const auto args = [&](const fs::path& out, bool resume) {
        // one Jacobian cache: the uninterrupted run computes the Jacobian, every later start reads it (the same doubles)
        std::vector<std::string> a = {program, "run", config, "--out", out.string(), "--quiet", "--cache-dir", (work / "cache").string()};
        a.insert(a.end(), extra.begin(), extra.end());
        if (resume) a.push_back("--resume");
        return a;
    };
    try {
        const fs::path whole = work / "whole", killed = work / "killed";
        const int status = wait_for(spawn(args(whole, false)));
        check(WIFEXITED(status) && WEXITSTATUS(status) == 0, "uninterrupted run");
        const int iterations = checkpoint_iteration(whole / "checkpoint.fits");

        const fs::path checkpoint = killed / "checkpoint.fits";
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
