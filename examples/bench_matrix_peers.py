"""The peers of bench_matrix.rs: the same 1,000 cheap jobs (two axes, A × B values; each job
writes ten copies of its first axis value to a file) as a DVC `matrix:` stage and a Snakemake
rule over `expand`. Times DVC's no-op `dvc repro` and `dvc dag`, and Snakemake's dry run
`snakemake -n` after a full run (what would run: nothing). Prints one JSON object.

    python3 examples/bench_matrix_peers.py BIN_DIR A B [repeats] [--skip dvc|snakemake] [--seed dvc]

DVC's first `dvc repro` of the 1,000 jobs takes over an hour: `--seed dvc` reaches its cached
state with `dvc commit` instead (its no-op re-runs and `dvc dag` are timed, its first run is
not), and `--skip dvc` leaves DVC out.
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


JOB = "for i in 1 2 3 4 5 6 7 8 9 10; do echo {a}; done > c_{a}_{b}.txt"


def dvc(bin_dir, a, b, repeats, seed=False):
    """With `seed`, the 1,000 commands run through sh and `dvc commit -f` records them instead of
    a timed first `dvc repro` (over an hour); the no-op `dvc repro` then skips every stage."""
    with tempfile.TemporaryDirectory() as d:
        subprocess.run(["git", "init", "-q"], cwd=d, check=True)
        exe = os.path.join(bin_dir, "dvc")
        subprocess.run([exe, "init", "-q"], cwd=d, check=True)
        subprocess.run([exe, "config", "core.analytics", "false"], cwd=d, check=True)
        with open(os.path.join(d, "dvc.yaml"), "w") as f:
            f.write(
                "stages:\n  c:\n    matrix:\n      a: [%s]\n      b: [%s]\n"
                "    cmd: %s\n"
                "    outs:\n      - c_${item.a}_${item.b}.txt\n"
                % (", ".join(map(str, range(a))), ", ".join(map(str, range(b))), JOB.format(a="${item.a}", b="${item.b}"))
            )
        if seed:
            script = "\n".join(JOB.format(a=i, b=j) for i in range(a) for j in range(b))
            subprocess.run(["sh", "-c", script], cwd=d, check=True)
            subprocess.run([exe, "commit", "-f", "-q"], cwd=d, check=True)
            status = subprocess.run([exe, "status", "--json"], cwd=d, check=True, capture_output=True, text=True)
            assert json.loads(status.stdout) == {}, f"dvc commit left stages to run: {status.stdout[:200]}"
            first = None
        else:
            first = timed([exe, "repro", "-q"], d)
        noop = [timed([exe, "repro", "-q"], d) for _ in range(repeats)]
        dag = [timed([exe, "dag"], d) for _ in range(repeats)]
        out = {"first_run_ms": first, "repro_noop": stats(noop), "dag": stats(dag)}
        return dict(out, seeded="dvc commit") if seed else out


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


def version(bin_dir, tool):
    out = subprocess.run([os.path.join(bin_dir, tool), "--version"], capture_output=True, text=True)
    return out.stdout.strip().splitlines()[-1] if out.returncode == 0 and out.stdout.strip() else None


def main():
    args = sys.argv[1:]
    options = ("--skip", "--seed")
    skip = [args[i + 1] for i, a in enumerate(args[:-1]) if a == "--skip"]
    seed = [args[i + 1] for i, a in enumerate(args[:-1]) if a == "--seed"]
    args = [a for i, a in enumerate(args) if a not in options and (i == 0 or args[i - 1] not in options)]
    bin_dir, a, b = args[0], int(args[1]), int(args[2])
    repeats = int(args[3]) if len(args) > 3 else 3
    os.environ["DVC_NO_ANALYTICS"] = "1"
    if set(seed) - {"dvc"}:
        sys.exit("--seed knows only dvc")
    out = {"versions": {}, "skipped": skip, "seeded": seed}
    for name, bench in [("dvc", dvc), ("snakemake", snakemake)]:
        if name not in skip:
            out["versions"][name] = version(bin_dir, name)
            out[name] = bench(bin_dir, a, b, repeats, **({"seed": True} if name in seed else {}))
    print(json.dumps(out))


if __name__ == "__main__":
    main()
