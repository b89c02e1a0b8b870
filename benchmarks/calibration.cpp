// The model calibration at SPHERE size: one evaluation of its cost and gradient, and a whole calibration, on the
// images of 10 iterations of the paper's loop (the flat image, then 4 probe images and the corrected image per
// iteration: 51 exposures), next to one Jacobian of the same model in the same run.

#include <benchmark/benchmark.h>

#include <random>

#include "darkhole/darkhole.hpp"

using namespace darkhole;

namespace {

struct CalibrationCase {
    sphere::Bench bench = sphere::bench();
    OpticalModel<LyotCoronagraph> model = bench.aplc_model();
    Region dark_hole = half_dark_hole(bench.detector);
    std::vector<Exposure> exposures;
    explicit CalibrationCase(int iterations = 10) {
        SimulatedInstrument instrument(model.with_aberrations(sphere::paper_aberrations(bench)));
        PairwiseEstimator estimator(model, dark_hole, probes_below_obstruction(model.dm(), 0.20, sphere::probe_height_m));
        Efc<TruncatedSvd> controller(jacobian(model, dark_hole, model.flat_command()), {sphere::modes_half_dark_hole});
        controller.use_pixels(estimator.usable());
        Vector command = model.flat_command();
        exposures.push_back({command, instrument.image(command)});
        for (int it = 0; it < iterations; ++it) {
            const FieldEstimate e = estimator.estimate(instrument, command);
            for (std::size_t i = 0; i < e.images.size(); ++i) exposures.push_back({e.commands[i], e.images[i]});
            command = controller.correct(e, command).command;
            exposures.push_back({command, instrument.image(command)});
        }
    }
    [[nodiscard]] ModelCalibration<LyotCoronagraph> calibration(int iterations) const {
        return {model, CalibrationBasis::finer_than(model.dm(), model.entrance_amplitude()), {.max_iterations = iterations}};
    }
    /// The model at half the pupil sampling, for a coarse search.
    [[nodiscard]] OpticalModel<LyotCoronagraph> coarse_model() const {
        return sphere::bench({.pupil_pixels = bench.pupil_grid.pixels_across() / 2}).aplc_model();
    }
    /// A calibration searched first on `coarse` for at most 100 iterations, then refined for at most 10
    /// (`ModelCalibration::search_first_on`), the coarse search in double or single precision.
    [[nodiscard]] ModelCalibration<LyotCoronagraph> calibration_searched_first(const OpticalModel<LyotCoronagraph>& coarse, bool single_precision) const {
        auto out = calibration(100);
        out.search_first_on({coarse, out.basis().on_grid(coarse.pupil_grid()), {.max_iterations = 100, .single_precision = single_precision}});
        return out;
    }
};
const CalibrationCase& calibration_case() {
    static const CalibrationCase c;
    return c;
}

// 13 iterations of the same loop (66 exposures), for the calibrations a loop makes as it goes.
const CalibrationCase& long_calibration_case() {
    static const CalibrationCase c(13);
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

// The calibrated maps' errors against the truth, 3-15 cycles per pupil through the Lyot stop, as fractions of its rms.
void map_errors(benchmark::State& state, const CalibrationCase& c, const CalibrationReport& report) {
    const Aberrations truth = sphere::paper_aberrations(c.bench);
    state.counters["phase error"] = compare_in_band(report.aberrations.phase, truth.phase, c.bench.pupil_grid, c.bench.lyot_stop, 3.0, 15.0).relative_error;
    state.counters["log-amplitude error"] =
        compare_in_band(report.aberrations.log_amplitude, truth.log_amplitude, c.bench.pupil_grid, c.bench.lyot_stop, 3.0, 15.0).relative_error;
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
    map_errors(state, c, report);
    state.counters["evaluation flop/s"] = benchmark::Counter(evaluation_flops(c) / (evaluation_seconds / static_cast<double>(state.iterations())));
    set_threads(2);
}

// The same calibration searched first on the model at 128 pupil pixels, then refined for at most 10 iterations at
// 256 (`ModelCalibration::search_first_on`), the coarse search in double (range(1) = 0) or single precision (1).
void calibration_full_coarse(benchmark::State& state) {
    const auto& c = calibration_case();
    set_threads(static_cast<int>(state.range(0)));
    const OpticalModel<LyotCoronagraph> coarse = c.coarse_model();
    CalibrationReport report;
    for (auto _ : state) {
        auto calibration = c.calibration_searched_first(coarse, state.range(1) == 1);
        report = calibration.calibrate(c.exposures);
        benchmark::DoNotOptimize(report.final_cost);
    }
    state.counters["coarse evaluations"] = report.coarse_evaluations;
    state.counters["evaluations"] = report.evaluations;
    state.counters["exposures"] = static_cast<double>(c.exposures.size());
    map_errors(state, c, report);
    set_threads(2);
}

// The calibrations the program's loop makes, one calibration going on from the last one's maps: after iterations 1,
// 4, …, 13 of the case (the main job's `after = 1`, `every = 3`) on the latest 64 images at most (6, 21, …, 64),
// each searched first at 128 pupil pixels in single precision and refined at 256 (the main job's settings). The
// time reported is the last one's, on 64 exposures; every calibration's seconds are counters, the maps' errors are
// the last ones'.
void calibration_in_loop(benchmark::State& state) {
    const auto& c = long_calibration_case();
    const OpticalModel<LyotCoronagraph> coarse = c.coarse_model();
    CalibrationReport report;
    for (auto _ : state) {
        auto calibration = c.calibration_searched_first(coarse, true);
        double largest = 0;
        for (int after = 1; 1 + 5 * after <= static_cast<int>(c.exposures.size()); after += 3) {
            const auto end = c.exposures.begin() + 1 + 5 * after;
            const std::vector<Exposure> kept(end - std::min<std::ptrdiff_t>(64, end - c.exposures.begin()), end);
            report = calibration.calibrate(kept);
            largest = std::max(largest, report.seconds);
            state.counters["s after " + std::to_string(after)] = report.seconds;
        }
        state.SetIterationTime(report.seconds);
        state.counters["largest s"] = largest;
        benchmark::DoNotOptimize(report.final_cost);
    }
    state.counters["exposures"] = static_cast<double>(report.exposures);
    state.counters["evaluations"] = report.evaluations + report.coarse_evaluations;
    map_errors(state, c, report);
}

// One evaluation of the cost and gradient against the pupil sampling and the number of exposures: the SPHERE bench at
// range(0) pupil pixels, range(1) exposures (the flat image, then ± each probe on a DM state that changes by a
// smooth 5 nm rms command every 5 exposures, as the loop's are), the probe images as patches (range(2) = 1) or
// wholly propagated (0), or wholly propagated and imaged in single precision (2), the time of a 3-iteration search
// over its evaluations, the preparation left out. A whole calibration is about 105 of them (100 L-BFGS iterations).
void calibration_evaluation(benchmark::State& state) {
    const int pixels = static_cast<int>(state.range(0));
    const auto exposure_count = static_cast<std::size_t>(state.range(1));
    const sphere::Bench bench = sphere::bench({.pupil_pixels = pixels});
    const OpticalModel<LyotCoronagraph> model = bench.aplc_model();
    const OpticalModel<LyotCoronagraph> truth = model.with_aberrations(sphere::paper_aberrations(bench));
    const auto probes = probes_below_obstruction(model.dm(), 0.20, sphere::probe_height_m);
    std::mt19937 engine(3);
    std::normal_distribution<double> normal(0.0, 5e-9);
    std::vector<Exposure> exposures;
    Vector state_command = model.flat_command();
    while (exposures.size() < exposure_count) {
        exposures.push_back({state_command, truth.normalized_intensity(state_command)});
        for (const auto& p : probes)
            for (const double sign : {1.0, -1.0}) {
                if (exposures.size() == exposure_count) break;
                const Vector command = state_command + sign * p;
                exposures.push_back({command, truth.normalized_intensity(command)});
            }
        for (const int k : model.active_actuators()) state_command(k) += normal(engine);
    }
    double per_evaluation = 0;
    for (auto _ : state) {
        const auto patches = state.range(2) == 1 ? CalibrationOptions::Patches::always : CalibrationOptions::Patches::never;
        ModelCalibration<LyotCoronagraph> calibration(model, CalibrationBasis::finer_than(model.dm(), model.entrance_amplitude()),
                                                      {.max_iterations = 3, .patch_propagation = patches, .single_precision = state.range(2) == 2});
        const CalibrationReport report = calibration.calibrate(exposures);
        per_evaluation = (report.seconds - report.seconds_preparation) / report.evaluations;
        state.SetIterationTime(per_evaluation);
    }
    state.counters["ms/evaluation"] = 1e3 * per_evaluation;
    state.counters["ms/evaluation/exposure"] = 1e3 * per_evaluation / static_cast<double>(exposure_count);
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
BENCHMARK(calibration_full_coarse)->Args({2, 0})->Args({2, 1})->Unit(benchmark::kSecond)->Iterations(1)->UseRealTime();
BENCHMARK(calibration_in_loop)->Unit(benchmark::kSecond)->Iterations(1)->UseManualTime();
BENCHMARK(calibration_evaluation)
    ->ArgsProduct({{128, 256, 512}, {16, 32, 64}, {0, 1, 2}})
    ->Unit(benchmark::kMillisecond)
    ->Iterations(1)
    ->UseManualTime();
BENCHMARK(calibration_jacobian)->Arg(2)->Unit(benchmark::kSecond)->Iterations(3)->UseRealTime();
