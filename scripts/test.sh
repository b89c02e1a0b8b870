#!/usr/bin/env bash
# The whole test suite: installs what it needs, builds the library's tests, the examples and the consumer
# projects with AddressSanitizer + UndefinedBehaviorSanitizer (in build-sanitize/), and runs every test through
# CTest; a sanitizer report fails its test. The Release build in build/ (scripts/dark-hole.sh, the benchmarks)
# compiles the same sources with -O3; one sanitized pass without the benchmark programs is what fits the
# 15-minute budget on two cores (docs/architecture.md).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/install-deps.sh"
build="${DARKHOLE_SANITIZE_DIR:-$root/build-sanitize}"
# cores available (nproc would answer OMP_NUM_THREADS, which is set to 1 below)
cores="$(env -u OMP_NUM_THREADS -u OMP_THREAD_LIMIT nproc)"
mkdir -p "$build"
cmake -S "$root" -B "$build" -DDARKHOLE_SANITIZE=ON -DDARKHOLE_BUILD_BENCHMARKS=OFF > "$build/configure.log" 2>&1 || { cat "$build/configure.log"; exit 1; }
cmake --build "$build" -j"$cores"
# exit code 86 for a sanitizer report, so that it is never mistaken for darkhole's own exit 1 (a clean error)
export ASAN_OPTIONS="exitcode=86:detect_leaks=1" UBSAN_OPTIONS="exitcode=86:print_stacktrace=1:halt_on_error=1"
# One OpenMP thread per test: CTest already runs one test per core, and more threads than cores make GNU
# OpenMP's waiting threads spin (measured: 317 s against 410 s for the suite). Tests of the parallel kernels
# set their thread counts themselves.
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}"
ctest --test-dir "$build" --output-on-failure -j"$cores"
