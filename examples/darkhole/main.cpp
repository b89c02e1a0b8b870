// `darkhole`: runs a PW + EFC dark-hole experiment described by a TOML file, computes and caches its Jacobian, maps
// the invertibility of its probes, centres a bench's detector, or plays a bench behind files. The program only turns
// its command line and the file into an `ExperimentSpec`; the experiment room of the library does the rest.

#include <CLI/CLI.hpp>
#include <unistd.h>

#include <cstdio>
#include <cstdlib>

#include "darkhole/experiment/experiment.hpp"

namespace fs = std::filesystem;
using namespace darkhole;

namespace {

/// What the command line sets besides the configuration.
struct Options {
    fs::path config;
    std::optional<fs::path> out;
    std::vector<std::string> overrides;
    std::optional<fs::path> cache_dir;
    bool no_cache = false;
    bool quiet = false;
    std::optional<fs::path> log_json;
    int threads = 0;
    bool resume = false;
    bool no_checkpoint = false;
    /// simulate-bench: the folders it reads commands from and writes images to, and how long it waits for a command.
    fs::path outbox, inbox;
    double bench_timeout_s = 600.0;
    std::optional<fs::path> frames;
    /// simulate-bench: the misbehaviour to play, and at which image.
    std::string fault = "none";
    long fault_at = 1;
};

fs::path cache_folder(const Options& o) {
    if (o.cache_dir) return *o.cache_dir;
    if (const char* xdg = std::getenv("XDG_CACHE_HOME"); xdg && *xdg) return fs::path(xdg) / "darkhole";
    if (const char* home = std::getenv("HOME"); home && *home) return fs::path(home) / ".cache" / "darkhole";
    return fs::temp_directory_path() / "darkhole-cache";
}

/// The run's options: progress lines on stdout (unless quiet) and a bar on stderr, redrawn in place on a terminal
/// and every quarter otherwise.
RunOptions run_options(const Options& o) {
    RunOptions r;
    r.out = o.out ? *o.out : fs::path("out") / o.config.stem();
    r.resume = o.resume;
    r.checkpoint = !o.no_checkpoint;
    if (!o.no_cache) r.cache_dir = cache_folder(o);
    r.log_json = o.log_json;
    r.outbox = o.outbox;
    r.inbox = o.inbox;
    r.bench_timeout_s = o.bench_timeout_s;
    r.frames = o.frames;
    r.fault = *enum_named<BenchFault>(bench_fault_names, o.fault);  // CLI11 checked the name
    r.fault_at = o.fault_at;
    if (o.quiet) return r;
    r.report = [](const std::string& line) {
        std::printf("%s\n", line.c_str());
        std::fflush(stdout);
    };
    r.progress = [tty = ::isatty(STDERR_FILENO) != 0, last_quarter = -1](const char* what, Eigen::Index done, Eigen::Index total,
                                                                        double elapsed) mutable {
        if (total <= 0) return;
        const double fraction = static_cast<double>(done) / static_cast<double>(total);
        const int quarter = static_cast<int>(4 * fraction);
        if (!tty && quarter == last_quarter && done < total) return;
        last_quarter = quarter;
        const double left = fraction > 0 ? elapsed * (1 - fraction) / fraction : 0.0;
        constexpr int width = 30;
        const int filled = static_cast<int>(width * fraction);
        std::fprintf(stderr, "%s%s [%.*s%.*s] %3d %%  %ld/%ld  %.1f s left%s", tty ? "\r" : "", what, filled,
                     "##############################", width - filled, "..............................",
                     static_cast<int>(100 * fraction), static_cast<long>(done), static_cast<long>(total), left,
                     tty && done < total ? "" : "\n");
        std::fflush(stderr);
    };
    return r;
}

void add_common(CLI::App& command, Options& o) {
    command.add_option("config", o.config, "TOML configuration file (see examples/configs/)")->required();
    command.add_option("--out", o.out, "output folder (default: out/<configuration name>)");
    command.add_option("--set", o.overrides, "override a configuration key, e.g. --set control.iterations=2, or a [[dm]] table by number, --set dm[2].distance_m=0.6 (TOML value; one past the last adds a DM); repeatable")
        ->expected(1)
        ->multi_option_policy(CLI::MultiOptionPolicy::TakeAll);
    command.add_option("--cache-dir", o.cache_dir, "Jacobian cache folder (default: $XDG_CACHE_HOME/darkhole or ~/.cache/darkhole)");
    command.add_flag("--no-cache", o.no_cache, "neither read nor write the Jacobian cache");
    command.add_flag("--quiet", o.quiet, "print nothing but errors");
    command.add_option("--threads", o.threads, "threads for the Jacobian and products (default: all cores)")->check(CLI::Range(1, 1024));
}

}  // namespace

int main(int argc, char** argv) {
    CLI::App app{"darkhole: pair-wise probing + EFC dark holes for coronagraphs (Potier et al. 2020), driven by a TOML file"};
    app.require_subcommand(1);
    app.footer("Every configuration key, with its type, default, accepted values and meaning: darkhole config --describe "
               "(docs/configuration.md); examples/configs/ holds commented configurations.");
    Options o;
    CLI::App* run_app = app.add_subcommand("run", "run the dark-hole experiment the configuration describes and write its results");
    add_common(*run_app, o);
    run_app->add_option("--log-json", o.log_json, "also write one JSON object per iteration to this file");
    run_app->add_flag("--resume", o.resume,
                      "continue from the output folder's checkpoint.fits (same configuration); without one, start afresh");
    run_app->add_flag("--no-checkpoint", o.no_checkpoint, "do not write checkpoint.fits after every iteration");
    CLI::App* jac_app = app.add_subcommand("jacobian", "compute (or take from the cache) the model's Jacobian and write jacobian.fits");
    add_common(*jac_app, o);
    CLI::App* probes_app = app.add_subcommand("probes", "write the PW invertibility map and the probe surfaces of the configuration");
    add_common(*probes_app, o);
    CLI::App* centre_app = app.add_subcommand("centre", "find the star on the detector with [centring]'s satellite spots and write "
                                                        "placement.json (for [centring] placement_file)");
    add_common(*centre_app, o);
    CLI::App* bench_app = app.add_subcommand("simulate-bench", "play the bench of a session behind files ([instrument] kind = \"files\"): "
                                                               "answer each command with an image, with [simulated_bench]'s truth");
    bench_app->add_option("config", o.config, "TOML configuration file of the bench session")->required();
    bench_app->add_option("--set", o.overrides, "override a configuration key (TOML value); repeatable")
        ->expected(1)
        ->multi_option_policy(CLI::MultiOptionPolicy::TakeAll);
    bench_app->add_option("--outbox", o.outbox, "the folder the loop writes its commands into");
    bench_app->add_option("--inbox", o.inbox, "the folder this bench writes its images into");
    bench_app->add_option("--frames", o.frames, "first write the calibration frames of a bench in counts ([simulated_bench] counts = true) "
                                                "into this folder: background.fits, flat.fits, bad_pixels.fits, off_axis_psf.fits");
    bench_app->add_option("--timeout", o.bench_timeout_s, "seconds to wait for each command")->check(CLI::Range(0.001, 1e6))->capture_default_str();
    bench_app->add_option("--fault", o.fault, "misbehave once, to see what the loop does: wrong_size (an image a row short), nan_pixels "
                                              "(20 NaN pixels in the dark hole), saturated (20 pixels at saturation there), stale (the "
                                              "last image again), old_sequence (numbered as the command before) or late (after the "
                                              "loop's timeout)")
        ->check(CLI::IsMember(std::vector<std::string>(bench_fault_names.begin(), bench_fault_names.end())))
        ->capture_default_str();
    bench_app->add_option("--fault-at", o.fault_at, "the image the fault is played at, counted from 1")->check(CLI::Range(1L, 1000000000L))->capture_default_str();
    bench_app->add_flag("--quiet", o.quiet, "print nothing but errors");
    CLI::App* config_app = app.add_subcommand("config", "describe the configuration's keys");
    bool describe = false;
    config_app->add_flag("--describe", describe, "print every key, section by section, with its type, default, accepted values and "
                                                 "meaning, as Markdown (docs/configuration.md)")
        ->required();
    CLI11_PARSE(app, argc, argv);
    try {
        if (config_app->parsed()) {
            std::fputs(describe_configuration().c_str(), stdout);
            return 0;
        }
        keep_freed_memory();
        if (o.threads > 0) set_threads(o.threads);
        // every check of the configuration before anything is written
        const ExperimentSpec spec = spec_from_toml(ConfigFile(o.config, o.overrides));
        const RunOptions run = run_options(o);
        if (run_app->parsed()) run_experiment(spec, run);
        else if (jac_app->parsed()) write_experiment_jacobian(spec, run);
        else if (centre_app->parsed()) centre_experiment(spec, run);
        else if (bench_app->parsed()) simulate_bench(spec, run);
        else write_experiment_probes(spec, run);
        return 0;
    } catch (const darkhole::Error& e) {
        std::fprintf(stderr, "%s\n", e.what());
        return 1;
    } catch (const std::exception& e) {
        std::fprintf(stderr, "darkhole: unexpected failure: %s\n", e.what());
        return 2;
    }
}

