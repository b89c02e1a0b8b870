#!/usr/bin/env bash
# The documentation site: installs what it needs (Doxygen, Sphinx, Breathe, MyST among the packages), configures the
# Release build in build/ and builds the target `docs` (the Python module first, for its docstrings) into
# build/docs/html. Any warning fails it, as in the test suite.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/install-deps.sh"
source "$root/scripts/configure.sh"
cmake --build "$build" --target docs -j"$(nproc)"
echo "documentation: $build/docs/html/index.html"
