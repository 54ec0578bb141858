#!/usr/bin/env bash
# Side by side on one machine (issue 17): tetgen + CalculiX C3D10 over a ladder of tet sizes
# versus `build --accuracy` on the validation shapes, the time each needs to reach <= 2% and
# <= 1% against the checked-in reference (tests/data/validation/SHAPE.json).
#
#   tests/scripts/bench_accuracy.sh [BIN_DIR] [OUT_DIR] [SHAPE...]
#
# Prints one JSON line per run: the FEM ladder (tets, tetgen + ccx seconds, worst error of the
# first six elastic modes against the reference) and each `build --accuracy E` report.
set -euo pipefail
bin=${1:-target/release}
out=${2:-out/bench_accuracy}
shift $(( $# > 2 ? 2 : $# ))
shapes=("$@")
[ ${#shapes[@]} -gt 0 ] || shapes=(quadruped dumbbell mug plate ring eared)
mkdir -p "$out"
for s in "${shapes[@]}"; do
  mkdir -p "$out/fem_$s"
  cp "tests/data/validation/$s.obj" "$out/fem_$s/"
  OMP_NUM_THREADS=1 python3 tests/scripts/fem_reference.py "$s" --data "$out/fem_$s" \
    --work "$out/fem_$s/work" --ladder 0.12,0.1,0.08,0.06 >/dev/null
  python3 - "$s" "$out/fem_$s/$s.json" <<'PY'
import json, sys
shape, path = sys.argv[1], sys.argv[2]
ref = json.load(open(f"tests/data/validation/{shape}.json"))["elastic_frequencies_hz"]
for level in json.load(open(path))["levels"]:
    f = level["frequencies_hz"][6:12]
    worst = max(abs(a - b) / b for a, b in zip(f, ref))
    print(json.dumps({"shape": shape, "solver": "tetgen+ccx", "tets": level["tets"],
                      "seconds": level["tetgen_seconds"] + level["ccx_seconds"],
                      "worst_error": worst}))
PY
  for e in 0.02 0.01; do
    /usr/bin/time -f "%e s %M KB" "$bin/pienerf-precompute" build "tests/data/validation/$s.obj" \
      -o "$out/${s}_$e.h5" --young 1e6 --poisson 0.3 --density 1000 --modes 12 \
      --max-memory 6GB --accuracy "$e" --json >"$out/${s}_$e.json" 2>"$out/${s}_$e.time" || true
    python3 -c "import json,sys; b=json.load(open(sys.argv[1])); print(json.dumps({'shape': sys.argv[2], 'solver': 'pienerf --accuracy ' + sys.argv[3], 'adaptive': b['adaptive'], 'frequencies_hz': b['frequencies_hz']}))" \
      "$out/${s}_$e.json" "$s" "$e" || echo "{\"shape\": \"$s\", \"accuracy\": $e, \"failed\": true}"
  done
done
