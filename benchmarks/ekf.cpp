// Dark-hole maintenance on the SPHERE half dark hole (256 pupil pixels, 1371 actuators): one EKF step (one dithered
// image, the filter's update) next to one pair-wise estimate (8 probe images and the inversion), and the update alone
// over dark holes of growing size, which should cost the same per pixel.

#include <benchmark/benchmark.h>

#include "darkhole/darkhole.hpp"

using namespace darkhole;

namespace {

struct MaintenanceCase {
    sphere::Bench bench = sphere::bench();
    OpticalModel<LyotCoronagraph> model = bench.aplc_model();
    OpticalModel<LyotCoronagraph> truth = model.with_aberrations(sphere::paper_aberrations(bench));
    Region dark_hole = half_dark_hole(bench.detector);
    Jacobian jacobian = darkhole::jacobian(model, dark_hole, model.flat_command());
    EkfOptions options{.dither_uncertainty = 4, .drift_m_per_sqrt_image = 0.3e-9, .model_error = 0.25, .peak_photons = 1e7};
    FieldEstimate start = [this] {
        SimulatedInstrument exact(truth);
        return PerfectEstimator(dark_hole).estimate(exact, model.flat_command());
    }();
};
const MaintenanceCase& maintenance_case() {
    static const MaintenanceCase c;
    return c;
}

// One estimate of each kind on the bench (its images included).
void ekf_estimate(benchmark::State& state) {
    const auto& c = maintenance_case();
    SimulatedInstrument instrument(c.truth, {.peak_photons_per_second = 1e7, .exposure_s = 1.0}, {.actuator_m_per_sqrt_image = 0.3e-9});
    EkfEstimator ekf(c.jacobian, c.dark_hole, c.options);
    ekf.start(c.start, c.model.flat_command());
    for (auto _ : state) benchmark::DoNotOptimize(ekf.estimate(instrument, c.model.flat_command()));
    state.counters["pixels"] = static_cast<double>(c.dark_hole.count());
    state.counters["images"] = 1;
}
void pairwise_estimate(benchmark::State& state) {
    const auto& c = maintenance_case();
    SimulatedInstrument instrument(c.truth, {.peak_photons_per_second = 1e7, .exposure_s = 1.0});
    PairwiseEstimator pw(c.model, c.dark_hole, probes_on_ring(c.model.dm(), 8, 14, 100e-9));
    for (auto _ : state) benchmark::DoNotOptimize(pw.estimate(instrument, c.model.flat_command()));
    state.counters["pixels"] = static_cast<double>(c.dark_hole.count());
    state.counters["images"] = 16;
}

// The filter's update alone over the first state.range(0) pixels of the dark hole (an image already taken).
void ekf_update(benchmark::State& state) {
    const auto& c = maintenance_case();
    const auto n = std::min<Eigen::Index>(state.range(0), c.jacobian.matrix.rows());
    Jacobian rows = c.jacobian;
    rows.matrix = c.jacobian.matrix.topRows(n).eval();
    rows.pixels.resize(static_cast<std::size_t>(n));
    BoolMap map = BoolMap::Constant(c.dark_hole.map().rows(), c.dark_hole.map().cols(), false);
    for (Eigen::Index p : rows.pixels) map(p) = true;
    const Region region(c.dark_hole.grid(), map);
    EkfEstimator ekf(rows, region, c.options);
    FieldEstimate start{c.start.field.head(n), c.start.valid.head(n)};
    ekf.start(start, c.model.flat_command());
    SimulatedInstrument exact(c.truth);
    const Image image = exact.image(c.model.flat_command());
    Vector command = c.model.flat_command();
    long step = 0;
    for (auto _ : state) {
        command(c.jacobian.actuators.front()) = 1e-12 * static_cast<double>(++step % 7);  // a controller's step each time
        benchmark::DoNotOptimize(ekf.update(image, command, ekf.dither(step)));
    }
    state.counters["pixels"] = static_cast<double>(n);
    state.counters["s_per_pixel"] = benchmark::Counter(static_cast<double>(n), benchmark::Counter::kIsIterationInvariantRate | benchmark::Counter::kInvert,
                                                        benchmark::Counter::kIs1000);
}

}  // namespace

BENCHMARK(ekf_estimate)->Unit(benchmark::kMillisecond);
BENCHMARK(pairwise_estimate)->Unit(benchmark::kMillisecond);
BENCHMARK(ekf_update)->Arg(500)->Arg(1000)->Arg(2000)->Arg(4000)->Unit(benchmark::kMillisecond);
