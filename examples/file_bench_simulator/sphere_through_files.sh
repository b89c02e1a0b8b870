#!/usr/bin/env bash
# The SPHERE example through the file exchange, at full sampling: file_bench_simulator plays the bench with its
# detector shifted by (0.3, -0.2) px and turned by 0.5 degrees, which sphere_dark_hole is not told; sphere_dark_hole
# --bench files centres the star with satellite spots, registers its model on what it measured and digs the half
# dark hole. Then the same experiment runs in one process on a detector where the model expects it, and both
# final contrasts are printed. Extra arguments go to both sphere_dark_hole runs (e.g. --preset deep).
# Results: out/through_files/ and out/in_process/.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
bash "$root/scripts/install-deps.sh"
source "$root/scripts/configure.sh"
cmake --build "$build" --target sphere_dark_hole file_bench_simulator -j"$(nproc)"
cd "$root"
exchange="$(mktemp -d)"
trap 'rm -rf "$exchange"' EXIT
mkdir -p "$exchange/outbox" "$exchange/inbox"
"$build/examples/file_bench_simulator" --outbox "$exchange/outbox" --inbox "$exchange/inbox" \
    --offset-x 0.3 --offset-y -0.2 --rotation 0.5 --remove-tip-tilt &
simulator=$!
"$build/examples/sphere_dark_hole" --bench files --outbox "$exchange/outbox" --inbox "$exchange/inbox" --remove-tip-tilt \
    --out out/through_files "$@" | tee "$exchange/through_files.log"
wait "$simulator"
# The same noise as the simulator's defaults (1e9 photons/s in the PSF peak, 5 e- read noise).
"$build/examples/sphere_dark_hole" --remove-tip-tilt --photons 1e9 --read-noise 5 --out out/in_process "$@" | tee "$exchange/in_process.log"
final() { sed -n 's/^mean normalised intensity in the dark hole: .* before, \([^ ]*\) after.*/\1/p' "$1"; }
echo
grep '^centring' "$exchange/through_files.log"
echo "half dark hole, final mean normalised intensity: $(final "$exchange/through_files.log") through files (measured images," \
     "model registered on the centring), $(final "$exchange/in_process.log") in process (true images, detector where the model expects it)"
