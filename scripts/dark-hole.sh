#!/usr/bin/env bash
# The main job: installs what it needs, builds, and runs the SPHERE dark-hole example (PW + EFC, Potier et
# al. 2020 settings). Arguments go to the example (try --help); results land in out/sphere_dark_hole/.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/install-deps.sh"
source "$root/scripts/configure.sh"
cmake --build "$build" --target sphere_dark_hole -j"$(nproc)"
cd "$root"
"$build/examples/sphere_dark_hole" "$@"
