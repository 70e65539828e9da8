"""The peers of bench_scale.rs, on the services it started (its environment: SLURM_CONF, the
Slurm wrappers first on PATH, the AWS variables). Prints one JSON object.

    python3 examples/bench_scale_peers.py slurm BIN_DIR N [--arrays]
    python3 examples/bench_scale_peers.py s3 BIN_DIR ENDPOINT N BYTES REPEATS

`slurm`: Snakemake 9 with `snakemake-executor-plugin-slurm` runs the N-job fan-out of
bench_noop_peers.py (one root, N - 2 leaves, one total) on the Slurm, from submit to done:
one job per instance by default, job arrays with `--arrays` (`--slurm-array-jobs=all`; with
plugin 2.8.0 most array tasks end without their output, the job script reading
"--slurm-jobstep-array-execs: not found", and the run fails: it is reported as `failed`). The
plugin's status command is `squeue` (`sacct` needs accounting storage, which this Slurm lacks)
and its first status check comes after 1 s instead of 40.

`s3`: DVC with `dvc-s3` pushes to the S3 server at ENDPOINT and pulls back (after removing its
cache and the files) N small files (as large as our fan-out's objects) and one file of BYTES
random bytes, REPEATS times each (the large one at most twice), each push into an empty bucket.
"""
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.request

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_noop_peers import snakefile_fan, version  # noqa: E402

# About the size of one object of our fan-out (a 100-row table).
SMALL_BYTES = 490
# What moto takes for a signed request (it does not check signatures), as in tests/it/services.rs.
DUMMY_AUTH = "AWS4-HMAC-SHA256 Credential=test/20260101/us-east-1/s3/aws4_request, SignedHeaders=host, Signature=0"


def children_cpu_s():
    u = resource.getrusage(resource.RUSAGE_CHILDREN)
    return u.ru_utime + u.ru_stime


class Failed(Exception):
    pass


def timed(cmd, cwd):
    """Wall and CPU seconds (the command and its children) of one command run to success."""
    cpu, start = children_cpu_s(), time.perf_counter()
    out = subprocess.run(cmd, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    wall = time.perf_counter() - start
    if out.returncode != 0:
        raise Failed(f"{' '.join(cmd)} failed ({out.returncode}) after {wall:.0f} s:\n{out.stdout[-2000:]}")
    return wall, children_cpu_s() - cpu


def slurm(bin_dir, n, arrays):
    with tempfile.TemporaryDirectory() as d:
        with open(os.path.join(d, "Snakefile"), "w") as f:
            f.write(snakefile_fan(n))
        cmd = [
            os.path.join(bin_dir, "snakemake"), "--executor", "slurm", "--jobs", str(n), "--quiet",
            "--slurm-status-command", "squeue", "--slurm-no-account",
            "--slurm-init-seconds-before-status-checks", "1",
        ]
        if arrays:
            cmd += ["--slurm-array-jobs", "all"]
        out = {"stages": n, "arrays": arrays, "version": version(bin_dir, "snakemake")}
        try:
            wall, cpu = timed(cmd + ["all"], d)
        except Failed as e:
            return dict(out, failed=str(e))
        return dict(out, wall_s=wall, controller_cpu_s=cpu)


def moto(endpoint, method, path):
    req = urllib.request.Request(endpoint + path, method=method, data=b"", headers={"Authorization": DUMMY_AUTH})
    with urllib.request.urlopen(req) as r:
        return r.status


def fresh_bucket(endpoint):
    """Empties the S3 server (every bucket) and makes the bucket `bench`."""
    moto(endpoint, "POST", "/moto-api/reset")
    moto(endpoint, "PUT", "/bench")


def requests_so_far():
    """The requests the S3 server answered (one line each in its log, named by bench_scale)."""
    with open(os.environ["BENCH_SCALE_S3_LOG"]) as f:
        return sum(1 for line in f if ' HTTP/1.1" ' in line)


def quiet(cmd, cwd):
    """Runs a setup command to success, its output away from our JSON."""
    subprocess.run(cmd, cwd=cwd, check=True, stdout=subprocess.DEVNULL)


def dvc_repo(d, bin_dir, endpoint):
    dvc = os.path.join(bin_dir, "dvc")
    quiet(["git", "init", "-q"], d)
    quiet([dvc, "init", "-q"], d)
    for args in [
        ["config", "core.analytics", "false"],
        ["remote", "add", "-d", "store", "s3://bench/dvc"],
        ["remote", "modify", "store", "endpointurl", endpoint],
        ["remote", "modify", "store", "access_key_id", "test"],
        ["remote", "modify", "store", "secret_access_key", "test"],
        ["remote", "modify", "store", "region", "us-east-1"],
    ]:
        quiet([dvc, *args], d)
    return dvc


def transfer(cmd, cwd):
    before = requests_so_far()
    wall, cpu = timed(cmd, cwd)
    return {"wall_s": wall, "cpu_s": cpu, "requests": requests_so_far() - before}


def summary(runs):
    m = lambda k: statistics.median(r[k] for r in runs)  # noqa: E731
    return {"wall_s_median": m("wall_s"), "cpu_s_median": m("cpu_s"), "requests_median": m("requests"), "runs": runs}


def push_pull(bin_dir, endpoint, files, repeats):
    """`dvc add` of `files` (name → writer), then push into an empty bucket and pull into an
    empty cache, `repeats` times."""
    with tempfile.TemporaryDirectory() as d:
        dvc = dvc_repo(d, bin_dir, endpoint)
        for name, write in files.items():
            with open(os.path.join(d, name), "wb") as f:
                write(f)
        quiet([dvc, "add", "-q", *files], d)
        push, pull = [], []
        for _ in range(repeats):
            fresh_bucket(endpoint)
            push.append(transfer([dvc, "push", "-q"], d))
            quiet(["rm", "-rf", os.path.join(d, ".dvc", "cache"), *files], d)
            pull.append(transfer([dvc, "pull", "-q"], d))
        fresh_bucket(endpoint)
        return {"push": summary(push), "pull": summary(pull)}


def random_bytes(n):
    def write(f):
        left = n
        while left:
            chunk = min(left, 1 << 24)
            f.write(os.urandom(chunk))
            left -= chunk
    return write


def s3(bin_dir, endpoint, n, big, repeats):
    os.environ["DVC_NO_ANALYTICS"] = "1"
    small = {f"a{i}.bin": (lambda f, i=i: f.write(f"{i}\n".encode().ljust(SMALL_BYTES, b"."))) for i in range(n)}
    return {
        "version": version(bin_dir, "dvc"),
        "small": push_pull(bin_dir, endpoint, small, repeats),
        "big": push_pull(bin_dir, endpoint, {"big.bin": random_bytes(big)}, min(repeats, 2)),
        "small_bytes": SMALL_BYTES,
    }


def main():
    what, bin_dir = sys.argv[1], sys.argv[2]
    if what == "slurm":
        out = slurm(bin_dir, int(sys.argv[3]), "--arrays" in sys.argv[4:])
    else:
        endpoint, n, big, repeats = sys.argv[3], int(sys.argv[4]), int(sys.argv[5]), int(sys.argv[6])
        out = s3(bin_dir, endpoint, n, big, repeats)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
