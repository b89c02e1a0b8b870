// Per-pixel pair-wise inversion: the estimate from difference images with the precomputed M†, and the
// precomputation of M†, for k = 2, 3, 4 probes and 1e3 … 1e6 pixels, next to the memory bandwidth (triad).

#include <benchmark/benchmark.h>

#include "bandwidth.hpp"
#include "darkhole/estimation/pairwise.hpp"

using namespace darkhole;

namespace {

Eigen::MatrixXcd random_probe_fields(Eigen::Index pixels, Eigen::Index k) { return Eigen::MatrixXcd::Random(pixels, k); }

// Bytes an estimate must move per pixel: M† (2k doubles) and D (k doubles) in, the field (2 doubles) and its
// validity (1 byte) out.
double estimate_bytes(Eigen::Index pixels, Eigen::Index k) { return static_cast<double>(pixels) * (8.0 * 3 * k + 16 + 1); }

void pw_estimate(benchmark::State& state) {
    const Eigen::Index k = state.range(0), pixels = state.range(1);
    const PairwiseInversion inversion(random_probe_fields(pixels, k), 20.0);
    const Eigen::MatrixXd differences = Eigen::MatrixXd::Random(pixels, k);
    ComplexVector field;
    Eigen::Array<bool, Eigen::Dynamic, 1> valid;
    for (auto _ : state) {
        inversion.estimate(differences, field, valid);
        benchmark::DoNotOptimize(field.data());
        benchmark::DoNotOptimize(valid.data());
    }
    state.counters["bytes/s"] = benchmark::Counter(estimate_bytes(pixels, k), benchmark::Counter::kIsIterationInvariantRate,
                                                   benchmark::Counter::kIs1024);
    state.counters["pixels/s"] = benchmark::Counter(static_cast<double>(pixels), benchmark::Counter::kIsIterationInvariantRate);
}

// The precomputation reads the probe fields (2k doubles per pixel) and writes M† (2k doubles), the smallest
// singular value and the flag.
void pw_precompute(benchmark::State& state) {
    const Eigen::Index k = state.range(0), pixels = state.range(1);
    const Eigen::MatrixXcd probes = random_probe_fields(pixels, k);
    for (auto _ : state) {
        PairwiseInversion inversion(probes, 20.0);
        benchmark::DoNotOptimize(inversion.usable().data());
    }
    state.counters["bytes/s"] = benchmark::Counter(static_cast<double>(pixels) * (32.0 * k + 9),
                                                   benchmark::Counter::kIsIterationInvariantRate, benchmark::Counter::kIs1024);
    state.counters["pixels/s"] = benchmark::Counter(static_cast<double>(pixels), benchmark::Counter::kIsIterationInvariantRate);
}

void pixel_counts(benchmark::internal::Benchmark* b) {
    for (int k : {2, 3, 4})
        for (long pixels : {1000L, 10000L, 100000L, 1000000L}) b->Args({k, pixels});
}

}  // namespace

BENCHMARK(darkhole::bench::stream_triad)->Args({1 << 24, 1})->Args({1 << 24, 2})->Unit(benchmark::kMillisecond);
BENCHMARK(pw_estimate)->Apply(pixel_counts)->Unit(benchmark::kMicrosecond);
BENCHMARK(pw_precompute)->Apply(pixel_counts)->Unit(benchmark::kMicrosecond);
