#!/usr/bin/env python3
"""The Python peer of `pipeline exec remesh` + `pipeline exec components` with its own I/O, for
tools/bench_handoff.py:

    python3 tools/peer_remesh_components.py VOXELS.parquet OUT_DIR

Reads the voxels table with pyarrow (bit-packed occupancy, resolution in the metadata), runs
scikit-image's Lewiner marching cubes on each grid padded by one layer of zeros at level 0.5 and
trimesh's Laplacian smoothing (lamb 0.5, 3 iterations, volume constraint) — the recipe of the
`remesh` kind — writes OUT_DIR/meshes.parquet (our meshes layout) with pyarrow and zstd, reads it
back with pyarrow, counts trimesh's `body_count` per mesh and writes OUT_DIR/scores.parquet (id,
score, components) with zstd. Single process, as a Python pipeline of two scripts would be.
Prints the seconds of each phase as JSON.
"""

import json
import pathlib
import sys
import time

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import skimage.measure as skm
import trimesh
import trimesh.smoothing


def triples(arrays, ty):
    flat = np.concatenate([a.reshape(-1) for a in arrays]) if arrays else np.zeros(0, ty.to_pandas_dtype())
    lengths = np.array([len(a) for a in arrays], dtype=np.int32)
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int32)
    inner = pa.FixedSizeListArray.from_arrays(pa.array(flat, ty), 3)
    return pa.ListArray.from_arrays(pa.array(offsets), inner)


def main():
    src, out = sys.argv[1], pathlib.Path(sys.argv[2])
    out.mkdir(parents=True, exist_ok=True)
    times = {}

    t = time.perf_counter()
    voxels = pq.read_table(src)
    n = int(voxels.schema.metadata[b"resolution"])
    ids = voxels.column("id").to_numpy()
    packed = np.frombuffer(voxels.column("occupancy").combine_chunks().buffers()[1], dtype=np.uint8)
    grids = np.unpackbits(packed.reshape(len(ids), -1), axis=1, bitorder="little")[:, : n**3]
    times["read_voxels"] = time.perf_counter() - t

    t = time.perf_counter()
    verts_all, faces_all = [], []
    for g in grids:
        v = np.pad(g.reshape(n, n, n).transpose(2, 1, 0).astype(np.float32), 1)  # [x, y, z]
        if v.max() <= 0.5:
            verts_all.append(np.zeros((0, 3), np.float32))
            faces_all.append(np.zeros((0, 3), np.uint32))
            continue
        verts, faces, _, _ = skm.marching_cubes(v, 0.5, method="lewiner")
        m = trimesh.Trimesh(verts, faces, process=False)
        trimesh.smoothing.filter_laplacian(m, lamb=0.5, iterations=3, volume_constraint=True)
        verts_all.append((np.asarray(m.vertices) - 1.0).astype(np.float32))  # back to grid units
        faces_all.append(np.asarray(m.faces).astype(np.uint32))
    times["remesh_kernels"] = time.perf_counter() - t

    t = time.perf_counter()
    meshes = pa.table(
        {
            "id": pa.array(ids, pa.uint32()),
            "vertices": triples(verts_all, pa.float32()),
            "faces": triples(faces_all, pa.uint32()),
        }
    )
    pq.write_table(meshes, out / "meshes.parquet", compression="zstd")
    times["write_meshes"] = time.perf_counter() - t

    t = time.perf_counter()
    back = pq.read_table(out / "meshes.parquet")
    ids = back.column("id").to_numpy()
    vcol = back.column("vertices").combine_chunks()
    fcol = back.column("faces").combine_chunks()
    voff, foff = vcol.offsets.to_numpy(), fcol.offsets.to_numpy()
    vflat = vcol.values.values.to_numpy().reshape(-1, 3)
    fflat = fcol.values.values.to_numpy().reshape(-1, 3)
    times["read_meshes"] = time.perf_counter() - t

    t = time.perf_counter()
    counts = []
    for i in range(len(ids)):
        f = fflat[foff[i] : foff[i + 1]]
        if len(f) == 0:
            counts.append(0)
            continue
        m = trimesh.Trimesh(vflat[voff[i] : voff[i + 1]], f, process=False)
        counts.append(int(m.body_count))
    times["components_kernels"] = time.perf_counter() - t

    t = time.perf_counter()
    scores = pa.table(
        {
            "id": pa.array(ids, pa.uint32()),
            "score": pa.array(np.array(counts, np.float64)),
            "components": pa.array(np.array(counts, np.uint32)),
        }
    )
    pq.write_table(scores, out / "scores.parquet", compression="zstd")
    times["write_scores"] = time.perf_counter() - t
    print(json.dumps(times))


if __name__ == "__main__":
    main()
