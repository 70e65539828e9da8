#!/usr/bin/env python3
"""Where the connected components of remeshed objects come from: solid pieces or enclosed voids.

For each mesh of a `meshes` Parquet file (as `pipeline export FILE mesh_pg.meshes -o m.parquet`
writes it): the connected components by shared vertices (the `components` quality, trimesh's
`body_count`), and the sign of the volume each component's closed surface encloses. Marching
cubes winds the boundary of the occupied region outward, so a solid piece encloses a positive
volume and the inner surface of an enclosed void a negative one; every closed surface separates
one solid piece from one empty region, so solids + voids = components, which the script checks.
(The `components` stage writes the same split as its `solids` and `voids` columns.)

    python3 tools/voids.py meshes.parquet [more.parquet ...]

Prints one JSON line of per-object means per file. Needs numpy, pyarrow and scipy.

An earlier version counted voids on the voxel grid (6-connected empty regions away from the
border) and pieces with 26-connectivity; those do not add up to the mesh's components
(marching cubes joins voxels that share only an edge, but not only a corner), which is why it
counts on the meshes now.
"""
import json
import sys

import numpy as np
import pyarrow.parquet as pq
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components


def meshes(path):
    t = pq.read_table(path)
    for v, f in zip(t.column("vertices").to_pylist(), t.column("faces").to_pylist()):
        yield np.asarray(v, dtype=np.float64).reshape(-1, 3), np.asarray(f, dtype=np.int64).reshape(-1, 3)


def split(vertices, faces):
    """(components, solids, voids, volume of each solid, volume of each void)."""
    if len(faces) == 0:
        return 0, 0, 0, [], []
    n = len(vertices)
    rows = np.concatenate([faces[:, 0], faces[:, 1]])
    cols = np.concatenate([faces[:, 1], faces[:, 2]])
    graph = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    used = np.unique(faces)
    comps = np.unique(label[used])
    center = (vertices.min(axis=0) + vertices.max(axis=0)) / 2
    a, b, c = (vertices[faces[:, k]] - center for k in range(3))
    signed = np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0
    volume = np.bincount(label[faces[:, 0]], weights=signed, minlength=n)[comps]
    solids = volume[volume >= 0]
    voids = volume[volume < 0]
    return len(comps), len(solids), len(voids), solids, voids


def stats(path):
    rows = [split(v, f) for v, f in meshes(path)]
    for k, (c, s, v, _, _) in enumerate(rows):
        assert s + v == c, f"object {k}: {s} solids + {v} voids != {c} components"
    mean = lambda x: round(float(np.mean(x)), 2) if len(x) else 0.0
    void_volumes = np.concatenate([r[4] for r in rows]) if rows else np.zeros(0)
    return {
        "objects": len(rows),
        "components": mean([r[0] for r in rows]),
        "solids": mean([r[1] for r in rows]),
        "voids": mean([r[2] for r in rows]),
        "objects_with_voids": int(sum(r[2] > 0 for r in rows)),
        "median_void_volume": round(float(np.median(-void_volumes)), 4) if len(void_volumes) else None,
    }


if __name__ == "__main__":
    for p in sys.argv[1:]:
        print(json.dumps({"file": p, **stats(p)}))
