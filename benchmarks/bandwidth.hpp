#pragma once
// The machine's memory bandwidth, measured in the benchmark binary itself: a STREAM-like triad
// a = b + s·c over arrays far larger than the caches (24 bytes moved per element, as STREAM counts them).

#include <benchmark/benchmark.h>

#include <Eigen/Dense>

namespace darkhole::bench {

inline void stream_triad(benchmark::State& state) {
    const Eigen::Index n = state.range(0);
    const int threads = static_cast<int>(state.range(1));
    Eigen::VectorXd a = Eigen::VectorXd::Zero(n), b = Eigen::VectorXd::Random(n), c = Eigen::VectorXd::Random(n);
    const double s = 1.5;
    for (auto _ : state) {
        if (threads == 1) {
            a = b + s * c;
        } else {
#pragma omp parallel for num_threads(threads) schedule(static)
            for (Eigen::Index i = 0; i < n; ++i) a(i) = b(i) + s * c(i);
        }
        benchmark::DoNotOptimize(a.data());
        benchmark::ClobberMemory();
    }
    state.counters["bytes/s"] = benchmark::Counter(24.0 * static_cast<double>(n), benchmark::Counter::kIsIterationInvariantRate,
                                                   benchmark::Counter::kIs1024);
    state.counters["threads"] = threads;
}

}  // namespace darkhole::bench
