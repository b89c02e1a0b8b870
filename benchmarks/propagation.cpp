// Propagation through the SPHERE APLC model, next to Eigen's complex matrix-product rate in the same binary.

#include <benchmark/benchmark.h>

#include "darkhole/darkhole.hpp"

using namespace darkhole;

namespace {

// Complex multiply-adds of one APLC propagation: the Babinet term through the mask-grid kernels of rank r (r = m for
// the full kernels), there and back, then the detector MFT.
double propagation_flops(int n, int m, int r, int k) {
    const double babinet = r == m ? 2.0 * m * n * n + 2.0 * m * m * n : 2.0 * n * n * r + 2.0 * n * r * r + 2.0 * m * r * r + 2.0 * m * m * r;
    return 8.0 * (babinet + k * n * n + k * k * n);  // a complex multiply-add is 8 real flops
}

// From the entrance field (the DM's surface is not in the timing) to the detector, as `LyotCoronagraph` does it.
void aplc_propagation(benchmark::State& state) {
    const int n = static_cast<int>(state.range(0));
    const auto bench = sphere::bench({.pupil_pixels = n});
    const auto model = bench.aplc_model().with_aberrations(sphere::paper_aberrations(bench));
    const Field entrance = model.entrance_field(model.flat_command());
    for (auto _ : state) benchmark::DoNotOptimize(model.coronagraph().detector_field(entrance));
    const int m = bench.fpm.area_grid().rows(), k = bench.detector.rows();
    const auto r = static_cast<int>(model.coronagraph().fpm_kernel_y().v.cols());
    state.counters["flop/s"] = benchmark::Counter(propagation_flops(n, m, r, k), benchmark::Counter::kIsIterationInvariantRate);
}

// The same propagation with the Babinet term through the full mask-grid MFT kernels (the form before the low-rank
// kernels of `LyotCoronagraph`), for the ratio in one run.
void aplc_propagation_full_kernels(benchmark::State& state) {
    const int n = static_cast<int>(state.range(0));
    const auto bench = sphere::bench({.pupil_pixels = n});
    const auto model = bench.aplc_model().with_aberrations(sphere::paper_aberrations(bench));
    const LyotCoronagraph& c = model.coronagraph();
    const Field entrance = model.entrance_field(model.flat_command());
    for (auto _ : state) {
        const Field lyot = entrance - c.fpm_mft().inverse(c.fpm_mft().forward(entrance) * c.fpm_area());
        benchmark::DoNotOptimize(c.detector_mft().forward(lyot * c.lyot_stop()));
    }
    const int m = bench.fpm.area_grid().rows(), k = bench.detector.rows();
    state.counters["flop/s"] = benchmark::Counter(propagation_flops(n, m, m, k), benchmark::Counter::kIsIterationInvariantRate);
}

// The machine's own limit for this kind of work: a square complex matrix product through Eigen.
void complex_gemm(benchmark::State& state) {
    const auto n = state.range(0);
    const Eigen::MatrixXcd a = Eigen::MatrixXcd::Random(n, n), b = Eigen::MatrixXcd::Random(n, n);
    Eigen::MatrixXcd c(n, n);
    for (auto _ : state) {
        c.noalias() = a * b;
        benchmark::DoNotOptimize(c.data());
    }
    state.counters["flop/s"] = benchmark::Counter(8.0 * n * n * n, benchmark::Counter::kIsIterationInvariantRate);
}

}  // namespace

BENCHMARK(aplc_propagation)->Arg(256)->Arg(512)->Unit(benchmark::kMillisecond);
BENCHMARK(aplc_propagation_full_kernels)->Arg(256)->Arg(512)->Unit(benchmark::kMillisecond);
BENCHMARK(complex_gemm)->Arg(256)->Arg(512)->Unit(benchmark::kMillisecond);
