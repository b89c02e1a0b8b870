// The SPHERE half-dark-hole Jacobian (41×41 DM, 1371 live actuators in the pupil, ≈3.5 px per λ/D): the fast
// patch-and-Babinet method on 1 and 2 threads next to the one-propagation-per-actuator reference, in one run.

#include <benchmark/benchmark.h>

#include "darkhole/darkhole.hpp"

using namespace darkhole;

namespace {

struct SphereCase {
    sphere::Bench bench = sphere::bench();
    OpticalModel<LyotCoronagraph> model = bench.aplc_model();
    Region dark_hole = half_dark_hole(bench.detector);
};
const SphereCase& sphere_case() {
    static const SphereCase c;
    return c;
}

void jacobian_fast(benchmark::State& state) {
    const auto& c = sphere_case();
    set_threads(static_cast<int>(state.range(0)));
    for (auto _ : state) benchmark::DoNotOptimize(jacobian(c.model, c.dark_hole, c.model.flat_command()).matrix.data());
    state.counters["threads"] = static_cast<double>(threads());
    state.counters["actuators"] = static_cast<double>(c.model.dm().active_actuators().size());
    set_threads(2);
}

void jacobian_reference(benchmark::State& state) {
    const auto& c = sphere_case();
    set_threads(1);
    for (auto _ : state)
        benchmark::DoNotOptimize(jacobian_by_propagation(c.model, c.dark_hole, c.model.flat_command()).matrix.data());
    set_threads(2);
}

void efc_decomposition(benchmark::State& state) {
    const auto& c = sphere_case();
    const Jacobian g = jacobian(c.model, c.dark_hole, c.model.flat_command());
    for (auto _ : state) {
        Efc<TruncatedSvd> efc(g, {700});
        benchmark::DoNotOptimize(efc.singular_values().data());
    }
}

}  // namespace

BENCHMARK(jacobian_fast)->Arg(1)->Arg(2)->Unit(benchmark::kSecond)->Iterations(2)->UseRealTime();
BENCHMARK(jacobian_reference)->Unit(benchmark::kSecond)->Iterations(1)->UseRealTime();
BENCHMARK(efc_decomposition)->Unit(benchmark::kSecond)->Iterations(2)->UseRealTime();
