#!/usr/bin/env bash
# The main job: installs what it needs, builds the `darkhole` program and runs the SPHERE dark-hole experiment
# (internal source, half dark hole, PW + EFC with the settings of Potier et al. 2020) described by
# examples/configs/sphere_internal_half.toml. Extra arguments go to `darkhole run` (try --help); results land in
# out/sphere_internal_half/.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/install-deps.sh"
source "$root/scripts/configure.sh"
cmake --build "$build" --target darkhole_program -j"$(nproc)"
cd "$root"
"$build/examples/darkhole" run examples/configs/sphere_internal_half.toml "$@"
