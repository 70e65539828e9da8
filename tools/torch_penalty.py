#!/usr/bin/env python3
"""Writes stages/visuomotor/src/model/fixtures/penalty.json: the exact gradient penalties of
WGAN-GP, DRAGAN and the Cramér GAN on a tiny network and their gradients with respect to the
network's weights, by PyTorch's double backward. The Rust test (model::penalty) checks its
first-order finite-difference estimate against these numbers. Run once (the numbers are
committed, this script is not run by the tests):

    python3 -m venv /tmp/torchv && /tmp/torchv/bin/pip install torch
    /tmp/torchv/bin/python tools/torch_penalty.py

The network, written here from the papers: h(x) = W2 · tanh(W1 · x + b1) + b2 with x ∈ ℝ⁴,
5 hidden units and K outputs. The critic is
- `wgan_gp` and `dragan`: D(x) = h(x) with K = 1;
- `cramer` (Bellemare et al. 2017): f(x) = ‖h(x) − h(x'_g)‖ − ‖h(x)‖ with K = 3 and a fixed
  second generated batch x'_g.
The penalty is mean over the batch of (‖∇ₓ critic(x̂)‖ − 1)² at the points x̂ given in the
fixture (interpolates of real and fake for wgan_gp and cramer, perturbed real points for dragan;
the points themselves are drawn here and stored, so that both sides use the same ones).
Everything runs in float64.
"""
import json
import pathlib

import torch

torch.manual_seed(0)
OUT = pathlib.Path(__file__).resolve().parent.parent / "stages/visuomotor/src/model/fixtures/penalty.json"


def net(k):
    return {
        "w1": torch.randn(5, 4, dtype=torch.float64) * 0.8,
        "b1": torch.randn(5, dtype=torch.float64) * 0.3,
        "w2": torch.randn(k, 5, dtype=torch.float64) * 0.8,
        "b2": torch.randn(k, dtype=torch.float64) * 0.3,
    }


def h(p, x):
    return torch.tanh(x @ p["w1"].T + p["b1"]) @ p["w2"].T + p["b2"]


def penalty(critic, points, params):
    x = points.clone().requires_grad_(True)
    out = critic(x)
    (g,) = torch.autograd.grad(out.sum(), x, create_graph=True)
    value = ((g.norm(dim=1) - 1.0) ** 2).mean()
    keys = ["w1", "b1", "w2", "b2"]
    grads = torch.autograd.grad(value, [params[k] for k in keys], allow_unused=True)
    # An output bias never reaches ∇ₓ: its gradient is zero (None in PyTorch).
    grads = [torch.zeros_like(params[k]) if g is None else g for k, g in zip(keys, grads)]
    return value, grads, g.norm(dim=1)


def case(name, k, points_of):
    p = net(k)
    for v in p.values():
        v.requires_grad_(True)
    n = 6
    real = torch.randn(n, 4, dtype=torch.float64)
    fake = torch.randn(n, 4, dtype=torch.float64) * 0.5 + 0.3
    points, extra = points_of(real, fake)
    if name == "cramer":
        other = extra
        critic = lambda x: (h(p, x) - h(p, other)).norm(dim=1) - h(p, x).norm(dim=1)
    else:
        critic = lambda x: h(p, x).squeeze(1)
    value, grads, norms = penalty(critic, points, p)
    out = {
        "outputs": k,
        "points": points.tolist(),
        "penalty": value.item(),
        "gradient_norms": norms.tolist(),
        "params": {key: v.detach().tolist() for key, v in p.items()},
        "grads": {key: g.tolist() for key, g in zip(["w1", "b1", "w2", "b2"], grads)},
    }
    if name == "cramer":
        out["other"] = extra.tolist()
    return out


def interpolates(real, fake):
    eps = torch.rand(real.shape[0], 1, dtype=torch.float64)
    return eps * real + (1 - eps) * fake, None


def perturbed(real, fake):
    # DRAGAN: x + 0.5 · std(x) · U[0, 1] per coordinate.
    return real + 0.5 * real.std() * torch.rand_like(real), None


def cramer_points(real, fake):
    eps = torch.rand(real.shape[0], 1, dtype=torch.float64)
    other = torch.randn_like(fake) * 0.5 + 0.3
    return eps * real + (1 - eps) * fake, other


cases = {
    "wgan_gp": case("wgan_gp", 1, interpolates),
    "dragan": case("dragan", 1, perturbed),
    "cramer": case("cramer", 3, cramer_points),
}
OUT.parent.mkdir(parents=True, exist_ok=True)
OUT.write_text(json.dumps({"torch": torch.__version__, "cases": cases}, indent=1) + "\n")
print(OUT, {k: v["penalty"] for k, v in cases.items()})
