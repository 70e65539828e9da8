#!/usr/bin/env python3
"""Stage hand-offs side by side in one run: `pipeline exec remesh` then `pipeline exec components`
on random 32³ volumes against the same two stages in Python (tools/peer_remesh_components.py:
scikit-image marching cubes, trimesh smoothing and body count, pyarrow reading and writing the
same tables with zstd); write + read MB/s of the voxels, meshes and scores tables through our
reader/writer (examples/bench_io.rs) and through pyarrow on the same files; peak resident memory
(/usr/bin/time -v) of `exec remesh` on COUNT and on 10 x COUNT objects.

    python3 tools/bench_handoff.py --pipeline target/release/pipeline \\
        --bench-io target/release/examples/bench_io [--count 567] [--noise DENSITY]
    python3 tools/bench_handoff.py --record     # builds both (dev profile at opt-level 3) and
                                               # keeps the JSON under docs/bench/ (bench_record.py)

Volumes: random objects of the CSG prior at 32³ (`pipeline exec csg_prior --set count=COUNT`,
the volumes of the README's remesh benchmark), or with `--noise DENSITY` voxels occupied
independently with that probability (numpy, seeded, written by pyarrow). The same voxels file
goes to both sides. Prints one JSON object; the load average is part of it because the machine
may be shared. Needs pyarrow, numpy, scikit-image and trimesh.
"""

import argparse
import datetime
import io
import json
import os
import pathlib
import re
import subprocess
import sys
import tempfile
import time

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

N = 32
HERE = pathlib.Path(__file__).resolve().parent


def write_volumes(path, count, density, seed):
    rng = np.random.default_rng(seed)
    occ = rng.random((count, N**3)) < density  # index x + n*(y + n*z), x fastest
    packed = np.packbits(occ, axis=1, bitorder="little")
    col = pa.FixedSizeBinaryArray.from_buffers(
        pa.binary(N**3 // 8), count, [None, pa.py_buffer(packed.tobytes())]
    )
    table = pa.table({"id": pa.array(np.arange(count, dtype=np.uint32)), "occupancy": col})
    table = table.replace_schema_metadata({"resolution": str(N)})
    pq.write_table(table, path, compression="zstd")


def timed(cmd, env=None):
    """Wall seconds, peak RSS in MB (from /usr/bin/time -v), user+sys CPU seconds."""
    t = time.perf_counter()
    r = subprocess.run(["/usr/bin/time", "-v", *cmd], capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t
    if r.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed:\n{r.stdout}\n{r.stderr}")
    rss = int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", r.stderr).group(1)) / 1024
    user = float(re.search(r"User time \(seconds\): ([\d.]+)", r.stderr).group(1))
    system = float(re.search(r"System time \(seconds\): ([\d.]+)", r.stderr).group(1))
    return {"wall_s": wall, "peak_rss_mb": rss, "cpu_s": user + system, "stdout": r.stdout}


def pyarrow_io(path, runs=5):
    """Best of `runs`: pyarrow reading the file into a table, and writing that table (zstd)."""
    data = pathlib.Path(path).read_bytes()
    read = write = float("inf")
    table = None
    for _ in range(runs):
        t = time.perf_counter()
        table = pq.read_table(io.BytesIO(data))
        read = min(read, time.perf_counter() - t)
    for _ in range(runs):
        sink = io.BytesIO()
        t = time.perf_counter()
        pq.write_table(table, sink, compression="zstd")
        write = min(write, time.perf_counter() - t)
    # pyarrow reading the file it wrote itself (its own encodings: dictionaries, plain floats).
    own = sink.getvalue()
    read_own = float("inf")
    for _ in range(runs):
        t = time.perf_counter()
        pq.read_table(io.BytesIO(own))
        read_own = min(read_own, time.perf_counter() - t)
    return {"read_s": read, "read_own_s": read_own, "write_s": write, "file_mb": len(own) / 1e6}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--pipeline")
    ap.add_argument("--bench-io")
    ap.add_argument("--record", action="store_true", help="build both binaries (dev profile, opt-level 3) and keep the JSON under docs/bench/")
    ap.add_argument("--count", type=int, default=567)
    ap.add_argument("--noise", type=float, default=None, metavar="DENSITY")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--python", default=sys.executable)
    args = ap.parse_args()
    build_cmd = None
    if args.record:
        build_cmd = ["cargo", "build", "--workspace", "--features", "test-stages", "--bin", "pipeline", "--example", "bench_io"]
        subprocess.run(build_cmd, cwd=HERE.parent, env={**os.environ, "CARGO_PROFILE_DEV_OPT_LEVEL": "3"}, check=True)
        target = pathlib.Path(os.environ.get("CARGO_TARGET_DIR", HERE.parent / "target"))
        args.pipeline = str(target / "debug" / "pipeline")
        args.bench_io = str(target / "debug" / "examples" / "bench_io")
    elif not (args.pipeline and args.bench_io):
        ap.error("give --pipeline and --bench-io, or --record")
    started = datetime.datetime.now(datetime.timezone.utc)
    out = {"bench": "handoff", "load_before": os.getloadavg(), "count": args.count, "volumes": f"noise {args.noise}" if args.noise else "csg_prior 32³"}
    with tempfile.TemporaryDirectory() as d:
        d = pathlib.Path(d)
        vox = d / "voxels.parquet"
        big = d / "voxels10.parquet"
        for path, count, seed in [(vox, args.count, args.seed), (big, 10 * args.count, args.seed + 1)]:
            if args.noise:
                write_volumes(path, count, args.noise, seed)
            else:
                subprocess.run([args.pipeline, "exec", "csg_prior", "--set", f"count={count}", "--set", "resolution=32", "--seed", str(seed), "--out", str(d / f"g{count}")], check=True, capture_output=True)
                (d / f"g{count}" / "voxels.parquet").rename(path)

        # Ours, end to end through the binary (two processes, files between them).
        ours = {}
        ours["remesh"] = timed([args.pipeline, "exec", "remesh", "--input", f"voxels={vox}", "--out", str(d / "r")])
        ours["components"] = timed([args.pipeline, "exec", "components", "--input", f"meshes={d / 'r' / 'meshes.parquet'}", "--out", str(d / "c")])
        for s in ours.values():
            s.pop("stdout")
        ours["total_wall_s"] = ours["remesh"]["wall_s"] + ours["components"]["wall_s"]
        ours["total_cpu_s"] = ours["remesh"]["cpu_s"] + ours["components"]["cpu_s"]

        # The Python peer on the same voxels file, with its own I/O.
        peer = timed([args.python, str(HERE / "peer_remesh_components.py"), str(vox), str(d / "p")])
        phases = json.loads(peer.pop("stdout"))
        peer.update(phases)

        # The results agree (vertex/face counts and components of every object).
        ours_scores = pq.read_table(d / "c" / "scores.parquet").column("components").to_pylist()
        peer_scores = pq.read_table(d / "p" / "scores.parquet").column("components").to_pylist()
        ours_meshes = pq.read_table(d / "r" / "meshes.parquet")
        peer_meshes = pq.read_table(d / "p" / "meshes.parquet")
        vf = lambda t: [(len(v), len(f)) for v, f in zip(t.column("vertices").to_pylist(), t.column("faces").to_pylist())]
        out["agree"] = {
            "components_differ": sum(a != b for a, b in zip(ours_scores, peer_scores)),
            "vertex_face_counts_differ": sum(a != b for a, b in zip(vf(ours_meshes), vf(peer_meshes))),
        }

        # Memory of `exec remesh` on 10x the objects.
        big_run = timed([args.pipeline, "exec", "remesh", "--input", f"voxels={big}", "--out", str(d / "r10")])
        big_run.pop("stdout")
        out["remesh_memory"] = {
            f"{args.count}": ours["remesh"]["peak_rss_mb"],
            f"{10 * args.count}": big_run["peak_rss_mb"],
            "ratio": big_run["peak_rss_mb"] / ours["remesh"]["peak_rss_mb"],
            f"wall_s_{10 * args.count}": big_run["wall_s"],
        }

        # I/O: the same three files through our writer/reader and through pyarrow.
        files = {"voxels": vox, "meshes": d / "r" / "meshes.parquet", "scores": d / "c" / "scores.parquet"}
        r = subprocess.run([args.bench_io, *map(str, files.values())], capture_output=True, text=True, check=True)
        rust = json.loads(r.stdout)
        io_out = {}
        for name, path in files.items():
            ourio = rust[str(path)]
            py = pyarrow_io(path)
            mb = ourio["arrow_mb"]
            io_out[name] = {
                "arrow_mb": mb,
                "rows": ourio["rows"],
                "file_mb_ours": ourio["our_file_mb"],
                "file_mb_pyarrow_zstd": py["file_mb"],
                "row_groups_ours": ourio["row_groups"],
                "write_mb_s": {"ours": ourio["write"]["mb_per_s"], "pyarrow": mb / py["write_s"]},
                "read_mb_s": {"ours": ourio["read"]["mb_per_s"], "ours_into_structs": ourio["read_structs"]["mb_per_s"], "pyarrow": mb / py["read_s"], "pyarrow_own_file": mb / py["read_own_s"]},
            }
            io_out[name]["write_ratio"] = io_out[name]["write_mb_s"]["ours"] / io_out[name]["write_mb_s"]["pyarrow"]
            io_out[name]["read_ratio"] = io_out[name]["read_mb_s"]["ours"] / io_out[name]["read_mb_s"]["pyarrow"]
        out["io"] = io_out
        out["ours"] = ours
        out["peer"] = peer
        out["speedup_wall"] = peer["wall_s"] / ours["total_wall_s"]
        out["speedup_cpu"] = peer["cpu_s"] / ours["total_cpu_s"]
        out["meshes_mb"] = io_out["meshes"]["arrow_mb"]
    out["load_after"] = os.getloadavg()
    out["versions"] = {"pyarrow": pa.__version__, "numpy": np.__version__}
    print(json.dumps(out, indent=1))
    if args.record:
        sys.path.insert(0, str(HERE))
        import bench_record

        path = bench_record.write_record(
            example="bench_handoff", run_args=[f"--count {args.count}"] + ([f"--noise {args.noise}"] if args.noise else []),
            build_cmd=build_cmd, opt3=True, release=False, features=[], threads=None, note=None,
            load=(" ".join(f"{x:.2f}" for x in out["load_before"]), " ".join(f"{x:.2f}" for x in out["load_after"])),
            started=started, output=out,
        )
        print(path.relative_to(HERE.parent), file=sys.stderr)


if __name__ == "__main__":
    main()
