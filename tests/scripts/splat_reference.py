#!/usr/bin/env python3
"""An independent numpy implementation of the standard 3DGS forward pass, for checking the
Rust splat rasterizer (pienerf_runtime::render::splat) at rest.

    splat_reference.py SCENE.ply CAMERA.json OUT.npy

SCENE.ply: Inria layout (binary little-endian or ascii vertex element with x y z f_dc_0..2
f_rest_* opacity scale_0..2 rot_0..3). CAMERA.json: {"position": [3], "rotation": 3x3
camera-to-world rows (columns right, up, back: OpenGL), "fov_x": radians, "width", "height",
"background": [3]}. OUT.npy: float32 [H, W, 3].

Conventions (the same as the Rust module's documentation):
- camera space v = R^T (p - o), depth t = -v_z, splats with t < 0.01 dropped;
  u = W/2 + f v_x / t, w = H/2 - f v_y / t, pixel (i, j) centre at (i + 0.5, j + 0.5),
  f = W / (2 tan(fov_x / 2));
- Sigma = R S S^T R^T (normalised quaternion w x y z, S = diag(exp(scale)));
  Sigma2 = J W Sigma W^T J^T + 0.3 I, J = [[f/t, 0, f v_x/t^2], [0, -f/t, -f v_y/t^2]] with
  v_x/t, v_y/t clamped to 1.3 half fields of view (W/2f, H/2f) in J only;
- a splat covers the pixels with q = d^T Sigma2^-1 d <= 9;
  alpha = min(0.99, sigmoid(opacity) exp(-q/2)), skipped below 1/255;
- sorted by t (stable: ties by index), composited front to back, C += T alpha c,
  T *= 1 - alpha; a pixel stops after the splat that brings T below 1e-4;
  pixel = C + T background;
- colour: max(0, 0.5 + sum_k sh_k Y_k(d)), d = unit(p - o), Inria's real SH (degree <= 3),
  f_rest channel-major.
The 16x16 tiles below only bound the work; the result does not depend on them.
"""
import json
import sys

import numpy as np

C0 = 0.28209479177387814
C1 = 0.4886025119029199
C2 = [1.0925484305920792, -1.0925484305920792, 0.31539156525252005,
      -1.0925484305920792, 0.5462742152960396]
C3 = [-0.5900435899266435, 2.890611442640554, -0.4570457994644658, 0.3731763325901154,
      -0.4570457994644658, 1.445305721320277, -0.5900435899266435]
TYPES = {"float": "f4", "float32": "f4", "double": "f8", "float64": "f8", "uchar": "u1",
         "uint8": "u1", "char": "i1", "int8": "i1", "short": "i2", "int16": "i2",
         "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4",
         "uint32": "u4"}
TILE = 16


def read_ply(path):
    """The vertex element's scalar properties as a dict of float64 arrays."""
    with open(path, "rb") as fh:
        data = fh.read()
    end = data.index(b"end_header") + len(b"end_header")
    end = data.index(b"\n", end) + 1
    header = data[:end].decode("ascii").splitlines()
    fmt, count, props, current = None, 0, [], None
    for line in header:
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "format":
            fmt = parts[1]
        elif parts[0] == "element":
            current = parts[1]
            if current == "vertex":
                count = int(parts[2])
        elif parts[0] == "property" and current == "vertex":
            props.append((parts[-1], TYPES[parts[1]]))
    if fmt == "ascii":
        rows = np.array(data[end:].split()[: count * len(props)], dtype=np.float64)
        table = rows.reshape(count, len(props))
        return {name: table[:, i] for i, (name, _) in enumerate(props)}
    order = "<" if fmt == "binary_little_endian" else ">"
    dtype = np.dtype([(name, order + t) for name, t in props])
    arr = np.frombuffer(data, dtype=dtype, count=count, offset=end)
    return {name: arr[name].astype(np.float64) for name, _ in props}


def sh_colour(sh, d, degree):
    """sh: [n, 16, 3], d: [n, 3] unit directions."""
    x, y, z = d[:, 0:1], d[:, 1:2], d[:, 2:3]
    c = C0 * sh[:, 0]
    if degree >= 1:
        c = c - C1 * y * sh[:, 1] + C1 * z * sh[:, 2] - C1 * x * sh[:, 3]
    if degree >= 2:
        xx, yy, zz = x * x, y * y, z * z
        c = (c + C2[0] * x * y * sh[:, 4] + C2[1] * y * z * sh[:, 5]
             + C2[2] * (2 * zz - xx - yy) * sh[:, 6] + C2[3] * x * z * sh[:, 7]
             + C2[4] * (xx - yy) * sh[:, 8])
        if degree >= 3:
            c = (c + C3[0] * y * (3 * xx - yy) * sh[:, 9] + C3[1] * x * y * z * sh[:, 10]
                 + C3[2] * y * (4 * zz - xx - yy) * sh[:, 11]
                 + C3[3] * z * (2 * zz - 3 * xx - 3 * yy) * sh[:, 12]
                 + C3[4] * x * (4 * zz - xx - yy) * sh[:, 13]
                 + C3[5] * z * (xx - yy) * sh[:, 14] + C3[6] * x * (xx - 3 * yy) * sh[:, 15])
    return np.maximum(c + 0.5, 0.0)


def splats(v):
    """Centres, covariances, opacities, SH [n, 16, 3] and the SH degree."""
    pos = np.stack([v["x"], v["y"], v["z"]], axis=1)
    q = np.stack([v[f"rot_{i}"] for i in range(4)], axis=1)
    w, x, y, z = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    rot = np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], 1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], 1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], 1),
    ], axis=1)
    var = np.exp(2 * np.stack([v[f"scale_{i}"] for i in range(3)], axis=1))
    cov = np.einsum("nik,nk,njk->nij", rot, var, rot)
    opacity = 1 / (1 + np.exp(-v["opacity"]))
    rest = sum(1 for k in v if k.startswith("f_rest_"))
    per = rest // 3
    degree = {0: 0, 3: 1, 8: 2, 15: 3}[per]
    sh = np.zeros((len(pos), 16, 3))
    sh[:, 0] = np.stack([v[f"f_dc_{c}"] for c in range(3)], axis=1)
    for c in range(3):
        for k in range(per):
            sh[:, k + 1, c] = v[f"f_rest_{c * per + k}"]
    return pos, cov, opacity, sh, degree


def project(pos, cov, cam):
    """Pixel centres, conics (a, b, c), depths and the kept mask."""
    o = np.array(cam["position"])
    r = np.array(cam["rotation"])
    width, height = cam["width"], cam["height"]
    f = width / (2 * np.tan(cam["fov_x"] / 2))
    v = (pos - o) @ r  # rows: R^T (p - o)
    t = -v[:, 2]
    keep = t >= 0.01
    ts = np.where(keep, t, 1.0)
    jac = np.zeros((len(pos), 2, 3))
    jac[:, 0, 0] = f / ts
    # The Jacobian at the view direction clamped to 1.3 half fields of view (as 3DGS does).
    vx = np.clip(v[:, 0] / ts, -1.3 * width / (2 * f), 1.3 * width / (2 * f)) * ts
    vy = np.clip(v[:, 1] / ts, -1.3 * height / (2 * f), 1.3 * height / (2 * f)) * ts
    jac[:, 0, 2] = f * vx / ts**2
    jac[:, 1, 1] = -f / ts
    jac[:, 1, 2] = -f * vy / ts**2
    m = jac @ r.T[None]  # J W, W = R^T
    s2 = m @ cov @ np.transpose(m, (0, 2, 1))
    a, b, c = s2[:, 0, 0] + 0.3, s2[:, 0, 1], s2[:, 1, 1] + 0.3
    det = a * c - b * b
    mean = np.stack([width / 2 + f * v[:, 0] / ts, height / 2 - f * v[:, 1] / ts], axis=1)
    conic = np.stack([c / det, -b / det, a / det], axis=1)
    ext = 3 * np.sqrt(np.stack([a, c], axis=1))
    return mean, conic, t, ext, keep & (det > 0)


def composite(mean, conic, depth, ext, keep, opacity, colour, cam):
    width, height = cam["width"], cam["height"]
    bg = np.array(cam["background"])
    image = np.zeros((height, width, 3))
    tx0 = np.floor((mean[:, 0] - ext[:, 0]) / TILE).astype(int)
    tx1 = np.floor((mean[:, 0] + ext[:, 0]) / TILE).astype(int)
    ty0 = np.floor((mean[:, 1] - ext[:, 1]) / TILE).astype(int)
    ty1 = np.floor((mean[:, 1] + ext[:, 1]) / TILE).astype(int)
    order = np.lexsort((np.arange(len(depth)), depth))
    for ty in range(0, (height + TILE - 1) // TILE):
        for tx in range(0, (width + TILE - 1) // TILE):
            sel = order[keep[order] & (tx0[order] <= tx) & (tx1[order] >= tx)
                        & (ty0[order] <= ty) & (ty1[order] >= ty)]
            xs = np.arange(tx * TILE, min(width, (tx + 1) * TILE))
            ys = np.arange(ty * TILE, min(height, (ty + 1) * TILE))
            px, py = np.meshgrid(xs + 0.5, ys + 0.5)
            px, py = px.ravel(), py.ravel()
            if len(sel) == 0:
                image[ys[0]:ys[-1] + 1, xs[0]:xs[-1] + 1] = bg
                continue
            dx = px[None] - mean[sel, 0:1]
            dy = py[None] - mean[sel, 1:2]
            q = (conic[sel, 0:1] * dx * dx + 2 * conic[sel, 1:2] * dx * dy
                 + conic[sel, 2:3] * dy * dy)
            alpha = np.minimum(0.99, opacity[sel, None] * np.exp(-0.5 * q))
            alpha[(q > 9) | (alpha < 1 / 255)] = 0
            trans = np.cumprod(1 - alpha, axis=0)
            before = np.vstack([np.ones((1, len(px))), trans[:-1]])
            counted = before >= 1e-4
            weight = np.where(counted, alpha * before, 0)
            final = np.where(counted, 1 - alpha, 1).prod(axis=0)
            rgb = weight.T @ colour[sel] + final[:, None] * bg[None]
            image[ys[0]:ys[-1] + 1, xs[0]:xs[-1] + 1] = rgb.reshape(len(ys), len(xs), 3)
    return image


def main():
    scene, camera, out = sys.argv[1:4]
    cam = json.load(open(camera))
    pos, cov, opacity, sh, degree = splats(read_ply(scene))
    mean, conic, depth, ext, keep = project(pos, cov, cam)
    d = pos - np.array(cam["position"])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    colour = sh_colour(sh, d, degree)
    image = composite(mean, conic, depth, ext, keep, opacity, colour, cam)
    np.save(out, image.astype(np.float32))


if __name__ == "__main__":
    main()
