#!/usr/bin/env python3
"""Builds one bench example, runs it, and keeps its JSON under docs/bench/ with the build and
the machine it ran on, so that every number of the README's Benchmarks tables can be traced to
a run (`tools/bench_tables.py` renders the tables from these files).

    python3 tools/bench_record.py [--opt3 | --release] [--features F] [--threads N] \\
        [--bin NAME] [--note TEXT] EXAMPLE [ARGS...]

    python3 tools/bench_record.py --opt3 --threads 2 bench_csg 10000
    python3 tools/bench_record.py --release --features openblas --threads 2 bench_iter 3

The example is built as `cargo build --workspace --features test-stages[,F] --example EXAMPLE`
(the tests' feature set, so the build reuses their optimized dependencies; `--bin pipeline`
adds the binary that benches such as bench_noop run; `--opt3` sets
`CARGO_PROFILE_DEV_OPT_LEVEL=3` for the workspace crates as well, `--release` builds the release
profile), run from the repository root with `RAYON_NUM_THREADS=N` when `--threads` is given,
and its standard output (one JSON object) is written, unchanged, as `output` of
`docs/bench/EXAMPLE.BUILD.CPU.json` beside `record`: the profile, opt-level, features, CPU model
(`lscpu`), cores, threads, the command, the commit, the date and the load average before and
after. A new run of the same bench, build and CPU replaces the file. Nothing is written when the
bench fails or prints no JSON.
"""

import argparse
import datetime
import json
import os
import pathlib
import re
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent
OUT = ROOT / "docs" / "bench"


def lscpu():
    out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
    fields = dict(
        (k.strip(), v.strip()) for k, v in (l.split(":", 1) for l in out.splitlines() if ":" in l)
    )
    flags = fields.get("Flags", "").split()
    return {
        "model": fields.get("Model name", "unknown"),
        "cores": int(fields.get("CPU(s)", "0")),
        "avx2": "avx2" in flags,
        "avx512f": "avx512f" in flags,
    }


def loadavg():
    return " ".join(pathlib.Path("/proc/loadavg").read_text().split()[:3])


def slug(text):
    return re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-")


def build(args):
    features = "test-stages" + "".join(f",{f}" for f in args.features)
    cmd = ["cargo", "build", "--workspace", "--features", features, "--example", args.example]
    for name in args.bin:
        cmd += ["--bin", name]
    cmd += ["--message-format", "json-render-diagnostics"]
    env = dict(os.environ)
    if args.release:
        cmd.append("--release")
    if args.opt3:
        env["CARGO_PROFILE_DEV_OPT_LEVEL"] = "3"
    out = subprocess.run(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, text=True)
    if out.returncode != 0:
        sys.exit(f"bench_record: `{' '.join(cmd)}` failed")
    exe = None
    for line in out.stdout.splitlines():
        msg = json.loads(line)
        if msg.get("reason") == "compiler-artifact" and msg["target"]["name"] == args.example:
            exe = msg.get("executable") or exe
    if exe is None:
        sys.exit(f"bench_record: cargo built no executable named {args.example}")
    return exe, cmd, env.get("CARGO_PROFILE_DEV_OPT_LEVEL")


def last_json_object(stdout):
    """The bench's JSON: the whole output, or else its last line that parses as an object."""
    try:
        return json.loads(stdout)
    except json.JSONDecodeError:
        pass
    for line in reversed(stdout.splitlines()):
        line = line.strip()
        if line.startswith("{"):
            try:
                return json.loads(line)
            except json.JSONDecodeError:
                continue
    return None


def write_record(example, run_args, build_cmd, opt3, release, features, threads, note, load, started, output):
    """Writes docs/bench/EXAMPLE.BUILD.CPU.json: `output` (the bench's JSON) and the record of
    the run (build, CPU, threads, commit, date, load before and after); returns its path.
    Shared with benches that are scripts (tools/bench_handoff.py --record)."""
    opt_env = "3" if opt3 else None
    load_before, load_after = load
    cpu = lscpu()
    profile = "release" if release else "dev"
    opt_level = (
        "release" if release else f"workspace {opt_env or 1}, dependencies 3"
    )
    features = sorted(features)
    build_name = "-".join([profile + ("-opt3" if opt3 else ""), *features])
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True
    ).stdout.strip()
    dirty = subprocess.run(
        ["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT, capture_output=True, text=True
    ).stdout.strip()
    record = {
        "example": example,
        "args": run_args,
        "build": {
            "profile": profile,
            "opt_level": opt_level,
            "features": features,
            "command": " ".join(
                (["CARGO_PROFILE_DEV_OPT_LEVEL=3"] if opt3 else [])
                + [a for a in build_cmd if not a.startswith("--message-format") and a != "json-render-diagnostics"]
            ),
            "name": build_name,
        },
        "cpu": cpu,
        "threads": threads or cpu["cores"],
        "commit": commit + ("+local changes" if dirty else ""),
        "date": started.strftime("%Y-%m-%d"),
        "loadavg_before": load_before,
        "loadavg_after": load_after,
    }
    if note:
        record["note"] = note
    OUT.mkdir(parents=True, exist_ok=True)
    path = OUT / f"{example}.{build_name}.{slug(cpu['model'])}.json"
    path.write_text(json.dumps({"record": record, "output": output}, indent=1, sort_keys=True) + "\n")
    return path


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    prof = p.add_mutually_exclusive_group()
    prof.add_argument("--opt3", action="store_true", help="dev profile, workspace crates at opt-level 3")
    prof.add_argument("--release", action="store_true", help="release profile")
    p.add_argument("--features", action="append", default=[], help="cargo feature beyond test-stages (repeatable)")
    p.add_argument("--threads", type=int, help="RAYON_NUM_THREADS for the run")
    p.add_argument("--bin", action="append", default=[], help="binary the bench drives, built with it (repeatable)")
    p.add_argument("--note", help="what else was true of the run (another job on the cores, say)")
    p.add_argument("example")
    p.add_argument("args", nargs=argparse.REMAINDER)
    args = p.parse_args()

    exe, build_cmd, _ = build(args)
    env = dict(os.environ)
    if args.threads:
        env["RAYON_NUM_THREADS"] = str(args.threads)
    load_before = loadavg()
    started = datetime.datetime.now(datetime.timezone.utc)
    run = subprocess.run([exe, *args.args], cwd=ROOT, env=env, stdout=subprocess.PIPE, text=True)
    load_after = loadavg()
    if run.returncode != 0:
        sys.exit(f"bench_record: {args.example} exited with {run.returncode}; nothing recorded")
    output = last_json_object(run.stdout)
    if not isinstance(output, dict):
        sys.exit(f"bench_record: {args.example} printed no JSON object; nothing recorded")

    path = write_record(
        example=args.example,
        run_args=args.args,
        build_cmd=build_cmd,
        opt3=args.opt3,
        release=args.release,
        features=args.features,
        threads=args.threads,
        note=args.note,
        load=(load_before, load_after),
        started=started,
        output=output,
    )
    print(path.relative_to(ROOT))


if __name__ == "__main__":
    main()
