"""The peers of bench_noop.rs: the no-op re-run of a 10-stage chain and of a 567-stage fan-out in
Snakemake and DVC, the same shapes as ours (each stage writes a small file from its input). Run
by `bench_noop --peers BIN_DIR` (BIN_DIR holds `snakemake` and `dvc`, e.g. a venv's `bin`), or
alone; prints one JSON object.

    python3 examples/bench_noop_peers.py BIN_DIR [chain_repeats] [fan_repeats] [--skip PEER:PIPELINE]
        [--seed dvc:PIPELINE]
"""
import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time


def timed(cmd, cwd):
    start = time.perf_counter()
    subprocess.run(cmd, cwd=cwd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return (time.perf_counter() - start) * 1000.0


def stats(first, times, stages):
    times = sorted(times)
    return {
        "stages": stages,
        "first_run_ms": first,
        "noop_median_ms": statistics.median(times),
        "noop_min_ms": times[0],
        "noop_max_ms": times[-1],
        "repeats": len(times),
    }


def snakefile_chain(n):
    rules = ['rule all:\n    input: "s%d.txt"\n' % (n - 1), 'rule s0:\n    output: "s0.txt"\n    shell: "echo 1 > {output}"\n']
    for i in range(1, n):
        rules.append(
            'rule s%d:\n    input: "s%d.txt"\n    output: "s%d.txt"\n    shell: "cat {input} > {output}; echo %d >> {output}"\n'
            % (i, i - 1, i, i)
        )
    return "\n".join(rules)


def snakefile_fan(n):
    leaves = n - 2
    return (
        "LEAVES = range(%d)\n" % leaves
        + 'rule all:\n    input: "total.txt"\n'
        + 'rule root:\n    output: "root.txt"\n    shell: "echo 1 > {output}"\n'
        + 'rule leaf:\n    input: "root.txt"\n    output: "leaf{i}.txt"\n    shell: "cat {input} > {output}; echo {wildcards.i} >> {output}"\n'
        + 'rule total:\n    input: expand("leaf{i}.txt", i=LEAVES)\n    output: "total.txt"\n    shell: "cat {input} > {output}"\n'
    )


def dvc_chain(n):
    lines = ["stages:", "  s0:", "    cmd: echo 1 > s0.txt", "    outs: [s0.txt]"]
    for i in range(1, n):
        lines += [
            "  s%d:" % i,
            "    cmd: cat s%d.txt > s%d.txt && echo %d >> s%d.txt" % (i - 1, i, i, i),
            "    deps: [s%d.txt]" % (i - 1),
            "    outs: [s%d.txt]" % i,
        ]
    return "\n".join(lines) + "\n"


FAN_LEAF = "cat root.txt > leaf{i}.txt && echo {i} >> leaf{i}.txt"


def dvc_fan_commands(n):
    """The commands of dvc_fan(n)'s stages in order, for `--seed dvc:fan567`."""
    leaves = ["leaf%d.txt" % i for i in range(n - 2)]
    return ["echo 1 > root.txt"] + [FAN_LEAF.format(i=i) for i in range(n - 2)] + ["cat %s > total.txt" % " ".join(leaves)]


def dvc_fan(n):
    leaves = n - 2
    lines = ["stages:", "  root:", "    cmd: echo 1 > root.txt", "    outs: [root.txt]"]
    lines += ["  leaf:", "    foreach: [%s]" % ", ".join(str(i) for i in range(leaves)), "    do:"]
    lines += [
        "      cmd: " + FAN_LEAF.format(i="${item}"),
        "      deps: [root.txt]",
        "      outs: [\"leaf${item}.txt\"]",
    ]
    leaf_files = ["leaf%d.txt" % i for i in range(leaves)]
    lines += [
        "  total:",
        "    cmd: cat %s > total.txt" % " ".join(leaf_files),
        "    deps: [%s]" % ", ".join(leaf_files),
        "    outs: [total.txt]",
    ]
    return "\n".join(lines) + "\n"


def bench_snakemake(bin_dir, text, stages, repeats):
    with tempfile.TemporaryDirectory() as d:
        with open(os.path.join(d, "Snakefile"), "w") as f:
            f.write(text)
        cmd = [os.path.join(bin_dir, "snakemake"), "--cores", "2", "--quiet", "all"]
        first = timed(cmd, d)
        return stats(first, [timed(cmd, d) for _ in range(repeats)], stages)


def dvc_seed(dvc, d, commands):
    """Reaches the state after a first `dvc repro` without DVC running the stages: the stages'
    commands run through sh, in order, and `dvc commit -f` records their deps and outs in
    dvc.lock and the cache. The no-op `dvc repro` that follows skips every stage."""
    for cmd in commands:
        subprocess.run(["sh", "-c", cmd], cwd=d, check=True)
    subprocess.run([dvc, "commit", "-f", "-q"], cwd=d, check=True)
    status = subprocess.run([dvc, "status", "--json"], cwd=d, check=True, capture_output=True, text=True)
    assert json.loads(status.stdout) == {}, f"dvc commit left stages to run: {status.stdout[:200]}"


def bench_dvc(bin_dir, text, stages, repeats, seed=None):
    with tempfile.TemporaryDirectory() as d:
        subprocess.run(["git", "init", "-q"], cwd=d, check=True)
        dvc = os.path.join(bin_dir, "dvc")
        subprocess.run([dvc, "init", "-q"], cwd=d, check=True)
        subprocess.run([dvc, "config", "core.analytics", "false"], cwd=d, check=True)
        with open(os.path.join(d, "dvc.yaml"), "w") as f:
            f.write(text)
        cmd = [dvc, "repro", "-q"]
        if seed:
            dvc_seed(dvc, d, seed)
            result = stats(None, [timed(cmd, d) for _ in range(repeats)], stages)
            return dict(result, seeded="dvc commit")
        first = timed(cmd, d)
        return stats(first, [timed(cmd, d) for _ in range(repeats)], stages)


def version(bin_dir, tool):
    out = subprocess.run([os.path.join(bin_dir, tool), "--version"], capture_output=True, text=True)
    return out.stdout.strip().splitlines()[-1] if out.returncode == 0 and out.stdout.strip() else None


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("bin_dir")
    ap.add_argument("chain_repeats", nargs="?", type=int, default=5)
    ap.add_argument("fan_repeats", nargs="?", type=int, default=3)
    ap.add_argument("--skip", action="append", default=[], metavar="PEER:PIPELINE",
                    help="leave one out, e.g. dvc:fan567 (whose first run takes DVC 15 minutes)")
    ap.add_argument("--seed", action="append", default=[], metavar="dvc:PIPELINE",
                    help="reach DVC's cached state with `dvc commit` instead of a timed first run")
    args = ap.parse_args()
    os.environ["DVC_NO_ANALYTICS"] = "1"
    shapes = {
        "snakemake": (bench_snakemake, [("chain10", 10, snakefile_chain(10)), ("fan567", 567, snakefile_fan(567))]),
        "dvc": (bench_dvc, [("chain10", 10, dvc_chain(10)), ("fan567", 567, dvc_fan(567))]),
    }
    repeats = {"chain10": args.chain_repeats, "fan567": args.fan_repeats}
    seeds = {"dvc:fan567": dvc_fan_commands(567)}
    if set(args.seed) - set(seeds):
        ap.error(f"--seed knows only {', '.join(seeds)}")
    results = {"versions": {}, "skipped": args.skip, "seeded": args.seed}
    for peer, (bench, texts) in shapes.items():
        results["versions"][peer] = version(args.bin_dir, peer)
        results[peer] = []
        for name, stages, text in texts:
            key = f"{peer}:{name}"
            if key in args.skip:
                continue
            seed = {"seed": seeds[key]} if key in args.seed else {}
            results[peer].append(dict(pipeline=name, **bench(args.bin_dir, text, stages, repeats[name], **seed)))
    print(json.dumps(results))


if __name__ == "__main__":
    main()
