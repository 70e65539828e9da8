#!/usr/bin/env python3
"""Records conv3d's forward + backward against PyTorch at the 3D-DCGAN's layer sizes: builds
`stages/conv3d/examples/bench_conv.rs` as `tools/bench_record.py` does, runs it and then its peer
`stages/conv3d/examples/bench_conv_torch.py` with the same threads, layers and repetitions,
alternating RUNS times, and keeps the JSON under docs/bench/ (`bench_record.write_record`).

    python3 tools/bench_conv.py --release --features openblas --threads 2 --python /tmp/torchv/bin/python

Both print one JSON object per layer; this script gathers them into one object: per run and
layer, both sides' medians and the ratio of our forward + backward time to PyTorch's.
"""

import argparse
import datetime
import json
import os
import pathlib
import subprocess
import sys

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
import bench_record  # noqa: E402


def json_lines(cmd, env):
    out = subprocess.run(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, text=True, check=True).stdout
    return [json.loads(line) for line in out.splitlines() if line.startswith("{")]


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    prof = p.add_mutually_exclusive_group()
    prof.add_argument("--opt3", action="store_true")
    prof.add_argument("--release", action="store_true")
    p.add_argument("--features", action="append", default=[])
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--layers", default="paper")
    p.add_argument("--runs", type=int, default=2)
    p.add_argument("--python", default="python3", help="an interpreter with torch")
    p.add_argument("--note")
    args = p.parse_args()
    args.example, args.bin = "bench_conv", []
    exe, build_cmd, _ = bench_record.build(args)

    env = {**os.environ, "RAYON_NUM_THREADS": str(args.threads)}
    common = ["--threads", str(args.threads), "--reps", str(args.reps), "--layers", args.layers]
    script = ROOT / "stages" / "conv3d" / "examples" / "bench_conv_torch.py"
    load_before = bench_record.loadavg()
    started = datetime.datetime.now(datetime.timezone.utc)
    runs = []
    for _ in range(args.runs):
        ours = json_lines([exe, *common], env)
        torch = json_lines([args.python, str(script), *common], env)
        layers = []
        for o, t in zip(ours, torch):
            assert o["layer"] == t["layer"], (o, t)
            layers.append({
                "layer": o["layer"], "batch": o["batch"], "ours": o, "torch": t,
                "ratio_ours_over_torch": o["forward_backward_s"] / t["forward_backward_s"],
            })
        runs.append(layers)
    output = {"bench": "conv3d forward + backward", "threads": args.threads, "reps": args.reps, "runs": runs}
    print(json.dumps(output, indent=1))
    path = bench_record.write_record(
        example="bench_conv", run_args=common,
        build_cmd=build_cmd, opt3=args.opt3, release=args.release, features=args.features,
        threads=args.threads, note=args.note, load=(load_before, bench_record.loadavg()),
        started=started, output=output,
    )
    print(path.relative_to(ROOT), file=sys.stderr)


if __name__ == "__main__":
    main()
