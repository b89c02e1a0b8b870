#!/usr/bin/env bash
# The SPHERE experiment through the file exchange, at full sampling: file_bench_simulator plays the bench with its
# detector shifted by (0.3, -0.2) px and turned by 0.5 degrees, which `darkhole run` is not told; the bench session
# (examples/configs/sphere_file_bench.toml) centres the star with satellite spots, registers its model on what it
# measured and digs the half dark hole. Then the same experiment runs in one process on a detector where the model
# expects it (examples/configs/sphere_paper.toml), and both final contrasts are printed. Extra arguments go to both
# runs (e.g. --set control.iterations=15). Results: out/through_files/ and out/in_process/.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
bash "$root/scripts/install-deps.sh"
source "$root/scripts/configure.sh"
cmake --build "$build" --target darkhole_program file_bench_simulator -j"$(nproc)"
cd "$root"
exchange="$(mktemp -d)"
trap 'rm -rf "$exchange"' EXIT
mkdir -p "$exchange/outbox" "$exchange/inbox"
"$build/examples/file_bench_simulator" --outbox "$exchange/outbox" --inbox "$exchange/inbox" \
    --offset-x 0.3 --offset-y -0.2 --rotation 0.5 --remove-tip-tilt &
simulator=$!
# without the bench session's calibration, as the paper's settings in process below (neither learns the instrument)
"$build/examples/darkhole" run examples/configs/sphere_file_bench.toml --set "instrument.outbox='$exchange/outbox'" \
    --set "instrument.inbox='$exchange/inbox'" --set calibration.enabled=false --out out/through_files "$@" | tee "$exchange/through_files.log"
wait "$simulator"
# The same noise as the simulator's defaults (1e9 photons/s in the PSF peak, 5 e- read noise).
"$build/examples/darkhole" run examples/configs/sphere_paper.toml --set aberrations.remove_tip_tilt=true \
    --set noise.photons_per_second=1e9 --set noise.read_noise_e=5 --out out/in_process "$@" | tee "$exchange/in_process.log"
final() { sed -n 's/^mean normalised intensity in the dark hole: .* before, \([^ ;]*\) after.*/\1/p' "$1"; }
echo
grep '^centring' "$exchange/through_files.log"
echo "half dark hole, final mean normalised intensity: $(final "$exchange/through_files.log") through files (measured images," \
     "model registered on the centring), $(final "$exchange/in_process.log") in process (true images, detector where the model expects it)"
