#!/usr/bin/env python3
"""FEM reference frequencies for the validation set: tetgen + CalculiX C3D10, free-free.

    OMP_NUM_THREADS=1 python3 tests/scripts/fem_reference.py [SHAPE ...]
        [--data tests/data/validation] [--work /tmp/acc/fem] [--ladder H1,H2,...]

For each shape (default: every `*.obj` in --data) the closed surface is tetrahedralised by tetgen
(quality mesh: radius-edge ratio <= 1.5, minimum dihedral 10 deg, maximum volume h^3 / (6 sqrt 2),
the volume of a regular tet of edge h, for h along the ladder of target edge lengths in metres).
The linear tets are raised to 10-node quadratic tets (straight-edged, mid-edge nodes at the edge
midpoints), written as a CalculiX deck (C3D10, E = 1 MPa, nu = 0.3, rho = 1000 kg/m^3,
*FREQUENCY with 12 eigenpairs, no boundary conditions) and solved by `ccx`; the eigenvalues are
read from the `.dat` file (lambda = omega^2, f = sqrt(lambda) / 2 pi).

The ladder is walked from coarse to fine; it stops once the first six elastic modes (modes 7..12,
sorted) of the two finest levels agree to <= 0.3% (relative to the finer level), or when a level
would exceed the tet budget (--max-tets). The reference is the finest level. The JSON written to
`<data>/<shape>.json` holds every level (target edge, tets, nodes, DOFs, tetgen and ccx seconds,
frequencies in Hz) and the convergence between the two finest levels.
"""
import argparse
import json
import math
import os
import subprocess
import sys
import time

import numpy as np
import tetgen

YOUNG = 1.0e6
POISSON = 0.3
DENSITY = 1000.0
MODES = 12
RIGID = 6
TOLERANCE = 0.003
DEFAULT_LADDER = [0.06, 0.042, 0.03, 0.021, 0.015]

# C3D10 mid-edge nodes 5..10 sit on the edges (1,2), (2,3), (3,1), (1,4), (2,4), (3,4).
EDGES = [(0, 1), (1, 2), (2, 0), (0, 3), (1, 3), (2, 3)]


def read_obj(path):
    verts, tris = [], []
    with open(path) as f:
        for line in f:
            parts = line.split()
            if not parts:
                continue
            if parts[0] == "v":
                verts.append([float(x) for x in parts[1:4]])
            elif parts[0] == "f":
                tris.append([int(p.split("/")[0]) - 1 for p in parts[1:4]])
    return np.array(verts, dtype=np.float64), np.array(tris, dtype=np.int32)


def tetrahedralise(verts, tris, edge):
    """Quality linear tets: nodes (n, 3), tets (m, 4), positively oriented."""
    maxvol = edge**3 / (6.0 * math.sqrt(2.0))
    tg = tetgen.TetGen(verts, tris)
    nodes, tets = tg.tetrahedralize(switches=f"pq1.5/10a{maxvol:.6e}Q")[:2]
    nodes = np.asarray(nodes, dtype=np.float64)
    tets = np.asarray(tets, dtype=np.int64)
    a, b, c, d = (nodes[tets[:, i]] for i in range(4))
    vol = np.einsum("ij,ij->i", np.cross(b - a, c - a), d - a)
    flip = vol < 0.0
    tets[flip, 1], tets[flip, 2] = tets[flip, 2].copy(), tets[flip, 1].copy()
    return nodes, tets, float(np.abs(vol).sum() / 6.0)


def quadratic(nodes, tets):
    """Adds one mid-edge node per unique edge: nodes (n', 3), elements (m, 10)."""
    pairs = np.concatenate([np.sort(tets[:, [i, j]], axis=1) for i, j in EDGES])
    unique, inverse = np.unique(pairs, axis=0, return_inverse=True)
    mids = 0.5 * (nodes[unique[:, 0]] + nodes[unique[:, 1]])
    mid_ids = len(nodes) + inverse.reshape(len(EDGES), len(tets)).T
    return np.vstack([nodes, mids]), np.hstack([tets, mid_ids])


def write_deck(path, nodes, elems):
    with open(path, "w") as f:
        f.write("*HEADING\npienerf validation reference, free-free C3D10\n*NODE\n")
        for i, p in enumerate(nodes):
            f.write(f"{i + 1},{p[0]:.10e},{p[1]:.10e},{p[2]:.10e}\n")
        f.write("*ELEMENT, TYPE=C3D10, ELSET=EALL\n")
        for i, e in enumerate(elems):
            f.write(f"{i + 1}," + ",".join(str(n + 1) for n in e) + "\n")
        f.write(f"*MATERIAL, NAME=M\n*ELASTIC\n{YOUNG:.6e},{POISSON}\n*DENSITY\n{DENSITY}\n")
        f.write("*SOLID SECTION, ELSET=EALL, MATERIAL=M\n")
        f.write(f"*STEP\n*FREQUENCY\n{MODES}\n*END STEP\n")


def read_eigenvalues(dat_path):
    """The eigenvalues (omega^2, rad^2/s^2) of the .dat file's EIGENVALUE OUTPUT table."""
    values, inside = [], False
    with open(dat_path) as f:
        for line in f:
            if "E I G E N V A L U E   O U T P U T" in line:
                inside, values = True, []
                continue
            if inside and "P A R T I C I P A T I O N" in line:
                break
            parts = line.split()
            if inside and len(parts) >= 4 and parts[0].isdigit():
                values.append(float(parts[1]))
    return values


def frequencies_hz(eigenvalues):
    return sorted(math.sqrt(max(lam, 0.0)) / (2.0 * math.pi) for lam in eigenvalues)


def run_level(shape, verts, tris, edge, work):
    t0 = time.perf_counter()
    nodes, tets, volume = tetrahedralise(verts, tris, edge)
    nodes, elems = quadratic(nodes, tets)
    t_mesh = time.perf_counter() - t0
    os.makedirs(work, exist_ok=True)
    job = f"{shape}_h{edge:.4f}"
    write_deck(os.path.join(work, job + ".inp"), nodes, elems)
    t1 = time.perf_counter()
    env = dict(os.environ, OMP_NUM_THREADS=os.environ.get("OMP_NUM_THREADS", "1"))
    with open(os.path.join(work, job + ".log"), "w") as log:
        subprocess.run(["ccx", job], cwd=work, env=env, stdout=log, stderr=subprocess.STDOUT, check=True)
    t_ccx = time.perf_counter() - t1
    freqs = frequencies_hz(read_eigenvalues(os.path.join(work, job + ".dat")))
    if len(freqs) < MODES:
        sys.exit(f"{shape}: ccx returned {len(freqs)} eigenvalues, see {work}/{job}.log")
    return {
        "target_edge_m": edge,
        "tets": int(len(elems)),
        "nodes": int(len(nodes)),
        "dofs": int(3 * len(nodes)),
        "tet_volume_m3": volume,
        "tetgen_seconds": round(t_mesh, 3),
        "ccx_seconds": round(t_ccx, 3),
        "frequencies_hz": freqs,
    }


def relative_change(coarse, fine):
    return [abs(c - f) / f for c, f in zip(coarse[RIGID:MODES], fine[RIGID:MODES])]


def reference(shape, data, work, ladder, max_tets):
    verts, tris = read_obj(os.path.join(data, shape + ".obj"))
    levels = []
    for edge in ladder:
        estimate = 6.0 * math.sqrt(2.0) * levels[-1]["tet_volume_m3"] / edge**3 if levels else 0
        if levels and estimate > max_tets:
            print(f"{shape}: h = {edge} would be ~{estimate:.0f} tets, over --max-tets", file=sys.stderr)
            break
        level = run_level(shape, verts, tris, edge, work)
        levels.append(level)
        change = relative_change(levels[-2]["frequencies_hz"], level["frequencies_hz"]) if len(levels) > 1 else None
        worst = max(change) if change else float("nan")
        print(f"{shape}: h {edge} tets {level['tets']} ccx {level['ccx_seconds']:.1f} s "
              f"elastic {['%.4f' % f for f in level['frequencies_hz'][RIGID:]]} change {worst:.4%}",
              file=sys.stderr)
        if change and worst <= TOLERANCE:
            break
    fine = levels[-1]
    change = relative_change(levels[-2]["frequencies_hz"], fine["frequencies_hz"]) if len(levels) > 1 else []
    result = {
        "shape": shape,
        "mesh": shape + ".obj",
        "material": {"young_pa": YOUNG, "poisson": POISSON, "density_kg_m3": DENSITY},
        "solver": "tetgen (pq1.5/10, a = h^3/(6 sqrt 2)) + CalculiX ccx C3D10 *FREQUENCY, free-free",
        "rigid_modes": RIGID,
        "frequencies_hz": fine["frequencies_hz"],
        "elastic_frequencies_hz": fine["frequencies_hz"][RIGID:MODES],
        "convergence": {
            "tolerance": TOLERANCE,
            "max_relative_change": max(change) if change else None,
            "relative_change_per_elastic_mode": change,
            "converged": bool(change) and max(change) <= TOLERANCE,
        },
        "levels": levels,
    }
    with open(os.path.join(data, shape + ".json"), "w") as f:
        json.dump(result, f, indent=1)
        f.write("\n")
    return result


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("shapes", nargs="*")
    parser.add_argument("--data", default="tests/data/validation")
    parser.add_argument("--work", default="/tmp/acc/fem")
    parser.add_argument("--ladder", default=",".join(str(h) for h in DEFAULT_LADDER))
    parser.add_argument("--max-tets", type=int, default=400000)
    args = parser.parse_args()
    shapes = args.shapes or sorted(p[:-4] for p in os.listdir(args.data) if p.endswith(".obj"))
    ladder = [float(h) for h in args.ladder.split(",")]
    for shape in shapes:
        r = reference(shape, args.data, args.work, ladder, args.max_tets)
        c = r["convergence"]
        print(json.dumps({"shape": shape, "elastic_hz": r["elastic_frequencies_hz"],
                          "tets": r["levels"][-1]["tets"], "max_change": c["max_relative_change"],
                          "converged": c["converged"]}))


if __name__ == "__main__":
    main()
