"""Open a gan checkpoint with Python's safetensors and check its documented tensor names and
shapes (the table in stages/gan/src/lib.rs), recomputed here from the architecture in the
metadata. Prints a JSON summary; exits 1 on any mismatch.

    python3 stages/gan/tools/check_checkpoint.py CHECKPOINT.safetensors
"""
import json
import sys

from safetensors import safe_open


def expected(arch):
    k = 4
    g, d = arch["g_widths"], arch["d_widths"]
    layers = len(g)
    out = {}

    def bn(prefix, c):
        for s in ("weight", "bias", "running_mean", "running_var"):
            out[f"{prefix}.{s}"] = [c]

    out["generator.fc.weight"] = [64 * g[0], arch["z_dim"]]
    out["generator.fc.bias"] = [64 * g[0]]
    bn("generator.bn0", g[0])
    for i in range(1, layers):
        out[f"generator.deconv{i}.weight"] = [g[i - 1], g[i], k, k, k]
        bn(f"generator.bn{i}", g[i])
    out[f"generator.deconv{layers}.weight"] = [g[-1], 1, k, k, k]
    out[f"generator.deconv{layers}.bias"] = [1]
    for i in range(1, layers + 1):
        cin = 1 if i == 1 else d[i - 2]
        out[f"discriminator.conv{i}.weight"] = [d[i - 1], cin, k, k, k]
        if i > 1 or arch["d_first_batch_norm"]:
            bn(f"discriminator.bn{i}", d[i - 1])
        else:
            out[f"discriminator.conv{i}.bias"] = [d[i - 1]]
    a, b, c = d[-1] * 64, arch["mbd_kernels"], arch["mbd_kernel_dim"]
    out["discriminator.mbd.theta"] = [a, b, c]
    out["discriminator.mbd.log_scale"] = [b, c]
    out["discriminator.mbd.bias"] = [b]
    out["discriminator.fc.weight"] = [1, a + b]
    out["discriminator.fc.bias"] = [1]
    learned = [n for n in out if not n.endswith(("running_mean", "running_var"))]
    for n in learned:
        out[f"adam.m.{n}"] = out[n]
        out[f"adam.v.{n}"] = out[n]
    return out


def main():
    path = sys.argv[1]
    with safe_open(path, framework="numpy") as f:
        meta = f.metadata()
        arch = json.loads(meta["architecture"])
        want = expected(arch)
        got = {name: list(f.get_tensor(name).shape) for name in f.keys()}
        dtypes = {str(f.get_tensor(name).dtype) for name in f.keys()}
    problems = []
    for name in sorted(set(want) | set(got)):
        if want.get(name) != got.get(name):
            problems.append(f"{name}: expected {want.get(name)}, found {got.get(name)}")
    print(json.dumps({
        "file": path,
        "format": meta.get("format"),
        "iteration": meta.get("iteration"),
        "adam.generator.step": meta.get("adam.generator.step"),
        "adam.discriminator.step": meta.get("adam.discriminator.step"),
        "architecture": arch,
        "tensors": len(got),
        "dtypes": sorted(dtypes),
        "problems": problems,
    }, indent=1))
    sys.exit(1 if problems else 0)


if __name__ == "__main__":
    main()
