// The model calibration at SPHERE size: one evaluation of its cost and gradient, and a whole calibration, on the
// images of 10 iterations of the paper's loop (the flat image, then 4 probe images and the corrected image per
// iteration: 51 exposures), next to one Jacobian of the same model in the same run.

#include <benchmark/benchmark.h>

#include "darkhole/darkhole.hpp"

using namespace darkhole;

namespace {

struct CalibrationCase {
    sphere::Bench bench = sphere::bench();
    OpticalModel<LyotCoronagraph> model = bench.aplc_model();
    Region dark_hole = half_dark_hole(bench.detector);
    std::vector<Exposure> exposures;
    CalibrationCase() {
        SimulatedInstrument instrument(model.with_aberrations(sphere::paper_aberrations(bench)));
        PairwiseEstimator estimator(model, dark_hole, probes_below_obstruction(model.dm(), 0.20, sphere::probe_height_m));
        Efc<TruncatedSvd> controller(jacobian(model, dark_hole, model.flat_command()), {sphere::modes_half_dark_hole});
        controller.use_pixels(estimator.usable());
        Vector command = model.flat_command();
        exposures.push_back({command, instrument.image(command)});
        for (int it = 0; it < 10; ++it) {
            const FieldEstimate e = estimator.estimate(instrument, command);
            for (std::size_t i = 0; i < e.images.size(); ++i) exposures.push_back({e.commands[i], e.images[i]});
            command = controller.correct(e, command).command;
            exposures.push_back({command, instrument.image(command)});
        }
    }
    [[nodiscard]] ModelCalibration<LyotCoronagraph> calibration(int iterations) const {
        return {model, CalibrationBasis::finer_than(model.dm(), model.entrance_amplitude()), {.max_iterations = iterations}};
    }
};
const CalibrationCase& calibration_case() {
    static const CalibrationCase c;
    return c;
}

// Complex multiply-adds per evaluation: a propagation and its adjoint per exposure (Babinet term through the
// low-rank kernels, detector MFT).
double evaluation_flops(const CalibrationCase& c) {
    const double n = c.model.pupil_grid().size(), m = c.bench.fpm.area_grid().rows(), k = c.bench.detector.rows();
    const double r = static_cast<double>(c.model.coronagraph().fpm_kernel_y().v.cols());
    const double propagation = 2 * n * n * r + 2 * n * r * r + 2 * m * r * r + 2 * m * m * r + k * n * n + k * k * n;
    return 8.0 * 2.0 * propagation * static_cast<double>(c.exposures.size());
}

// `cost()`: the exposures prepared (their DM phasors and weights), then one cost and gradient.
void calibration_cost(benchmark::State& state) {
    const auto& c = calibration_case();
    set_threads(static_cast<int>(state.range(0)));
    const auto calibration = c.calibration(1);
    Vector gradient;
    for (auto _ : state) benchmark::DoNotOptimize(calibration.cost(c.exposures, calibration.coefficients(), &gradient));
    state.counters["exposures"] = static_cast<double>(c.exposures.size());
    set_threads(2);
}

// A whole calibration from the ideal model, 100 L-BFGS iterations at most (the default); the time of one
// evaluation of the cost and gradient is the search's time over its evaluations (the preparation left out).
void calibration_full(benchmark::State& state) {
    const auto& c = calibration_case();
    set_threads(static_cast<int>(state.range(0)));
    CalibrationReport report;
    double evaluation_seconds = 0;
    for (auto _ : state) {
        auto calibration = c.calibration(100);
        report = calibration.calibrate(c.exposures);
        benchmark::DoNotOptimize(report.final_cost);
        evaluation_seconds += (report.seconds - report.seconds_preparation) / report.evaluations;
    }
    state.counters["evaluations"] = report.evaluations;
    state.counters["iterations"] = report.iterations;
    state.counters["exposures"] = static_cast<double>(c.exposures.size());
    state.counters["ms/evaluation"] = benchmark::Counter(1e3 * evaluation_seconds, benchmark::Counter::kAvgIterations);
    state.counters["evaluation flop/s"] = benchmark::Counter(evaluation_flops(c) / (evaluation_seconds / static_cast<double>(state.iterations())));
    set_threads(2);
}

// The Jacobian of the same model and dark hole, from scratch, for the ratio.
void calibration_jacobian(benchmark::State& state) {
    const auto& c = calibration_case();
    set_threads(static_cast<int>(state.range(0)));
    for (auto _ : state) benchmark::DoNotOptimize(jacobian(c.model, c.dark_hole, c.model.flat_command()).matrix.data());
    set_threads(2);
}

}  // namespace

BENCHMARK(calibration_cost)->Arg(1)->Arg(2)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(calibration_full)->Arg(1)->Arg(2)->Unit(benchmark::kSecond)->Iterations(1)->UseRealTime();
BENCHMARK(calibration_jacobian)->Arg(2)->Unit(benchmark::kSecond)->Iterations(3)->UseRealTime();
