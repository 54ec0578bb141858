#!/usr/bin/env python3
"""Modal stage vs SciPy eigsh on the very K and M that `build` exported, in one run.

Usage: python3 tests/scripts/bench_eigsh.py SCENE [build flags...]
Runs `pienerf-precompute build SCENE -o <tmp>/model.h5 --json [flags]`, reads its modal-stage
time, then solves the same pencil with scipy.sparse.linalg.eigsh (shift-invert, same k, same
shift, rigid modes not deflated: SciPy finds them as eigenvalues near 0) and prints both times,
their ratio and the largest relative eigenvalue difference over the elastic modes.
Needs numpy, scipy and h5py (pip install numpy scipy h5py).
"""
import json, os, subprocess, sys, tempfile, time

import h5py
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla


def main():
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    exe = os.environ.get("PIENERF_PRECOMPUTE", "target/release/pienerf-precompute")
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "model.h5")
        res = subprocess.run([exe, "build", sys.argv[1], "-o", out, "--json", *sys.argv[2:]],
                             check=True, capture_output=True, text=True)
        summary = json.loads(res.stdout)
        with h5py.File(out, "r") as f:
            def csr(g):
                return sp.csr_matrix((g["data"][:], g["indices"][:], g["indptr"][:]),
                                     shape=tuple(g.attrs["shape"]))
            K, M = csr(f["matrices/stiffness"]), csr(f["matrices/mass"])
            ours = f["modes/eigenvalues"][:]
            rigid = int(f["modes"].attrs["rigid_modes"])
            shift = float(f["modes"].attrs.get("shift", -1e-3 * ours[rigid]))
    k = len(ours)
    t0 = time.perf_counter()
    vals = sla.eigsh(K.tocsc(), k=k, M=M.tocsc(), sigma=shift, which="LM",
                     return_eigenvectors=True)[0]
    t_scipy = time.perf_counter() - t0
    vals = np.sort(vals)
    elastic = slice(rigid, k)
    diff = np.max(np.abs(vals[elastic] - ours[elastic]) / np.abs(ours[elastic]))
    t_ours = summary["seconds"]["modal"]
    print(f"dofs {K.shape[0]}  nnz {K.nnz}  modes {k} (rigid {rigid})  shift {shift:.6g}")
    print(f"ours  modal stage {t_ours:.3f} s")
    print(f"scipy eigsh       {t_scipy:.3f} s")
    print(f"ratio ours/scipy  {t_ours / t_scipy:.3f}")
    print(f"max relative eigenvalue difference (elastic) {diff:.3e}")


if __name__ == "__main__":
    main()
