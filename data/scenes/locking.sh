#!/usr/bin/env bash
# The thin-sheet locking study (docs/BENCHMARKS.md, "Scenes: the thin sheet"): a 1 m x 1 m x
# 2 cm plate pinned at two corners of one edge, built with the linear and the quadratic GMLS
# basis at equal DOFs (linear: 4 coefficients per kernel, quadratic: 10, so 2.5x the kernels),
# against a reference: the quadratic basis at 400 kernels (12,000 DOFs; 800 kernels need more
# than the 4 GB memory limit). Prints one JSON line per
# build (basis, kernels, DOFs, the lowest elastic frequencies). Run from the repository root
# after `cargo build --release`:  bash data/scenes/locking.sh OUT_DIR
set -euo pipefail
cd "$(dirname "$0")/../.."
out=${1:?usage: locking.sh OUT_DIR}
mkdir -p "$out"
pre=target/release/pienerf-precompute
rt=target/release/pienerf-runtime
python3 data/scenes/meshes.py "$out"
pins=(--pin-box -0.52 0.78 -0.52 -0.44 0.82 -0.44 --pin-box 0.44 0.78 -0.52 0.52 0.82 -0.44)
build() { # basis kernels
  local m="$out/sheet_$1_$2.h5"
  $pre build "$out/sheet.obj" -o "$m" --basis "$1" --kernels "$2" --modes 8 \
    --ip-spacing 0.01 --max-memory 4GB "${pins[@]}" > "$out/sheet_$1_$2.log" 2>&1
  $rt info --json "${m%.h5}.pien" | python3 -c "
import json, sys
v = json.load(sys.stdin)
coeffs = {'linear': 4, 'quadratic': 10}['$1']
print(json.dumps({'basis': '$1', 'kernels': $2, 'dofs': 3 * coeffs * $2,
                  'frequencies_hz': [round(f, 5) for f in v['frequencies_hz']]}))"
}
for k in 40 80 160; do
  build quadratic "$k"
  build linear $((k * 5 / 2))
done
build quadratic 400
