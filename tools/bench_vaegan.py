#!/usr/bin/env python3
"""One VAE-GAN training iteration (`sagan`, width 1, 64×64, latent 64) side by side in one run:
ours (stages/visuomotor/examples/bench_vaegan.rs, `VaeGan::train_step`) and the same network and
iteration in PyTorch (tools/torch_vaegan.py), at each thread count (ours with
`RAYON_NUM_THREADS=T`, PyTorch with `torch.set_num_threads(T)` and one inter-op thread), ours
first then PyTorch for each T. The acceptance point of `specs/visuomotor.md` is
`ratio_ours_over_torch` (of the median seconds per iteration) ≤ 1.0.

    python3 tools/bench_vaegan.py --bench target/debug/examples/bench_vaegan [--threads 2,1]
    python3 tools/bench_vaegan.py --record    # builds the example (dev profile at opt-level 3)
                                              # and keeps the JSON under docs/bench/ (bench_record.py)
    python3 tools/bench_vaegan.py --record --features openblas   # the convolutions' GEMMs
                                              # through the system's OpenBLAS (stages/conv3d)

`--batch` (default 16, `train_vaegan`'s default), `--iters` timed iterations (default 5) after 2
warm-up ones, `--python` the interpreter with torch (default /tmp/torchv/bin/python). Prints one
JSON object: per thread count both sides' JSON (wall seconds of every iteration, median, mean,
CPU seconds per iteration, parameter counts, which must be equal), the ratios of the medians,
means and CPU seconds, and the load average before and after each pair, since the machine may be
shared.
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


def run_json(cmd, env=None):
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT)
    if r.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed:\n{r.stdout}\n{r.stderr}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def loadavg():
    return " ".join(pathlib.Path("/proc/loadavg").read_text().split()[:3])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bench", help="the built bench_vaegan example")
    ap.add_argument("--record", action="store_true", help="build the example (dev profile, opt-level 3) and keep the JSON under docs/bench/")
    ap.add_argument("--threads", default="2,1")
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--iters", type=int, default=5)
    ap.add_argument("--python", default="/tmp/torchv/bin/python")
    ap.add_argument("--features", action="append", default=[], help="cargo feature beyond test-stages for --record (repeatable)")
    ap.add_argument("--note")
    args = ap.parse_args()
    build_cmd = None
    if args.record:
        features = "test-stages" + "".join(f",{f}" for f in args.features)
        build_cmd = ["cargo", "build", "--workspace", "--features", features, "--example", "bench_vaegan"]
        subprocess.run(build_cmd, cwd=ROOT, env={**os.environ, "CARGO_PROFILE_DEV_OPT_LEVEL": "3"}, check=True)
        target = pathlib.Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target"))
        args.bench = str(target / "debug" / "examples" / "bench_vaegan")
    elif not args.bench:
        ap.error("give --bench, or --record")
    threads = [int(t) for t in args.threads.split(",")]
    started = datetime.datetime.now(datetime.timezone.utc)
    load_start = loadavg()
    results = []
    for t in threads:
        before = loadavg()
        ours = run_json([args.bench, str(args.batch), str(args.iters), "sagan", "1"], env={**os.environ, "RAYON_NUM_THREADS": str(t)})
        torch = run_json([args.python, str(HERE / "torch_vaegan.py"), "--batch", str(args.batch), "--iters", str(args.iters), "--threads", str(t), "--width", "1"])
        f = lambda k: ours[k] / torch[k]
        entry = {
            "threads": t,
            "batch": args.batch,
            "ours": ours,
            "torch": torch,
            "ratio_ours_over_torch": f("median_s"),
            "ratio_mean_ours_over_torch": f("mean_s"),
            "ratio_cpu_ours_over_torch": f("cpu_s_per_iteration"),
            "params_equal": ours["eg_params"] == torch["eg_params"] and ours["d_params"] == torch["d_params"],
            "loadavg_before": before,
            "loadavg_after": loadavg(),
        }
        print(json.dumps({k: entry[k] for k in ("threads", "ratio_ours_over_torch", "params_equal", "loadavg_before", "loadavg_after")}), file=sys.stderr)
        results.append(entry)
    out = {
        "bench": "vaegan_step",
        "what": "one VaeGan::train_step (sagan, width 1, 64x64, latent 64) vs the same network and iteration in PyTorch, same threads",
        "frames": "64x64x3, f32, CPU",
        "python": args.python,
        "results": results,
    }
    print(json.dumps(out, indent=1))
    if args.record:
        sys.path.insert(0, str(HERE))
        import bench_record

        path = bench_record.write_record(
            example="bench_vaegan", run_args=[f"--threads {args.threads}", f"--batch {args.batch}", f"--iters {args.iters}"],
            build_cmd=build_cmd, opt3=True, release=False, features=args.features, threads=max(threads), note=args.note,
            load=(load_start, loadavg()), started=started, output=out,
        )
        print(path.relative_to(ROOT), file=sys.stderr)


if __name__ == "__main__":
    main()
