// Adjoint EFC on the SPHERE half dark hole (256 pupil pixels, 1371 actuators): one Tikhonov step from the model's
// adjoint next to the Jacobian path it replaces (the fast Jacobian, its decomposition, the step), and how far the two
// steps are from each other and from the step of the Jacobian computed column by column through whole propagations.

#include <benchmark/benchmark.h>

#include "darkhole/darkhole.hpp"

using namespace darkhole;

namespace {

struct AdjointCase {
    sphere::Bench bench = sphere::bench();
    OpticalModel<LyotCoronagraph> model = bench.aplc_model();
    Region dark_hole = half_dark_hole(bench.detector);
    FieldEstimate estimate = [this] {
        SimulatedInstrument truth(model.with_aberrations(sphere::paper_aberrations(bench)));
        return PerfectEstimator(dark_hole).estimate(truth, model.flat_command());
    }();
    Vector weights = radial_weights(dark_hole, {{0.0, 4.0, 3.0}});
};
const AdjointCase& adjoint_case() {
    static const AdjointCase c;
    return c;
}
const Jacobian& reference_jacobian() {
    static const Jacobian g = jacobian_by_propagation(adjoint_case().model, adjoint_case().dark_hole, adjoint_case().model.flat_command());
    return g;
}

// state.range(0): α in units of 1e-3.
void adjoint_step(benchmark::State& state) {
    const auto& c = adjoint_case();
    const Tikhonov tikhonov{1e-3 * static_cast<double>(state.range(0))};
    const EfcOptions options{.gain = 1.0, .pixel_weights = c.weights};
    AdjointEfc<LyotCoronagraph> adjoint(ModelResponse<LyotCoronagraph>(c.model, c.dark_hole), tikhonov, options);
    Vector step;
    for (auto _ : state) {
        adjoint = AdjointEfc<LyotCoronagraph>(ModelResponse<LyotCoronagraph>(c.model, c.dark_hole), tikhonov, options);  // linearised anew
        step = adjoint.step(c.estimate, c.model.flat_command());
    }
    const Vector exact = Efc<Tikhonov>(reference_jacobian(), tikhonov, options).step(c.estimate);
    state.counters["cg_iterations"] = adjoint.last_solve().iterations;
    state.counters["products"] = adjoint.last_solve().products;
    state.counters["vs_exact_jacobian_step"] = (step - exact).norm() / exact.norm();
}

// The Jacobian path for the same step: the fast Jacobian, Efc's decomposition, the step.
void efc_tikhonov_step(benchmark::State& state) {
    const auto& c = adjoint_case();
    const Tikhonov tikhonov{1e-3 * static_cast<double>(state.range(0))};
    const EfcOptions options{.gain = 1.0, .pixel_weights = c.weights};
    Vector step;
    double bytes = 0;
    for (auto _ : state) {
        Jacobian g = jacobian(c.model, c.dark_hole, c.model.flat_command());
        bytes = 16.0 * static_cast<double>(g.matrix.size());
        step = Efc<Tikhonov>(std::move(g), tikhonov, options).step(c.estimate);
    }
    const Vector exact = Efc<Tikhonov>(reference_jacobian(), tikhonov, options).step(c.estimate);
    state.counters["jacobian_MiB"] = bytes / (1024.0 * 1024.0);
    state.counters["vs_exact_jacobian_step"] = (step - exact).norm() / exact.norm();
}

}  // namespace

BENCHMARK(adjoint_step)->Arg(10)->Arg(30)->Unit(benchmark::kMillisecond)->Iterations(1);
BENCHMARK(efc_tikhonov_step)->Arg(10)->Arg(30)->Unit(benchmark::kMillisecond)->Iterations(1);
