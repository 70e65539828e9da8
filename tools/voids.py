#!/usr/bin/env python3
"""Where the connected components of voxel objects come from.

For each object of a `voxels` Parquet file (densities thresholded at 0.5, or occupancy bits):
the 26-connected pieces of the occupied voxels, how many of them are one or two voxels, and the
enclosed voids (6-connected empty regions that do not reach the grid's border). Marching cubes
gives every enclosed void its own inner surface, and the `components` quality counts each one.

    python3 tools/voids.py samples.parquet [more.parquet ...]

Prints one JSON line of per-object means per file. Needs numpy, pyarrow and scipy.
"""
import json
import sys

import numpy as np
import pyarrow.parquet as pq
from scipy import ndimage


def grids(path):
    t = pq.read_table(path)
    n = int(t.schema.metadata[b"resolution"])
    if "density" in t.column_names:
        for v in t.column("density").to_pylist():
            yield np.asarray(v, dtype=np.float32).reshape(n, n, n) >= 0.5
    else:
        for b in t.column("occupancy").to_pylist():
            bits = np.unpackbits(np.frombuffer(b, dtype=np.uint8), bitorder="little")
            yield bits[: n**3].reshape(n, n, n).astype(bool)


def enclosed_voids(solid):
    empty, count = ndimage.label(~solid)
    faces = [empty[0], empty[-1], empty[:, 0], empty[:, -1], empty[:, :, 0], empty[:, :, -1]]
    outside = set(np.unique(np.concatenate([f.ravel() for f in faces]))) - {0}
    return count - len(outside)


def stats(path):
    pieces, specks, voids = [], [], []
    for g in grids(path):
        labels, k = ndimage.label(g, structure=np.ones((3, 3, 3)))
        sizes = np.bincount(labels.ravel())[1:]
        pieces.append(k)
        specks.append(int((sizes <= 2).sum()))
        voids.append(enclosed_voids(g))
    mean = lambda x: round(float(np.mean(x)), 2)
    return {
        "objects": len(pieces),
        "pieces_26": mean(pieces),
        "pieces_of_1_or_2_voxels": mean(specks),
        "enclosed_voids": mean(voids),
    }


if __name__ == "__main__":
    for p in sys.argv[1:]:
        print(json.dumps({"file": p, **stats(p)}))
