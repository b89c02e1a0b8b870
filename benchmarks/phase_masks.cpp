// The vortex and four-quadrant coronagraphs next to the Lyot coronagraph on the same SPHERE grids (256-pixel pupil,
// 128-pixel detector, the internal source's clear pupil, the SPHERE Lyot stop and DM, no apodizer): one propagation
// each, and the Jacobian, the Lyot one by its plan and by the general path the phase masks take.

#include <benchmark/benchmark.h>

#include "darkhole/darkhole.hpp"

using namespace darkhole;

namespace {

struct Grids {
    sphere::Bench bench = sphere::bench();
    Region dark_hole = half_dark_hole(bench.detector);
    [[nodiscard]] DeformableMirror dm() const { return {bench.pupil_grid, bench.dm}; }
    [[nodiscard]] OpticalModel<LyotCoronagraph> lyot() const {
        return {LyotCoronagraph(bench.pupil_grid, bench.detector, bench.fpm, bench.lyot_stop), bench.pupil, dm(), sphere::wavelength_m};
    }
    [[nodiscard]] OpticalModel<VortexCoronagraph> vortex(int charge) const {
        return {VortexCoronagraph(bench.pupil_grid, bench.detector, VortexMask(charge), bench.lyot_stop), bench.pupil, dm(), sphere::wavelength_m};
    }
    [[nodiscard]] OpticalModel<FourQuadrantCoronagraph> four_quadrant() const {
        return {FourQuadrantCoronagraph(bench.pupil_grid, bench.detector, FourQuadrantMask{}, bench.lyot_stop), bench.pupil, dm(),
                sphere::wavelength_m};
    }
};
const Grids& grids() {
    static const Grids g;
    return g;
}

template <class C>
void propagate(benchmark::State& state, const OpticalModel<C>& model) {
    const Field entrance = model.entrance_field(model.flat_command());
    for (auto _ : state) benchmark::DoNotOptimize(model.coronagraph().detector_field(entrance));
}
void lyot_propagation(benchmark::State& state) { propagate(state, grids().lyot()); }
void vortex_propagation(benchmark::State& state) {
    const auto model = grids().vortex(static_cast<int>(state.range(0)));
    propagate(state, model);
    state.counters["fft_size"] = model.coronagraph().focal_mask().fft_size();
    state.counters["levels"] = static_cast<double>(model.coronagraph().focal_mask().level_grids().size());
}
void four_quadrant_propagation(benchmark::State& state) { propagate(state, grids().four_quadrant()); }

template <class C, class Make>
void jacobian_of(benchmark::State& state, const OpticalModel<C>& model, Make make) {
    set_threads(static_cast<int>(state.range(0)));
    for (auto _ : state) benchmark::DoNotOptimize(make(model).matrix.data());
    state.counters["actuators"] = static_cast<double>(model.dm().active_actuators().size());
    state.counters["threads"] = static_cast<double>(threads());
    set_threads(2);
}
void lyot_jacobian_plan(benchmark::State& state) {
    jacobian_of(state, grids().lyot(), [](const auto& m) { return jacobian(m, grids().dark_hole, m.flat_command()); });
}
void lyot_jacobian_general_path(benchmark::State& state) {
    jacobian_of(state, grids().lyot(), [](const auto& m) { return jacobian_by_propagation(m, grids().dark_hole, m.flat_command()); });
}
void vortex_jacobian(benchmark::State& state) {
    jacobian_of(state, grids().vortex(2), [](const auto& m) { return jacobian(m, grids().dark_hole, m.flat_command()); });
}

}  // namespace

BENCHMARK(lyot_propagation)->Unit(benchmark::kMillisecond);
BENCHMARK(vortex_propagation)->Arg(2)->Arg(6)->Unit(benchmark::kMillisecond);
BENCHMARK(four_quadrant_propagation)->Unit(benchmark::kMillisecond);
BENCHMARK(lyot_jacobian_plan)->Arg(2)->Unit(benchmark::kMillisecond);
BENCHMARK(lyot_jacobian_general_path)->Arg(2)->Iterations(1)->Unit(benchmark::kMillisecond);
BENCHMARK(vortex_jacobian)->Arg(1)->Arg(2)->Iterations(1)->Unit(benchmark::kMillisecond);
