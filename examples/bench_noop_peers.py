"""The peers of bench_noop.rs: the no-op re-run of a 10-stage chain and of a 567-stage fan-out in
Snakemake and DVC, the same shapes as ours (each stage writes a small file from its input). Run
by `bench_noop --peers BIN_DIR` (BIN_DIR holds `snakemake` and `dvc`, e.g. a venv's `bin`), or
alone; prints one JSON object.

    python3 examples/bench_noop_peers.py BIN_DIR [chain_repeats] [fan_repeats]
"""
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


def dvc_fan(n):
    leaves = n - 2
    lines = ["stages:", "  root:", "    cmd: echo 1 > root.txt", "    outs: [root.txt]"]
    lines += ["  leaf:", "    foreach: [%s]" % ", ".join(str(i) for i in range(leaves)), "    do:"]
    lines += [
        "      cmd: cat root.txt > leaf${item}.txt && echo ${item} >> leaf${item}.txt",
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


def bench_dvc(bin_dir, text, stages, repeats):
    with tempfile.TemporaryDirectory() as d:
        subprocess.run(["git", "init", "-q"], cwd=d, check=True)
        dvc = os.path.join(bin_dir, "dvc")
        subprocess.run([dvc, "init", "-q"], cwd=d, check=True)
        subprocess.run([dvc, "config", "core.analytics", "false"], cwd=d, check=True)
        with open(os.path.join(d, "dvc.yaml"), "w") as f:
            f.write(text)
        cmd = [dvc, "repro", "-q"]
        first = timed(cmd, d)
        return stats(first, [timed(cmd, d) for _ in range(repeats)], stages)


def main():
    bin_dir = sys.argv[1]
    chain_repeats = int(sys.argv[2]) if len(sys.argv) > 2 else 5
    fan_repeats = int(sys.argv[3]) if len(sys.argv) > 3 else 3
    os.environ["DVC_NO_ANALYTICS"] = "1"
    results = {
        "snakemake": [
            dict(pipeline="chain10", **bench_snakemake(bin_dir, snakefile_chain(10), 10, chain_repeats)),
            dict(pipeline="fan567", **bench_snakemake(bin_dir, snakefile_fan(567), 567, fan_repeats)),
        ],
        "dvc": [
            dict(pipeline="chain10", **bench_dvc(bin_dir, dvc_chain(10), 10, chain_repeats)),
            dict(pipeline="fan567", **bench_dvc(bin_dir, dvc_fan(567), 567, fan_repeats)),
        ],
    }
    print(json.dumps(results))


if __name__ == "__main__":
    main()
