#!/usr/bin/env python3
"""Writes the fixtures of stages/gan/tests/torch_step.rs: one full `train_gan` iteration and one
`pg_finetune` iteration of the 3-D DCGAN computed by PyTorch from given weights and batches.
Run once (the numbers are committed, this script is not run by the tests):

    python3 -m venv /tmp/torchv && /tmp/torchv/bin/pip install torch numpy safetensors
    /tmp/torchv/bin/python tools/torch_gan_step.py

For every case it writes, under stages/gan/tests/fixtures/torch_step/:
- `<case>.checkpoint.safetensors`: the starting state as a `pipeline-gan/1` checkpoint (the
  tensor names of stages/gan/src/lib.rs, Adam moments and step counts included), which the
  Rust test loads with `gan::Checkpoint::from_bytes`;
- `<case>.expected.safetensors`: the inputs (`input.z`, `input.real` as bytes, `input.eval_z`,
  for the finetune `input.quality_offset`), PyTorch's gradient of every learned tensor
  (`grad.<name>`: the discriminator's from its loss, the generator's from its loss), the state
  after the iteration (`after.<name>` for weights and batch-norm running statistics,
  `after.adam.v.<name>` for Adam's second moment of every learned tensor), the
  generator's evaluation-mode samples of `input.eval_z` (`eval.samples`) and the
  discriminator's evaluation-mode logits of the real batch (`eval.d_logits`) after the
  iteration; the metadata key `fixture` holds the configuration and the scalars (losses, mean D
  outputs, the finetune's quality statistics and weights) as JSON.

The model is written here from the specification (docs of stages/gan and
/work/shared/specs/gan.md), with PyTorch's own layers where PyTorch has them: `nn.Linear`,
`nn.ConvTranspose3d`/`nn.Conv3d` (kernel 4, stride 2, padding 1), `nn.BatchNorm3d` (momentum
0.1, eps 1e-5, unbiased running variance), `F.binary_cross_entropy_with_logits` and
`torch.optim.Adam` (betas 0.5, 0.999, eps 1e-8). Minibatch discrimination (Salimans et al.
2016) has no PyTorch layer and is written from the paper and its reference implementation:
T = θ · exp(s) / ‖θ‖₂ (norm over the input axis A), M = f·T, o_b(i) = Σ_{j≠i} exp(−‖M_ib − M_jb‖₁)
+ bias_b, output [f, o].

Every input and starting tensor is a float32 value; the computation runs in float64, so the
expected numbers are the exact answer for the float32 inputs to ~1e-15 and the Rust test
measures the float32 error of the Rust implementation. The script also runs PyTorch in float32
from the same state and prints its own distance to the float64 answer, which says what 1e-5
relative asks of a float32 implementation.
"""
import json
import pathlib

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from safetensors.numpy import save_file

ROOT = pathlib.Path(__file__).resolve().parent.parent
OUT = ROOT / "stages/gan/tests/fixtures/torch_step"
K = 4
BETAS = (0.5, 0.999)
ADAM_EPS = 1e-8
LEAKY = 0.2


class MinibatchDiscrimination(nn.Module):
    def __init__(self, a, b, c):
        super().__init__()
        self.theta = nn.Parameter(torch.zeros(a, b, c))
        self.log_scale = nn.Parameter(torch.zeros(b, c))
        self.bias = nn.Parameter(torch.zeros(b))

    def forward(self, f):
        t = self.theta * (self.log_scale.exp() / self.theta.norm(dim=0))
        m = torch.einsum("na,abc->nbc", f, t)
        l1 = (m.unsqueeze(1) - m.unsqueeze(0)).abs().sum(-1)  # (N, N, B)
        n = f.shape[0]
        others = (1.0 - torch.eye(n, dtype=f.dtype)).unsqueeze(-1)
        o = (torch.exp(-l1) * others).sum(1) + self.bias
        return torch.cat([f, o], 1)


class Generator(nn.Module):
    def __init__(self, arch):
        super().__init__()
        g = arch["g_widths"]
        self.g0 = g[0]
        self.fc = nn.Linear(arch["z_dim"], 64 * g[0])
        self.bn = nn.ModuleList([nn.BatchNorm3d(c) for c in g])
        self.up = nn.ModuleList(
            [nn.ConvTranspose3d(g[i - 1], g[i], K, 2, 1, bias=False) for i in range(1, len(g))]
            + [nn.ConvTranspose3d(g[-1], 1, K, 2, 1, bias=True)]
        )

    def forward(self, z):
        h = F.relu(self.bn[0](self.fc(z).view(-1, self.g0, 4, 4, 4)))
        for up, bn in zip(self.up[:-1], self.bn[1:]):
            h = F.relu(bn(up(h)))
        # Kept for the conditioning of the output bias's gradient (see `output_bias_condition`).
        self.pre = self.up[-1](h)
        return torch.sigmoid(self.pre)

    def named(self):
        """Our checkpoint names → tensors (parameters and running statistics)."""
        out = {"generator.fc.weight": self.fc.weight, "generator.fc.bias": self.fc.bias}
        for i, bn in enumerate(self.bn):
            out.update(bn_names(f"generator.bn{i}", bn))
        for i, up in enumerate(self.up, start=1):
            out[f"generator.deconv{i}.weight"] = up.weight
            if up.bias is not None:
                out[f"generator.deconv{i}.bias"] = up.bias
        return out


class Discriminator(nn.Module):
    def __init__(self, arch):
        super().__init__()
        d = arch["d_widths"]
        first_bn = arch["d_first_batch_norm"]
        self.conv = nn.ModuleList(
            [
                nn.Conv3d(1 if i == 0 else d[i - 1], d[i], K, 2, 1, bias=(i == 0 and not first_bn))
                for i in range(len(d))
            ]
        )
        self.bn = nn.ModuleDict(
            {str(i): nn.BatchNorm3d(d[i]) for i in range(len(d)) if i > 0 or first_bn}
        )
        a = d[-1] * 64
        b, c = arch["mbd_kernels"], arch["mbd_kernel_dim"]
        self.mbd = MinibatchDiscrimination(a, b, c)
        self.fc = nn.Linear(a + b, 1)

    def forward(self, x):
        h = x
        for i, conv in enumerate(self.conv):
            h = conv(h)
            if str(i) in self.bn:
                h = self.bn[str(i)](h)
            h = F.leaky_relu(h, LEAKY)
        return self.fc(self.mbd(h.flatten(1))).squeeze(1)

    def named(self):
        out = {}
        for i, conv in enumerate(self.conv, start=1):
            out[f"discriminator.conv{i}.weight"] = conv.weight
            if conv.bias is not None:
                out[f"discriminator.conv{i}.bias"] = conv.bias
            if str(i - 1) in self.bn:
                out.update(bn_names(f"discriminator.bn{i}", self.bn[str(i - 1)]))
        out["discriminator.mbd.theta"] = self.mbd.theta
        out["discriminator.mbd.log_scale"] = self.mbd.log_scale
        out["discriminator.mbd.bias"] = self.mbd.bias
        out["discriminator.fc.weight"] = self.fc.weight
        out["discriminator.fc.bias"] = self.fc.bias
        return out


def bn_names(prefix, bn):
    return {
        f"{prefix}.weight": bn.weight,
        f"{prefix}.bias": bn.bias,
        f"{prefix}.running_mean": bn.running_mean,
        f"{prefix}.running_var": bn.running_var,
    }


def is_param(name):
    return not (name.endswith("running_mean") or name.endswith("running_var"))


class Model:
    """Both networks and both optimizers, in one dtype, from a state of float32 numpy arrays."""

    def __init__(self, arch, state, dtype, lr_g, lr_d):
        self.g = Generator(arch).to(dtype)
        self.d = Discriminator(arch).to(dtype)
        self.dtype = dtype
        with torch.no_grad():
            for name, t in self.tensors().items():
                t.copy_(torch.from_numpy(state[name]).to(dtype))
        self.opt_g = self.adam(self.g, lr_g, state, state["step_g"])
        self.opt_d = self.adam(self.d, lr_d, state, state["step_d"])

    def tensors(self):
        return {**self.g.named(), **self.d.named()}

    def adam(self, net, lr, state, step):
        named = {n: p for n, p in net.named().items() if is_param(n)}
        opt = torch.optim.Adam(list(named.values()), lr=lr, betas=BETAS, eps=ADAM_EPS)
        if step > 0:
            for n, p in named.items():
                opt.state[p] = {
                    "step": torch.tensor(float(step)),
                    # Copies: Adam updates its moments in place.
                    "exp_avg": torch.from_numpy(state[f"adam.m.{n}"]).to(self.dtype).clone(),
                    "exp_avg_sq": torch.from_numpy(state[f"adam.v.{n}"]).to(self.dtype).clone(),
                }
        return opt

    def state(self):
        """The state as float32 arrays (the checkpoint's tensors), with step counts."""
        out = {n: f32(t) for n, t in self.tensors().items()}
        for opt, net, key in [(self.opt_g, self.g, "step_g"), (self.opt_d, self.d, "step_d")]:
            steps = {int(s["step"]) for s in opt.state.values()} or {0}
            assert len(steps) == 1
            out[key] = steps.pop()
            for n, p in net.named().items():
                if not is_param(n):
                    continue
                s = opt.state.get(p)
                out[f"adam.m.{n}"] = f32(s["exp_avg"]) if s else np.zeros(p.shape, np.float32)
                out[f"adam.v.{n}"] = f32(s["exp_avg_sq"]) if s else np.zeros(p.shape, np.float32)
        return out

    def step(self, opt, net, loss):
        """Gradient of `loss` in `net`'s parameters (the other network frozen), then Adam."""
        params = {n: p for n, p in net.named().items() if is_param(n)}
        extra = [self.g.pre] if net is self.g else []
        grads = torch.autograd.grad(loss, list(params.values()) + extra)
        if extra:
            self.output_bias_condition = output_bias_condition(grads[-1])
        for p, g in zip(params.values(), grads):
            p.grad = g
        opt.step()
        return {n: g.detach().clone() for n, g in zip(params, grads)}

    def d_half(self, real, fake, cfg, gated):
        """The discriminator's half: its loss on the real and the detached generated batch."""
        lr, lf = self.d(real), self.d(fake.detach())
        loss = F.binary_cross_entropy_with_logits(
            lr, torch.full_like(lr, cfg["real_label"])
        ) + F.binary_cross_entropy_with_logits(lf, torch.zeros_like(lf))
        pr, pf = torch.sigmoid(lr), torch.sigmoid(lf)
        m = lr.shape[0]
        accuracy = ((pr > 0.5).sum() + (pf < 0.5).sum()).item() / (2 * m)
        update = (not gated) or accuracy < cfg["d_accuracy_gate"]
        grads = self.step(self.opt_d, self.d, loss) if update else {}
        scalars = {
            "loss_d": loss.item(),
            "d_real": pr.mean().item(),
            "d_fake": pf.mean().item(),
            "d_updated": update,
            "d_accuracy": accuracy,
        }
        return scalars, grads

    def train_iteration(self, z, real, cfg):
        """`train_gan`: D step (gated by its accuracy), then the non-saturating G step."""
        self.g.train()
        self.d.train()
        fake = self.g(z)
        scalars, grads = self.d_half(real, fake, cfg, gated=True)
        self.d.requires_grad_(False)
        lg = self.d(fake)
        loss_g = F.binary_cross_entropy_with_logits(lg, torch.ones_like(lg))
        grads.update(self.step(self.opt_g, self.g, loss_g))
        self.d.requires_grad_(True)
        scalars["loss_g"] = loss_g.item()
        return scalars, grads

    def pg_iteration(self, z, real, cfg, offset):
        """`pg_finetune` (Algorithm 1, paper weights, minimize): q of the train-mode objects,
        w = clip(1 − (q − mean q)/std q, 0, 2) (population std), G step on
        −(1/m) Σ wᵢ log D(G(zᵢ)), then the D step on the same batches, every iteration."""
        self.g.train()
        self.d.train()
        fake = self.g(z)
        q = offset + fake.detach().flatten(1).mean(1).double()
        mean, std = q.mean(), q.std(unbiased=False)
        w = (1.0 - (q - mean) / std).clamp(0.0, 2.0) if std > 0 else torch.ones_like(q)
        self.d.requires_grad_(False)
        lg = self.d(fake)
        loss_g = F.binary_cross_entropy_with_logits(lg, torch.ones_like(lg), weight=w.to(self.dtype))
        grads = self.step(self.opt_g, self.g, loss_g)
        self.d.requires_grad_(True)
        d_g = torch.sigmoid(lg).detach().double()
        corr = ((d_g - d_g.mean()) * (q - mean)).mean() / (d_g.std(unbiased=False) * std)
        scalars, d_grads = self.d_half(real, fake, cfg, gated=False)
        grads.update(d_grads)
        scalars.update(
            {
                "loss_g": loss_g.item(),
                "quality_mean": mean.item(),
                "quality_std": std.item(),
                "quality_d_corr": corr.item(),
                "effective_batch": (w.sum() ** 2 / (w * w).sum()).item(),
                "weight_mean": w.mean().item(),
                "weights": [float(v) for v in w],
            }
        )
        return scalars, grads

    def eval_outputs(self, eval_z, real):
        self.g.eval()
        self.d.eval()
        with torch.no_grad():
            return self.g(eval_z), self.d(real)


def output_bias_condition(delta):
    """The generator's output bias gets the sum of the loss gradient over every output voxel of
    the batch (m·r³ terms of both signs). Its condition number Σ|δ| / |Σ δ| says how much of the
    float32 rounding of the terms survives the cancellation."""
    delta = delta.double()
    return (delta.abs().sum() / delta.sum().abs()).item()


def f32(t):
    return t.detach().to(torch.float32).numpy().copy()


def shapes(arch):
    """(name, shape) of every model tensor, as in `Architecture::tensor_shapes`."""
    return {n: tuple(t.shape) for n, t in {**Generator(arch).named(), **Discriminator(arch).named()}.items()}


def spec_init(arch, rng):
    """The specification's initialization: conv and linear weights N(0, 0.02), γ ~ N(1, 0.02),
    biases and β 0, θ ~ N(0, 0.05), log-scale 0, minibatch bias −1, running mean 0 and var 1."""
    state = {}
    for name, shape in shapes(arch).items():
        leaf = name.rsplit(".", 1)[1]
        if name.endswith("mbd.theta"):
            v = rng.normal(0.0, 0.05, shape)
        elif name.endswith("mbd.bias"):
            v = np.full(shape, -1.0)
        elif leaf == "running_var":
            v = np.ones(shape)
        elif leaf == "weight" and ".bn" in name:
            v = rng.normal(1.0, 0.02, shape)
        elif leaf == "weight":
            v = rng.normal(0.0, 0.02, shape)
        else:
            v = np.zeros(shape)
        state[name] = v.astype(np.float32)
    return state


def perturb(state, rng):
    """Moves every tensor off its initial constant (biases, β, log-scales, running statistics),
    so that no term of the gradient is trivially zero and minibatch discrimination's closeness
    values are of order one."""
    out = dict(state)
    for name, v in state.items():
        leaf = name.rsplit(".", 1)[1]
        if name.endswith("mbd.log_scale"):
            v = rng.normal(-2.0, 0.3, v.shape)
        elif name.endswith("mbd.bias"):
            v = rng.normal(-1.0, 0.2, v.shape)
        elif leaf == "running_mean":
            v = rng.normal(0.0, 0.1, v.shape)
        elif leaf == "running_var":
            v = rng.uniform(0.5, 1.5, v.shape)
        elif leaf == "bias":
            v = v + rng.normal(0.0, 0.05, v.shape)
        out[name] = np.asarray(v, dtype=np.float32)
    return out


def boxes(rng, m, r):
    """m binary voxel grids, each an axis-aligned box of random extent."""
    x = np.zeros((m, 1, r, r, r), np.float32)
    for i in range(m):
        lo = rng.integers(0, r // 2, 3)
        hi = lo + rng.integers(2, r // 2 + 1, 3)
        x[i, 0, lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]] = 1.0
    return x


def noise(rng, m, zd):
    return rng.uniform(-1.0, 1.0, (m, zd)).astype(np.float32)


def with_adam(state, arch, step_g=0, step_d=0):
    out = dict(state)
    for name, shape in shapes(arch).items():
        if is_param(name):
            out.setdefault(f"adam.m.{name}", np.zeros(shape, np.float32))
            out.setdefault(f"adam.v.{name}", np.zeros(shape, np.float32))
    out["step_g"], out["step_d"] = step_g, step_d
    return out


def t64(a):
    return torch.from_numpy(a).double()


def rel(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-30))


def run(kind, arch, state, cfg, inputs):
    """The iteration in float64 (the expected numbers) and in float32 (for the report)."""
    results = {}
    for dtype in (torch.float64, torch.float32):
        model = Model(arch, state, dtype, cfg["lr_g"], cfg["lr_d"])
        z, real = torch.from_numpy(inputs["input.z"]).to(dtype), torch.from_numpy(inputs["input.real"]).to(dtype)
        if kind == "train":
            scalars, grads = model.train_iteration(z, real, cfg)
        else:
            offset = torch.from_numpy(inputs["input.quality_offset"]).double()
            scalars, grads = model.pg_iteration(z, real, cfg, offset)
        samples, logits = model.eval_outputs(torch.from_numpy(inputs["input.eval_z"]).to(dtype), real)
        scalars["output_bias_condition"] = model.output_bias_condition
        results[dtype] = (scalars, grads, model.state(), samples, logits)
    return results


def write_case(case, kind, arch, state, cfg, inputs, note):
    results = run(kind, arch, state, cfg, inputs)
    scalars, grads, after, samples, logits = results[torch.float64]
    s32, g32, a32, x32, l32 = results[torch.float32]
    worst = {
        "grad": max(rel(g32[n], grads[n].numpy()) for n in grads),
        "after": max(rel(a32[n], after[n]) for n in shapes(arch)),
        "samples": rel(x32.numpy(), samples.numpy()),
        "loss": max(abs(s32[k] - scalars[k]) / abs(scalars[k]) for k in ("loss_d", "loss_g")),
    }
    print(f"{case}: d_updated {scalars['d_updated']}, accuracy {scalars['d_accuracy']}")
    print(f"  PyTorch float32 against float64, max relative error: {worst}")
    for n in sorted(grads):
        g = grads[n].numpy()
        print(f"  grad {n}: max |g| {np.abs(g).max():.2e}, float32 error {rel(g32[n], g):.1e}")
    tensors = dict(inputs)
    # The real objects are binary: stored as bytes.
    tensors["input.real"] = inputs["input.real"].astype(np.uint8)
    tensors.update({f"grad.{n}": g.numpy().astype(np.float32) for n, g in grads.items()})
    for name in shapes(arch):
        tensors[f"after.{name}"] = after[name]
        if is_param(name):
            tensors[f"after.adam.v.{name}"] = after[f"adam.v.{name}"]
    tensors["eval.samples"] = f32(samples)
    tensors["eval.d_logits"] = f32(logits)
    meta = {
        "kind": kind,
        "note": note,
        "config": cfg,
        "scalars": scalars,
        "steps_after": {"generator": after["step_g"], "discriminator": after["step_d"]},
        "torch": torch.__version__,
    }
    OUT.mkdir(parents=True, exist_ok=True)
    save_file(tensors, str(OUT / f"{case}.expected.safetensors"), metadata={"fixture": json.dumps(meta)})
    checkpoint = {n: v for n, v in state.items() if not n.startswith("step_")}
    ck_meta = {
        "format": "pipeline-gan/1",
        "architecture": json.dumps(arch, separators=(",", ":")),
        "iteration": str(cfg["iteration"]),
        "seed": "0",
        "adam.generator.step": str(state["step_g"]),
        "adam.discriminator.step": str(state["step_d"]),
    }
    save_file(checkpoint, str(OUT / f"{case}.checkpoint.safetensors"), metadata=ck_meta)


def config(m, lr_g, lr_d, iteration=0):
    return {
        "batch_size": m,
        "lr_g": lr_g,
        "lr_d": lr_d,
        "d_accuracy_gate": 0.8,
        "real_label": 0.8,
        "iteration": iteration,
    }


def arch(resolution, z_dim, g, d, b, c, first_bn):
    return {
        "resolution": resolution,
        "z_dim": z_dim,
        "g_widths": g,
        "d_widths": d,
        "mbd_kernels": b,
        "mbd_kernel_dim": c,
        "d_first_batch_norm": first_bn,
    }


def main():
    torch.use_deterministic_algorithms(True)
    rng = np.random.default_rng(20260517)

    # A: 16³, two layers each side (a hidden transposed convolution with batch norm),
    # batch norm after D's first convolution, B = 3 kernels of C = 2; the specification's
    # initialization, fresh Adam (its first step), the gate open.
    a = arch(16, 5, [4, 3], [3, 4], 3, 2, True)
    m = 4
    inputs = {
        "input.z": noise(rng, m, 5),
        "input.real": boxes(rng, m, 16),
        "input.eval_z": noise(rng, 2, 5),
    }
    write_case(
        "train_a",
        "train",
        a,
        with_adam(spec_init(a, rng), a),
        config(m, 2.5e-3, 1e-3),
        inputs,
        "fresh specification initialization, first Adam step",
    )

    # B: 8³, one layer each side, a bias instead of batch norm after D's first convolution,
    # B = 5 kernels of C = 3, batch 3; perturbed initial tensors (non-zero biases, running
    # statistics, minibatch log-scales), the specification's learning rates.
    b = arch(8, 6, [5], [4], 5, 3, False)
    m = 3
    inputs = {
        "input.z": noise(rng, m, 6),
        "input.real": boxes(rng, m, 8),
        "input.eval_z": noise(rng, 2, 6),
    }
    write_case(
        "train_b",
        "train",
        b,
        with_adam(perturb(spec_init(b, rng), rng), b),
        config(m, 2.5e-3, 1e-5),
        inputs,
        "perturbed initialization, first Adam step, the specification's learning rates",
    )

    # The finetune: A's architecture with B = 4 kernels of C = 3, from the state after three
    # plain PyTorch iterations of a perturbed initialization (Adam moments and step counts
    # non-trivial), batch 5, qualities q_i = offset_i + mean density of object i chosen so that
    # the weights clip at both 0 and 2.
    p = arch(16, 5, [4, 3], [3, 4], 4, 3, True)
    warm_cfg = config(4, 2.5e-3, 1e-3)
    state = with_adam(perturb(spec_init(p, rng), rng), p)
    for _ in range(3):
        model = Model(p, state, torch.float64, warm_cfg["lr_g"], warm_cfg["lr_d"])
        model.train_iteration(t64(noise(rng, 4, 5)), t64(boxes(rng, 4, 16)), warm_cfg)
        state = model.state()
    m = 5
    inputs = {
        "input.z": noise(rng, m, 5),
        "input.real": boxes(rng, m, 16),
        "input.eval_z": noise(rng, 2, 5),
        "input.quality_offset": np.array([-2.0, -1.5, 0.0, 1.5, 2.0], np.float32),
    }
    write_case(
        "pg",
        "pg",
        p,
        state,
        config(m, 2.5e-3, 1e-3, iteration=3),
        inputs,
        "from three plain iterations of a perturbed initialization; paper weights, minimize",
    )
    for f in sorted(OUT.iterdir()):
        print(f"{f.relative_to(ROOT)}: {f.stat().st_size} bytes")


if __name__ == "__main__":
    main()
