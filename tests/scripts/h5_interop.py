#!/usr/bin/env python3
"""HDF5 interop with the reference library: h5py (linked to libhdf5) reads what pienerf writes,
and writes files that pienerf must read.

    h5_interop.py dump FILE OUT.json
        Every group, dataset and attribute of FILE as JSON. Dataset values are exact: floats as
        the hex of their IEEE-754 bits (as float64), integers as integers. Each dataset also
        records its dtype, shape, chunking, filters and its object address (hard links share
        one address).

    h5_interop.py rewrite SRC DST
        Copies SRC into a new file written by h5py the way an outside tool would: libver
        'latest', gzip + shuffle on every dataset of 1000+ elements, integers widened to int64
        (numpy's default), strings as h5py str attributes. Hard links are not kept.

    h5_interop.py grid DST
        A radiance grid written from scratch with numpy's defaults (float64 arrays, a float64
        list as bbox attributes, no 'format' attribute); its values are a fixed formula that the
        Rust test recomputes.

Used by tests/tests/integration/h5_interop.rs; run with Debian's /usr/bin/python3 (python3-h5py).
"""
import json
import struct
import sys

import h5py
import numpy as np


def exact(values):
    a = np.asarray(values)
    if a.dtype.kind == "f":
        return [struct.pack("<d", float(v)).hex() for v in a.astype(np.float64).ravel()]
    if a.dtype.kind in "iub":
        return [int(v) for v in a.ravel()]
    raise ValueError(f"unsupported dtype {a.dtype}")


def attr_value(v):
    if isinstance(v, bytes):
        return {"kind": "bytes", "value": v.decode()}
    if isinstance(v, str):
        return {"kind": "str", "value": v}
    a = np.asarray(v)
    return {"kind": a.dtype.str, "shape": list(a.shape), "value": exact(a)}


def dump(path, out):
    result = {"groups": {}, "datasets": {}}
    with h5py.File(path, "r") as f:
        def visit(name, obj):
            key = "/" + name if name else "/"
            attrs = {k: attr_value(obj.attrs[k]) for k in obj.attrs}
            if isinstance(obj, h5py.Dataset):
                result["datasets"][key] = {
                    "dtype": obj.dtype.str,
                    "shape": list(obj.shape),
                    "chunks": list(obj.chunks) if obj.chunks else None,
                    "compression": obj.compression,
                    "shuffle": bool(obj.shuffle),
                    "address": h5py.h5o.get_info(obj.id).addr,
                    "values": exact(obj[()]),
                    "attrs": attrs,
                }
            else:
                result["groups"][key] = {"attrs": attrs}
        visit("", f)
        # visititems reports an object once; walk every link so hard-linked names appear too.
        def walk(group, prefix):
            for name in group:
                obj = group[name]
                full = f"{prefix}/{name}" if prefix else name
                visit(full, obj)
                if isinstance(obj, h5py.Group):
                    walk(obj, full)
        walk(f, "")
    with open(out, "w") as o:
        json.dump(result, o)


def rewrite(src, dst):
    with h5py.File(src, "r") as s, h5py.File(dst, "w", libver="latest") as d:
        def copy_attrs(a, b):
            for k in a.attrs:
                v = a.attrs[k]
                if isinstance(v, bytes):
                    v = v.decode()
                if isinstance(v, np.ndarray) and v.dtype.kind in "iu":
                    v = v.astype(np.int64)
                elif isinstance(v, (np.integer,)):
                    v = np.int64(v)
                b.attrs[k] = v

        def copy(a, b):
            copy_attrs(a, b)
            for name in a:
                obj = a[name]
                if isinstance(obj, h5py.Group):
                    copy(obj, b.create_group(name))
                    continue
                data = obj[()]
                if data.dtype.kind in "iu":
                    data = data.astype(np.int64)
                kw = {}
                if data.size >= 1000:
                    kw = {"compression": "gzip", "shuffle": True}
                ds = b.create_dataset(name, data=data, **kw)
                copy_attrs(obj, ds)

        copy(s, d)


def grid(dst):
    nz, ny, nx = 4, 5, 6
    z, y, x = np.meshgrid(np.arange(nz), np.arange(ny), np.arange(nx), indexing="ij")
    density = 0.25 * x + 0.5 * y + z  # float64, numpy's default
    rgb = np.stack([x / nx, y / ny, z / nz], axis=-1)
    with h5py.File(dst, "w") as f:
        f["density"] = density
        f["rgb"] = rgb
        f.attrs["bbox_min"] = [-1.0, -0.5, 0.0]
        f.attrs["bbox_max"] = [1.0, 0.5, 0.75]


if __name__ == "__main__":
    cmd = sys.argv[1]
    if cmd == "dump":
        dump(sys.argv[2], sys.argv[3])
    elif cmd == "rewrite":
        rewrite(sys.argv[2], sys.argv[3])
    elif cmd == "grid":
        grid(sys.argv[2])
    else:
        sys.exit(f"unknown command {cmd}")
