// The benchmark program: Google Benchmark's console output, then the ratios of each rate to the machine's own
// limit measured by the same binary in the same run (the machine is shared and noisy: compare only within a run).

#include <benchmark/benchmark.h>

#include <cstdio>
#include <map>
#include <string>

#include "darkhole/core/parallel.hpp"

namespace {

/// What one benchmark measured: real seconds per iteration and its counters.
struct Measured {
    double seconds = 0;
    std::map<std::string, double> counters;
};

/// The console reporter, keeping every run by "function/args" for the ratios printed at the end.
class RatioReporter : public benchmark::ConsoleReporter {
public:
    void ReportRuns(const std::vector<Run>& runs) override {
        for (const Run& run : runs) {
            if (run.error_occurred || run.run_type != Run::RT_Iteration || run.iterations == 0) continue;
            Measured m;
            m.seconds = run.real_accumulated_time / static_cast<double>(run.iterations);
            for (const auto& [name, counter] : run.counters) m.counters[name] = counter.value;
            const std::string key = run.run_name.function_name + (run.run_name.args.empty() ? "" : "/" + run.run_name.args);
            measured_[key] = m;
        }
        ConsoleReporter::ReportRuns(runs);
    }

    /// The ratios the benchmarks exist for; a line is left out when a filter skipped one of its two runs.
    void print_ratios() const {
        std::printf("\nRatios in this run (rate / the machine's limit measured above)\n");
        const double triad = counter("darkhole::bench::stream_triad/16777216/2", "bytes/s");
        for (const char* k : {"2", "3", "4"})
            for (const char* pixels : {"100000", "1000000"}) {
                const std::string name = std::string("pw_estimate/") + k + "/" + pixels;
                line(name + " / triad (2 threads)", counter(name, "bytes/s"), triad, "%");
            }
        for (const char* n : {"256", "512"}) {
            line(std::string("aplc_propagation/") + n + " / complex_gemm/" + n, counter(std::string("aplc_propagation/") + n, "flop/s"),
                 counter(std::string("complex_gemm/") + n, "flop/s"), "%");
            line(std::string("aplc_propagation_full_kernels/") + n + " / aplc_propagation/" + n,
                 seconds(std::string("aplc_propagation_full_kernels/") + n), seconds(std::string("aplc_propagation/") + n), "x");
        }
        for (const char* threads : {"1", "2"})
            for (const char* run : {"jacobian_fast/", "jacobian_relinearize/"})
                for (const char* reference : {"1", "2"})
                    line(std::string("jacobian_reference/") + reference + " / " + run + threads, seconds(std::string("jacobian_reference/") + reference),
                         seconds(std::string(run) + threads), "x");
        for (const int n : {3, 5, 7})
            line("band_jacobian_fast/" + std::to_string(n) + " / (" + std::to_string(n) + " x jacobian_fast/2)",
                 seconds("band_jacobian_fast/" + std::to_string(n)), n * seconds("jacobian_fast/2"), "x");
        line("jacobian_registered/2 / jacobian_fast/2", seconds("jacobian_registered/2"), seconds("jacobian_fast/2"), "x");
        line("registration_resample_sparse/2 / registration_resample/2", seconds("registration_resample_sparse/2"),
             seconds("registration_resample/2"), "x");
        line("jacobian_fast_rate/2 / complex_gemm/512", counter("jacobian_fast_rate/2", "flop/s"), counter("complex_gemm/512", "flop/s"),
             "%");
        // The bound of an EFC solve: reading [Re G; Im G] once at the triad's bandwidth (both in bytes/s, base 1024).
        for (const char* solve : {"efc_solve/truncated_svd_700", "efc_solve/tikhonov_1e-2"})
            line(std::string(solve) + " time / its bandwidth bound", triad, counter(solve, "control_matrix_bytes/s"), "x");
        line("calibration_full/2 (51 exposures) / calibration_jacobian/2", seconds("calibration_full/2"), seconds("calibration_jacobian/2"), "x");
        line("calibration_full_coarse/2 (searched at 128 px) / calibration_jacobian/2", seconds("calibration_full_coarse/2"),
             seconds("calibration_jacobian/2"), "x");
        line("calibration_full/2 / calibration_full_coarse/2", seconds("calibration_full/2"), seconds("calibration_full_coarse/2"), "x");
        for (const char* pixels : {"128", "512"})
            for (const char* exposures : {"16", "64"})
                line(std::string("calibration_evaluation/") + pixels + "/" + exposures + " / calibration_evaluation/256/" + exposures,
                     seconds(std::string("calibration_evaluation/") + pixels + "/" + exposures), seconds(std::string("calibration_evaluation/256/") + exposures), "x");
        line("calibration_evaluation/256/64 / calibration_evaluation/256/16", seconds("calibration_evaluation/256/64"), seconds("calibration_evaluation/256/16"), "x");
        line("calibration_full/1 / calibration_full/2", seconds("calibration_full/1"), seconds("calibration_full/2"), "x");
        line("calibration_full/2 one evaluation / complex_gemm/512", counter("calibration_full/2", "evaluation flop/s"),
             counter("complex_gemm/512", "flop/s"), "%");
        for (const char* alpha : {"10", "30"})
            line(std::string("adjoint_step/") + alpha + " / efc_tikhonov_step/" + alpha + " (α = " + alpha + "e-3)",
                 seconds(std::string("adjoint_step/") + alpha), seconds(std::string("efc_tikhonov_step/") + alpha), "x");
        const double propagation = seconds("aplc_propagation/256");
        line("loop_iteration / 5 x aplc_propagation/256", seconds("loop_iteration"), propagation > 0 ? 5 * propagation : 0, "x");
    }

private:
    [[nodiscard]] double seconds(const std::string& key) const {
        const auto it = measured_.find(key);
        return it == measured_.end() ? 0 : it->second.seconds;
    }
    [[nodiscard]] double counter(const std::string& key, const std::string& name) const {
        const auto it = measured_.find(key);
        if (it == measured_.end()) return 0;
        const auto c = it->second.counters.find(name);
        return c == it->second.counters.end() ? 0 : c->second;
    }
    static void line(const std::string& what, double numerator, double denominator, const char* unit) {
        if (!(numerator > 0 && denominator > 0)) return;
        const double ratio = numerator / denominator;
        if (unit[0] == '%')
            std::printf("  %-62s %7.1f %%\n", what.c_str(), 100 * ratio);
        else
            std::printf("  %-62s %7.2f x\n", what.c_str(), ratio);
    }

    std::map<std::string, Measured> measured_;
};

}  // namespace

int main(int argc, char** argv) {
    darkhole::keep_freed_memory();  // as the darkhole program does: the benchmarks time what it runs
    benchmark::Initialize(&argc, argv);
    if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
    RatioReporter reporter;
    benchmark::RunSpecifiedBenchmarks(&reporter);
    reporter.print_ratios();
    benchmark::Shutdown();
    return 0;
}
