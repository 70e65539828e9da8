"""The peers of bench_matrix.rs: the same 1,000 cheap jobs (two axes, A × B values; each job
writes ten copies of its first axis value to a file) as a DVC `matrix:` stage and a Snakemake
rule over `expand`. Times DVC's no-op `dvc repro` and `dvc dag`, and Snakemake's dry run
`snakemake -n` after a full run (what would run: nothing). Prints one JSON object.

    python3 examples/bench_matrix_peers.py BIN_DIR A B [repeats]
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


def stats(times):
    times = sorted(times)
    return {"median_ms": statistics.median(times), "min_ms": times[0], "max_ms": times[-1], "repeats": len(times)}


def dvc(bin_dir, a, b, repeats):
    with tempfile.TemporaryDirectory() as d:
        subprocess.run(["git", "init", "-q"], cwd=d, check=True)
        exe = os.path.join(bin_dir, "dvc")
        subprocess.run([exe, "init", "-q"], cwd=d, check=True)
        subprocess.run([exe, "config", "core.analytics", "false"], cwd=d, check=True)
        with open(os.path.join(d, "dvc.yaml"), "w") as f:
            f.write(
                "stages:\n  c:\n    matrix:\n      a: [%s]\n      b: [%s]\n"
                "    cmd: for i in 1 2 3 4 5 6 7 8 9 10; do echo ${item.a}; done > c_${item.a}_${item.b}.txt\n"
                "    outs:\n      - c_${item.a}_${item.b}.txt\n"
                % (", ".join(map(str, range(a))), ", ".join(map(str, range(b))))
            )
        first = timed([exe, "repro", "-q"], d)
        noop = [timed([exe, "repro", "-q"], d) for _ in range(repeats)]
        dag = [timed([exe, "dag"], d) for _ in range(repeats)]
        return {"first_run_ms": first, "repro_noop": stats(noop), "dag": stats(dag)}


def snakemake(bin_dir, a, b, repeats):
    with tempfile.TemporaryDirectory() as d:
        with open(os.path.join(d, "Snakefile"), "w") as f:
            f.write(
                "A = range(%d)\nB = range(%d)\n"
                'rule all:\n    input: expand("c_{a}_{b}.txt", a=A, b=B)\n'
                'rule c:\n    output: "c_{a}_{b}.txt"\n'
                '    shell: "for i in 1 2 3 4 5 6 7 8 9 10; do echo {wildcards.a}; done > {output}"\n' % (a, b)
            )
        exe = os.path.join(bin_dir, "snakemake")
        first = timed([exe, "--cores", "2", "--quiet", "all"], d)
        dry = [timed([exe, "-n", "--quiet", "all"], d) for _ in range(repeats)]
        noop = [timed([exe, "--cores", "2", "--quiet", "all"], d) for _ in range(repeats)]
        return {"first_run_ms": first, "dry_run": stats(dry), "noop_run": stats(noop)}


def main():
    bin_dir, a, b = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    repeats = int(sys.argv[4]) if len(sys.argv) > 4 else 3
    os.environ["DVC_NO_ANALYTICS"] = "1"
    print(json.dumps({"dvc": dvc(bin_dir, a, b, repeats), "snakemake": snakemake(bin_dir, a, b, repeats)}))


if __name__ == "__main__":
    main()
