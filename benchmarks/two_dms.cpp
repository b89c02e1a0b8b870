// Two DMs on the SPHERE bench (the HODM in the pupil, a second 41×41 DM 0.6 m after it on a 40 mm beam, the pupil
// grid widened to 298 pixels for what the propagation spreads): the two-DM Jacobian next to the one-DM Jacobian on
// the same grid, around flat DMs (the first Jacobian) and around shaped DMs (what a re-linearising loop asks for),
// where each HODM column must go to the second DM and back; and with the second DM 0.6 m before the pupil, where the
// light meets it first and no HODM column propagates. Then the propagation between the DMs next to the FFT pair it
// is made of.

#include <benchmark/benchmark.h>

#include "darkhole/darkhole.hpp"

using namespace darkhole;

namespace {

struct TwoDmCase {
    sphere::Bench bench = sphere::bench({.pupil_grid_pixels = sphere::pupil_grid_for_second_dm(256, sphere::second_dm_distance_m,
                                                                                               sphere::second_dm_beam_diameter_m, sphere::wavelength_m)});
    OpticalModel<LyotCoronagraph> one = bench.aplc_model();
    OpticalModel<LyotCoronagraph> two = bench.two_dm_model();
    OpticalModel<LyotCoronagraph> two_before = bench.two_dm_model(-sphere::second_dm_distance_m);
    Region dark_hole = full_dark_hole(bench.detector).minus(annulus(bench.detector, 0.0, 2.85));

    static Vector shaped(const OpticalModel<LyotCoronagraph>& model) {
        Vector c = model.flat_command();
        for (int k : model.active_actuators()) c(k) = 10e-9 * std::sin(0.37 * k);
        return c;
    }
};
const TwoDmCase& two_dm_case() {
    static const TwoDmCase c;
    return c;
}

void jacobian_dms(benchmark::State& state) {
    const auto& c = two_dm_case();
    const auto& model = state.range(0) == 1 ? c.one : state.range(2) ? c.two_before : c.two;
    const Vector around = state.range(1) ? TwoDmCase::shaped(model) : model.flat_command();
    const JacobianPlan<LyotCoronagraph> plan(model, c.dark_hole);
    for (auto _ : state) benchmark::DoNotOptimize(plan(model, around).matrix.data());
    state.counters["dms"] = static_cast<double>(model.dm_count());
    state.counters["shaped"] = static_cast<double>(state.range(1));
    state.counters["dm2_distance_m"] = model.dm_count() == 2 ? model.dm_distance_m(1) : 0.0;
    state.counters["actuators"] = static_cast<double>(model.active_actuators().size());
    state.counters["box_dm1"] = static_cast<double>(model.box_size(0));
    state.counters["box_dm2"] = static_cast<double>(model.box_size(model.dm_count() - 1));
}

void propagation_between_dms(benchmark::State& state) {
    const auto& c = two_dm_case();
    const FresnelPropagator propagate(c.bench.pupil_grid, sphere::second_dm_beam_diameter_m, sphere::wavelength_m, sphere::second_dm_distance_m);
    const Field u = c.two.entrance_field(c.two.flat_command());
    for (auto _ : state) benchmark::DoNotOptimize(propagate(u).data());
    state.counters["padded_size"] = propagate.padded_size();
}

// The FFT pair alone at the propagation's padded size: the propagation's floor.
void fft_pair(benchmark::State& state) {
    const auto& c = two_dm_case();
    const FresnelPropagator propagate(c.bench.pupil_grid, sphere::second_dm_beam_diameter_m, sphere::wavelength_m, sphere::second_dm_distance_m);
    const Fft2 fft(propagate.padded_size());
    Field a = Field::Random(propagate.padded_size(), propagate.padded_size());
    for (auto _ : state) {
        fft.forward(a);
        fft.backward(a);
        a /= static_cast<double>(a.size());
        benchmark::DoNotOptimize(a.data());
    }
    state.counters["size"] = propagate.padded_size();
}

}  // namespace

// {DMs, around shaped DMs, second DM before the pupil (met before the HODM)}
BENCHMARK(jacobian_dms)->Args({1, 0, 0})->Args({2, 0, 0})->Args({1, 1, 0})->Args({2, 1, 0})->Args({2, 0, 1})->Args({2, 1, 1})->Unit(benchmark::kSecond)->Iterations(3)->UseRealTime();
BENCHMARK(propagation_between_dms)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(fft_pair)->Unit(benchmark::kMillisecond)->UseRealTime();
