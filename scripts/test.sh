#!/usr/bin/env bash
# The whole test suite: installs what it needs, builds everything (library tests, examples, benchmarks, the
# consumer projects) and runs every test through CTest.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/install-deps.sh"
source "$root/scripts/configure.sh"
cmake --build "$build" -j"$(nproc)"
ctest --test-dir "$build" --output-on-failure -j"$(nproc)"
