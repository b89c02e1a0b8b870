// `run_dark_hole_loop` for one iteration of the paper's loop at SPHERE size (256 pupil pixels, two 400 nm probes,
// 700 modes): the starting image, 4 probe images, the estimate, the EFC step and the corrected image. The Python
// bindings make the same call (benchmarks/python_loop.py times both side by side).

#include <benchmark/benchmark.h>

#include "darkhole/darkhole.hpp"

using namespace darkhole;

namespace {

void loop_call(benchmark::State& state) {
    const sphere::Bench bench = sphere::bench();
    const OpticalModel<LyotCoronagraph> model = bench.aplc_model();
    const Region dark_hole = half_dark_hole(bench.detector);
    SimulatedInstrument instrument(model.with_aberrations(sphere::paper_aberrations(bench)));
    PairwiseEstimator estimator(model, dark_hole, probes_below_obstruction(model.dm(), 0.20, sphere::probe_height_m));
    Efc<TruncatedSvd> controller(jacobian(model, dark_hole, model.flat_command()), {sphere::modes_half_dark_hole});
    controller.use_pixels(estimator.usable());
    for (auto _ : state) {
        auto records = run_dark_hole_loop(instrument, estimator, controller, model.flat_command(), LoopOptions<TruncatedSvd>{.iterations = 1});
        benchmark::DoNotOptimize(records);
    }
}

}  // namespace

BENCHMARK(loop_call)->Unit(benchmark::kMillisecond)->Iterations(10)->UseRealTime();
