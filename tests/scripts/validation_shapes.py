#!/usr/bin/env python3
"""Makes the accuracy validation set (issue 17): closed meshes with thin and narrow parts.

    python3 tests/scripts/validation_shapes.py [OUT_DIR]    (default tests/data/validation)

Every shape is built by CSG with manifold3d (deterministic: fixed primitives and segment counts,
no randomness), translated so its bounding box starts at the origin and scaled uniformly so the
longest bounding-box edge is 1 m, and written as a Wavefront OBJ (vertices and triangles only).
Units: metres. Each mesh stays under ~5k triangles.

Shapes:
  quadruped  box torso, four thin cylindrical legs, a neck and a head (thin limbs)
  dumbbell   two spheres joined by a narrow cylindrical neck
  mug        a solid cylinder with a torus handle
  plate      a thin rectangular plate, thickness 4% of its length
  ring       a torus (tube radius 1/8 of the outer diameter)
  eared      a sphere with a thin elliptical ear-like flap
"""
import os
import sys

import manifold3d as mf
import numpy as np

SEGMENTS = 32


def sphere(r, center=(0.0, 0.0, 0.0)):
    return mf.Manifold.sphere(r, SEGMENTS).translate(center)


def cylinder_z(h, r, center=(0.0, 0.0, 0.0)):
    """A cylinder of height h along z, centred on `center`."""
    return mf.Manifold.cylinder(h, r, r, SEGMENTS, True).translate(center)


def box(size, center=(0.0, 0.0, 0.0)):
    return mf.Manifold.cube(size, True).translate(center)


def torus(major, minor, segments=SEGMENTS):
    """A torus around z: tube radius `minor` at distance `major` from the axis."""
    section = mf.CrossSection.circle(minor, segments // 2).translate((major, 0.0))
    return mf.Manifold.revolve(section, segments)


def quadruped():
    torso = box((0.60, 0.24, 0.20), (0.0, 0.0, 0.40))
    legs = [
        cylinder_z(0.36, 0.035, (sx * 0.24, sy * 0.08, 0.20))
        for sx in (-1.0, 1.0)
        for sy in (-1.0, 1.0)
    ]
    neck = cylinder_z(0.20, 0.05, (0.0, 0.0, 0.0)).rotate((0.0, 50.0, 0.0)).translate((0.35, 0.0, 0.53))
    head = sphere(0.09, (0.42, 0.0, 0.62))
    return mf.Manifold.batch_boolean([torso, *legs, neck, head], mf.OpType.Add)


def dumbbell():
    left = sphere(0.22, (-0.28, 0.0, 0.0))
    right = sphere(0.22, (0.28, 0.0, 0.0))
    neck = cylinder_z(0.40, 0.05).rotate((0.0, 90.0, 0.0))
    return left + right + neck


def mug():
    body = cylinder_z(0.60, 0.25, (0.0, 0.0, 0.30))
    handle = torus(0.16, 0.035).rotate((90.0, 0.0, 0.0)).translate((0.25, 0.0, 0.30))
    return body + handle


def plate():
    return box((1.0, 0.6, 0.04))


def ring():
    return torus(0.375, 0.125, 48)


def eared():
    head = sphere(0.30)
    flap = sphere(0.5, (0.0, 0.0, 0.0)).scale((0.36, 0.06, 0.5)).translate((0.18, 0.0, 0.40))
    return head + flap.rotate((0.0, 25.0, 0.0))


SHAPES = {
    "quadruped": quadruped,
    "dumbbell": dumbbell,
    "mug": mug,
    "plate": plate,
    "ring": ring,
    "eared": eared,
}


def normalised(manifold):
    """Vertices (n, 3) and triangles (m, 3): bounding box from the origin, longest edge 1 m."""
    mesh = manifold.to_mesh()
    verts = np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3]
    tris = np.asarray(mesh.tri_verts, dtype=np.int64)
    lo, hi = verts.min(axis=0), verts.max(axis=0)
    return (verts - lo) / float((hi - lo).max()), tris


def write_obj(path, verts, tris):
    with open(path, "w") as f:
        f.write(f"# pienerf validation shape {os.path.basename(path)}: {len(tris)} triangles, metres\n")
        for v in verts:
            f.write(f"v {v[0]:.9f} {v[1]:.9f} {v[2]:.9f}\n")
        for t in tris:
            f.write(f"f {t[0] + 1} {t[1] + 1} {t[2] + 1}\n")


def main():
    out = sys.argv[1] if len(sys.argv) > 1 else "tests/data/validation"
    os.makedirs(out, exist_ok=True)
    for name, make in SHAPES.items():
        solid = make()
        if solid.status() != mf.Error.NoError or solid.genus() < 0:
            sys.exit(f"{name}: CSG failed ({solid.status()})")
        verts, tris = normalised(solid)
        if len(tris) > 6000:
            sys.exit(f"{name}: {len(tris)} triangles, over the budget")
        write_obj(os.path.join(out, f"{name}.obj"), verts, tris)
        print(f"{name}: {len(verts)} vertices, {len(tris)} triangles, genus {solid.genus()}, "
              f"volume {solid.volume() / float((np.ptp(solid.to_mesh().vert_properties, axis=0)[:3]).max()) ** 3:.5f} m^3")


if __name__ == "__main__":
    main()
