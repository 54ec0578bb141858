#!/usr/bin/env bash
# Side-by-side benchmark of two builds of the binaries, in one run on one machine:
# the default Spot build (stage seconds, frequency table) and the runtime poke rate
# (cubature, r = 30, one thread) on one shared model.
#
#   tests/scripts/bench_side_by_side.sh OLD_BIN_DIR NEW_BIN_DIR [OUT_DIR]
#
# Each *_BIN_DIR holds pienerf-precompute and pienerf-runtime. Prints one JSON line per run
# and a summary table (markdown) at the end.
set -euo pipefail
old=$1
new=$2
out=${3:-out/bench_side_by_side}
mesh=data/spot/spot_triangulated.obj
mkdir -p "$out"

build() { # label bin_dir
  "$2/pienerf-precompute" build "$mesh" -o "$out/spot_$1.h5" --json >"$out/build_$1.json"
}
poke() { # label bin_dir model
  RAYON_NUM_THREADS=1 "$2/pienerf-runtime" simulate "$3" -o "$out/traj_$1.h5" --modes 30 \
    --poke 0.0 0.6 0.9 0 -300 0 0.0 0.2 --steps 3000 --frame-every 1000 --integrator euler \
    --forces cubature --json >"$out/poke_$1.json"
}

# Builds alternate so that drifts in machine load hit both.
if [ -z "${SKIP_BUILDS:-}" ]; then
  build old "$old"
  build new "$new"
  build old2 "$old"
  build new2 "$new"
fi
# One cubature model for both runtimes, written by the old build: files written by
# libhdf5 are read by both, while an hdf5-metno (libhdf5 1.10) runtime does not read the string
# attributes that rust-hdf5 0.7.16 writes (h5py and h5dump do).
"$old/pienerf-precompute" build "$mesh" -o "$out/spot_cub.h5" --modes 66 --cubature 300 \
  --json >"$out/build_cub.json"
for i in 1 2; do
  poke "old$i" "$old" "$out/spot_cub.h5"
  poke "new$i" "$new" "$out/spot_cub.h5"
done

/usr/bin/env python3 - "$out" <<'EOF'
import json, sys, os
out = sys.argv[1]
def load(name):
    with open(os.path.join(out, name)) as f:
        return json.load(f)
stages = ["import", "sample", "kernels", "shape", "assembly", "modal", "mode_data", "export", "total"]
print("| build | " + " | ".join(stages) + " |")
print("|---|" + "---|" * len(stages))
freqs = {}
for label in ["old", "new", "old2", "new2"]:
    b = load(f"build_{label}.json")
    s = b["seconds"]
    print(f"| {label} | " + " | ".join(f"{s.get(k, 0):.2f}" for k in stages) + " |")
    freqs[label] = b["frequencies_hz"]
worst = max(abs(a - b) / max(abs(b), 1e-12) for a, b in zip(freqs["new"], freqs["old"]) if b > 1e-6)
print(f"\nfrequencies (Hz, old build): {[round(f, 4) for f in freqs['old']]}")
print(f"largest relative frequency difference new vs old: {worst:.2e}")
print("\n| runtime | steps/s | Newton iterations/step |")
print("|---|---|---|")
for label in ["old1", "new1", "old2", "new2"]:
    p = load(f"poke_{label}.json")
    print(f"| {label} | {p['steps_per_second']:.0f} | {p['newton_iterations_mean']:.2f} |")
EOF
