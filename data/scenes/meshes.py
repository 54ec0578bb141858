#!/usr/bin/env python3
"""Writes the demo scenes' closed meshes (OBJ, metres): a box, a ball and a thin sheet.

Usage: meshes.py OUT_DIR
  box.obj         0.3 m cube centred at the origin
  ball.obj        icosphere of radius 0.15 m (3 subdivisions), centred at the origin
  sheet.obj       1 m x 1 m x 0.02 m plate in the x-z plane (thickness along y), centred at
                  (0, 0.8, 0): where the cloth demo hangs it (a pinned model stays in place)
  post_soft.obj   0.16 m x 0.8 m x 0.16 m upright bar standing on y = 0 at x = -0.3
  post_stiff.obj  the same bar at x = +0.3
"""
import sys
from pathlib import Path


def write_obj(path, verts, faces):
    with open(path, "w") as f:
        for v in verts:
            f.write("v %.6f %.6f %.6f\n" % tuple(v))
        for a, b, c in faces:
            f.write("f %d %d %d\n" % (a + 1, b + 1, c + 1))


def cuboid(hx, hy, hz, c=(0.0, 0.0, 0.0)):
    verts = [(c[0] + sx * hx, c[1] + sy * hy, c[2] + sz * hz)
             for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]
    idx = lambda sx, sy, sz: (sx > 0) * 4 + (sy > 0) * 2 + (sz > 0)
    quads = [
        ((-1, -1, -1), (-1, -1, 1), (-1, 1, 1), (-1, 1, -1)),  # -x
        ((1, -1, -1), (1, 1, -1), (1, 1, 1), (1, -1, 1)),  # +x
        ((-1, -1, -1), (1, -1, -1), (1, -1, 1), (-1, -1, 1)),  # -y
        ((-1, 1, -1), (-1, 1, 1), (1, 1, 1), (1, 1, -1)),  # +y
        ((-1, -1, -1), (-1, 1, -1), (1, 1, -1), (1, -1, -1)),  # -z
        ((-1, -1, 1), (1, -1, 1), (1, 1, 1), (-1, 1, 1)),  # +z
    ]
    faces = []
    for q in quads:
        a, b, c, d = (idx(*p) for p in q)
        faces += [(a, b, c), (a, c, d)]
    return verts, faces


def icosphere(radius, levels):
    t = (1 + 5 ** 0.5) / 2
    verts = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t),
             (0, -1, -t), (0, 1, -t), (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]
    faces = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4),
             (11, 10, 2), (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8),
             (3, 8, 9), (4, 9, 5), (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    norm = lambda v: tuple(x / sum(y * y for y in v) ** 0.5 for x in v)
    verts = [norm(v) for v in verts]
    for _ in range(levels):
        cache, nf = {}, []

        def mid(a, b):
            key = (min(a, b), max(a, b))
            if key not in cache:
                verts.append(norm(tuple((verts[a][i] + verts[b][i]) / 2 for i in range(3))))
                cache[key] = len(verts) - 1
            return cache[key]

        for a, b, c in faces:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            nf += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        faces = nf
    return [tuple(radius * x for x in v) for v in verts], faces


def main():
    out = Path(sys.argv[1])
    out.mkdir(parents=True, exist_ok=True)
    write_obj(out / "box.obj", *cuboid(0.15, 0.15, 0.15))
    write_obj(out / "ball.obj", *icosphere(0.15, 3))
    write_obj(out / "sheet.obj", *cuboid(0.5, 0.01, 0.5, (0.0, 0.8, 0.0)))
    write_obj(out / "post_soft.obj", *cuboid(0.08, 0.4, 0.08, (-0.3, 0.4, 0.0)))
    write_obj(out / "post_stiff.obj", *cuboid(0.08, 0.4, 0.08, (0.3, 0.4, 0.0)))


if __name__ == "__main__":
    main()
