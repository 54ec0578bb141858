#!/usr/bin/env bash
# Builds the demo scenes' models and splats into data/scenes/models/ (not checked in: each
# model is 5-40 MB). Run from the repository root after `cargo build --release`:
#   bash data/scenes/build.sh
# Then e.g. `target/release/pienerf-runtime render --scene-file data/scenes/throw.toml -o out.gif`
# (docs/DEMOS.md lists every command).
set -euo pipefail
cd "$(dirname "$0")/../.."
out=data/scenes/models
mkdir -p "$out"
pre=target/release/pienerf-precompute
python3 data/scenes/meshes.py "$out"
common=(--max-memory 4GB --cubature 300)
# Free bodies: rubber-like (E = 1 MPa default), 16 modes (6 rigid).
$pre build "$out/box.obj" -o "$out/box.h5" --modes 16 --kernels 120 --ip-spacing 0.025 "${common[@]}"
$pre build "$out/ball.obj" -o "$out/ball.h5" --modes 16 --kernels 120 --ip-spacing 0.025 "${common[@]}"
# The cloth: 1 m x 1 m x 2 cm, pinned at its two back corners (z = -0.5), stiffer than rubber
# so that it drapes rather than folds (E = 20 MPa). Large bending: the mass-PCA basis of the
# modes and their modal derivatives (linear modes alone stiffen under large bending).
$pre build "$out/sheet.obj" -o "$out/sheet.h5" --modes 16 --kernels 150 --ip-spacing 0.01 \
  --modal-derivatives \
  --young 2e7 --density 300 \
  --pin-box -0.52 0.78 -0.52 -0.44 0.82 -0.44 --pin-box 0.44 0.78 -0.52 0.52 0.82 -0.44 \
  "${common[@]}"
# Two upright posts pinned at their base; the scene makes one of them 5x stiffer.
for post in post_soft post_stiff; do
  $pre build "$out/$post.obj" -o "$out/$post.h5" --modes 10 --kernels 100 --ip-spacing 0.02 \
    --modal-derivatives \
    --pin-box -1 -0.01 -1 1 0.03 1 "${common[@]}"
done
PIENERF_DEMO_DIR="$PWD/$out" cargo bench -p pienerf-tests --bench studies -- demo_splats
