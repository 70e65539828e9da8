#!/usr/bin/env python3
"""The PyTorch peer of stages/visuomotor/examples/bench_vaegan.rs: the VAE-GAN of
`stages/visuomotor/src/model/vaegan/` (nets.rs, layers.rs, objective.rs, mod.rs; the
self-attention of `nn/attention.rs`, the spectral norm of `nn/spectral.rs`), layer for layer, and
the same training iteration as `VaeGan::train_step`, timed on the CPU in float32 with
`torch.set_num_threads(T)` and one inter-op thread. Prints one JSON object.

    /tmp/torchv/bin/python tools/torch_vaegan.py [--batch 16] [--iters 5] [--warmup 2] \\
        [--threads T] [--width 1]

The network (channels round(k·d), at least 1; S = 64; latent 64; 6 objects, 5 colours):
- E: 3×3 convs (padding 1) 3→16d /2, 16d, →32d /2, 32d, 32d residual (h + layer(h)), then the
  7-channel one-hot map (a linear layer 11→7 tiled over 16×16) concatenated, →64d /2, 64d, 64d
  residual, →128d /2; LeakyReLU(0.2) after each, batch norm (no conv bias) from the second conv,
  a conv bias on the first; linear heads μ and log σ (2048d→64, bias), log σ = 4·tanh(raw/4);
  z = μ + σ·ε.
- G: linear 64→(S/16)²·128d with batch norm (over features) and ReLU; 2×2/2 transposed convs
  128d→64d, 64d→32d, 32d→16d, each with batch norm + ReLU and followed by a 3×3 residual
  refinement (conv + batch norm + ReLU, h + refine(input)) whose input at 1/8 resolution is h
  concatenated with G's own one-hot map (linear 11→7); self-attention after the second
  refinement (16×16, 32d channels); a 2×2/2 transposed conv 16d→6 with bias, tanh.
- D: 4×4/2 convs (padding 1, bias) 3→16d, →32d, a 3×3 residual 32d, self-attention (16×16),
  →64d, a 3×3 residual 64d (its output is the feature-matching map), →128d; LeakyReLU(0.2), no
  batch norm; two heads (masked, full), each two linear layers 2048d→1+6 and 2048d→1+5.
- `sagan`: spectral norm on every conv and linear layer of G and D (not E, not the attention
  blocks' f, g, h, as ours), one power iteration per forward in training mode; weights seen as
  (dim 0, rest), so a transposed conv's (C_in, C_out·k·k) matrix as ours
  (`spectral_norm(..., dim=0)`; PyTorch's default for transposed convs would be dim 1).
- Self-attention (Zhang et al.): f, g (C→C/8), h (C→C) as matrix products with biases over the
  H·W positions, s = fᵀg, softmax over the attended positions, o = h·β, y = γ·o + x, γ from 0.

The iteration: E(x) → z, G(z) (reconstruction), G(prior) (prior sample); the D step on both heads
(real masked / full frames against the detached reconstructions and prior samples concatenated
in one batch): hinge relu(1 − s_real) + relu(1 + s_fake) on the realness
s = logsumexp(object logits[1:]) − object logit[0] + the same for colours, plus the
cross-entropy of the real frames over the real classes; Adam(lr 4e-4, β 0.9, 0.999). Then the
E/G step: 0.01·KL + MSE(G masked, teacher-masked) + 0.1·MSE(G(E(G full)), G.detach()) (the
cycle; E's log σ head computed and unused, as ours) + 0.01·Σ_heads Σ_fakes 0.5·(−mean s_fake +
CE over the real classes) + 0.1·feature matching (squared difference of the batch means of D's
res3 features, real full frames (detached) against the reconstructed full frames); Adam(lr 1e-4,
β 0.9, 0.999) over E and G. Every D forward runs in training mode (a power iteration each), as
ours; during the E/G step D's parameters take no gradient (`requires_grad_(False)`, as ours
freezes D there), so neither side computes D's weight gradients in the E/G backward. Differences
from ours: weights are PyTorch's initializers then resampled N(0, 0.02²) (ours: seeded per name),
so the losses differ in value, not in cost; PyTorch's parametrized spectral norm keeps its own v
vector between steps (ours recomputes v from u, the same single power iteration).
"""
import argparse
import json
import statistics
import time

import torch
import torch.nn as nn
import torch.nn.functional as F
from torch.nn.utils.parametrizations import spectral_norm

MAP = 7
OBJECTS, COLOURS = 6, 5
LATENT = 64
S = 64
BOUND = 4.0


class Layer(nn.Module):
    """A conv / transposed conv / linear layer, its batch norm (replacing the bias) or bias, its
    activation, and spectral norm when `sn`."""

    def __init__(self, kind, cin, cout, k, stride, bn, act, sn):
        super().__init__()
        if kind == "conv":
            op = nn.Conv2d(cin, cout, k, stride, 1, bias=not bn)
            norm = nn.BatchNorm2d(cout) if bn else None
        elif kind == "deconv":
            op = nn.ConvTranspose2d(cin, cout, k, stride, 0, bias=not bn)
            norm = nn.BatchNorm2d(cout) if bn else None
        else:
            op = nn.Linear(cin, cout, bias=not bn)
            norm = nn.BatchNorm1d(cout) if bn else None
        with torch.no_grad():
            op.weight.normal_(0.0, 0.02)
            if op.bias is not None:
                op.bias.zero_()
            if norm is not None:
                norm.weight.normal_(1.0, 0.02)
                norm.bias.zero_()
        self.op = spectral_norm(op, dim=0) if sn else op
        self.norm = norm
        self.act = act

    def forward(self, x):
        h = self.op(x)
        if self.norm is not None:
            h = self.norm(h)
        if self.act == "lrelu":
            return F.leaky_relu(h, 0.2)
        if self.act == "relu":
            return F.relu(h)
        return h


class SelfAttention(nn.Module):
    def __init__(self, c):
        super().__init__()
        key = c // 8
        w = lambda rows: nn.Parameter(torch.randn(rows, c) * 0.02)
        self.w_f, self.w_g, self.w_h = w(key), w(key), w(c)
        self.b_f = nn.Parameter(torch.zeros(key))
        self.b_g = nn.Parameter(torch.zeros(key))
        self.b_h = nn.Parameter(torch.zeros(c))
        self.gamma = nn.Parameter(torch.zeros(1))

    def forward(self, x):
        n, c, h, w = x.shape
        flat = x.reshape(n, c, h * w)
        f = torch.matmul(self.w_f, flat) + self.b_f.unsqueeze(1)
        g = torch.matmul(self.w_g, flat) + self.b_g.unsqueeze(1)
        hv = torch.matmul(self.w_h, flat) + self.b_h.unsqueeze(1)
        s = torch.matmul(f.transpose(1, 2), g)  # s[n, i, j] = f_i · g_j
        beta = torch.softmax(s, dim=-2)
        o = torch.matmul(hv, beta)
        return (o * self.gamma + flat).reshape(n, c, h, w)


def one_hot_map(layer, one_hots, size):
    m = layer(one_hots)
    n, c = m.shape
    return m.reshape(n, c, 1, 1).expand(n, c, size, size).contiguous()


class Encoder(nn.Module):
    def __init__(self, ch):
        super().__init__()
        c16, c32, c64, c128 = ch(16), ch(32), ch(64), ch(128)
        L = lambda cin, cout, s, bn: Layer("conv", cin, cout, 3, s, bn, "lrelu", False)
        self.layers = nn.ModuleList([
            L(3, c16, 2, False), L(c16, c16, 1, True), L(c16, c32, 2, True), L(c32, c32, 1, True),
            L(c32, c32, 1, True),  # res1
            L(c32 + MAP, c64, 2, True), L(c64, c64, 1, True),
            L(c64, c64, 1, True),  # res2
            L(c64, c128, 2, True),
        ])
        self.residual = {4, 7}
        flat = c128 * (S // 16) ** 2
        self.map = Layer("linear", OBJECTS + COLOURS, MAP, 0, 0, False, None, False)
        self.mu = Layer("linear", flat, LATENT, 0, 0, False, None, False)
        self.log_sigma = Layer("linear", flat, LATENT, 0, 0, False, None, False)

    def forward(self, x, one_hots):
        h = x
        for i, layer in enumerate(self.layers):
            out = layer(h)
            h = h + out if i in self.residual else out
            if i == 4:
                h = torch.cat([h, one_hot_map(self.map, one_hots, h.shape[2])], 1)
        flat = h.flatten(1)
        return self.mu(flat), torch.tanh(self.log_sigma(flat) / BOUND) * BOUND


class Generator(nn.Module):
    def __init__(self, ch, sn):
        super().__init__()
        c16, c32, c64, c128 = ch(16), ch(32), ch(64), ch(128)
        self.base, self.c128 = S // 16, c128
        self.fc = Layer("linear", LATENT, self.base**2 * c128, 0, 0, True, "relu", sn)
        up = lambda cin, cout: Layer("deconv", cin, cout, 2, 2, True, "relu", sn)
        self.ups = nn.ModuleList([up(c128, c64), up(c64, c32), up(c32, c16)])
        ref = lambda cin, cout: Layer("conv", cin, cout, 3, 1, True, "relu", sn)
        self.refines = nn.ModuleList([ref(c64 + MAP, c64), ref(c32, c32), ref(c16, c16)])
        self.map = Layer("linear", OBJECTS + COLOURS, MAP, 0, 0, False, None, sn)
        self.out = Layer("deconv", c16, 6, 2, 2, False, None, sn)
        self.attention = SelfAttention(max(c32, 8))

    def forward(self, z, one_hots):
        n = z.shape[0]
        h = self.fc(z).reshape(n, self.c128, self.base, self.base)
        for i in range(3):
            h = self.ups[i](h)
            inp = torch.cat([h, one_hot_map(self.map, one_hots, h.shape[2])], 1) if i == 0 else h
            h = h + self.refines[i](inp)
            if i == 1:
                h = self.attention(h)
        return torch.tanh(self.out(h))


class Discriminator(nn.Module):
    def __init__(self, ch, sn):
        super().__init__()
        c16, c32, c64, c128 = ch(16), ch(32), ch(64), ch(128)
        down = lambda cin, cout: Layer("conv", cin, cout, 4, 2, False, "lrelu", sn)
        res = lambda c: Layer("conv", c, c, 3, 1, False, "lrelu", sn)
        self.conv1, self.conv2, self.res2 = down(3, c16), down(c16, c32), res(c32)
        self.conv3, self.res3, self.conv4 = down(c32, c64), res(c64), down(c64, c128)
        self.attention = SelfAttention(max(c32, 8))
        flat = c128 * (S // 16) ** 2
        lin = lambda k: Layer("linear", flat, 1 + k, 0, 0, False, None, sn)
        self.heads = nn.ModuleList([nn.ModuleList([lin(OBJECTS), lin(COLOURS)]) for _ in range(2)])

    def forward(self, x, head):
        h = self.conv2(self.conv1(x))
        h = self.attention(h + self.res2(h))
        h = self.conv3(h)
        features = h = h + self.res3(h)
        flat = self.conv4(h).flatten(1)
        objects, colours = self.heads[head]
        return objects(flat), colours(flat), features


def realness(logits):
    return torch.logsumexp(logits[:, 1:], 1) - logits[:, 0]


def score(j):
    return realness(j[0]) + realness(j[1])


def real_classes(j, objects, colours):
    return F.cross_entropy(j[0][:, 1:], objects) + F.cross_entropy(j[1][:, 1:], colours)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--iters", type=int, default=5)
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--width", type=float, default=1.0)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    torch.set_num_interop_threads(1)
    torch.manual_seed(0)

    def ch(k):  # VaeGanConfig::ch: round(k·d) (halves away from zero, as Rust's), at least 1
        return max(1, int(k * args.width + 0.5))

    enc, gen, dis = Encoder(ch), Generator(ch, True), Discriminator(ch, True)
    n = args.batch
    frames = torch.rand(n, 3, S, S) * 2 - 1
    masked = frames.clone()
    masked[..., : S // 2] = -1.0
    objects = torch.arange(n) % OBJECTS
    colours = (torch.arange(n) * 2) % COLOURS
    one_hots = torch.cat([F.one_hot(objects, OBJECTS), F.one_hot(colours, COLOURS)], 1).float()
    eg_params = list(enc.parameters()) + list(gen.parameters())
    opt_eg = torch.optim.Adam(eg_params, lr=1e-4, betas=(0.9, 0.999), eps=1e-8)
    opt_d = torch.optim.Adam(dis.parameters(), lr=4e-4, betas=(0.9, 0.999), eps=1e-8)
    for m in (enc, gen, dis):
        m.train()

    def step():
        mu, log_sigma = enc(frames, one_hots)
        z = mu + log_sigma.exp() * torch.randn_like(mu)
        out = gen(z, one_hots)
        sampled = gen(torch.randn_like(mu), one_hots)
        rec_m, rec_f = out[:, :3], out[:, 3:]
        pri_m, pri_f = sampled[:, :3], sampled[:, 3:]

        # D step, on detached fakes.
        d_loss = 0.0
        for head, real, rec, pri in [(0, masked, rec_m, pri_m), (1, frames, rec_f, pri_f)]:
            r = dis(real, head)
            f = dis(torch.cat([rec.detach(), pri.detach()], 0), head)
            d_loss = d_loss + (
                F.relu(1 - score(r)).mean() + F.relu(1 + score(f)).mean() + real_classes(r, objects, colours)
            )
        opt_d.zero_grad(set_to_none=True)
        d_loss.backward()
        opt_d.step()

        # E/G step.
        kl = (0.5 * (mu.pow(2) + (2 * log_sigma).exp() - 1) - log_sigma).mean()
        reconstruction = (rec_m - masked).pow(2).mean()
        mu2, _ = enc(rec_f, one_hots)
        again = gen(mu2, one_hots)
        cycle = (again - out.detach()).pow(2).mean()
        for q in dis.parameters():
            q.requires_grad_(False)
        adv = 0.0
        fm = None
        for head, fakes, real in [(0, (rec_m, pri_m), masked), (1, (rec_f, pri_f), frames)]:
            for i, fake in enumerate(fakes):
                j = dis(fake, head)
                adv = adv + 0.5 * (-score(j).mean() + real_classes(j, objects, colours))
                if head == 1 and i == 0:
                    r = dis(real, head)
                    fm = (r[2].detach().mean(0) - j[2].mean(0)).pow(2).mean()
        eg_loss = 0.01 * kl + reconstruction + 0.1 * cycle + 0.01 * adv + 0.1 * fm
        opt_eg.zero_grad(set_to_none=True)
        eg_loss.backward()
        opt_eg.step()
        for q in dis.parameters():
            q.requires_grad_(True)
        return {
            "d": d_loss.item(), "kl": kl.item(), "reconstruction": reconstruction.item(),
            "cycle": cycle.item(), "adv": adv.item(), "feature_matching": fm.item(),
        }

    for _ in range(args.warmup):
        step()
    wall = []
    c0 = time.process_time()
    for _ in range(args.iters):
        t0 = time.perf_counter()
        losses = step()
        wall.append(time.perf_counter() - t0)
    cpu = (time.process_time() - c0) / args.iters
    count = lambda ps: sum(q.numel() for q in ps)
    print(json.dumps(dict(
        impl="pytorch " + torch.__version__,
        threads=torch.get_num_threads(),
        interop_threads=torch.get_num_interop_threads(),
        mkldnn=torch.backends.mkldnn.is_available(),
        freeze_d_in_eg_step=True,
        batch=n,
        width=args.width,
        iterations=args.iters,
        warmup=args.warmup,
        wall_s=wall,
        median_s=statistics.median(wall),
        mean_s=statistics.fmean(wall),
        cpu_s_per_iteration=cpu,
        eg_params=count(eg_params),
        d_params=count(dis.parameters()),
        last_losses=losses,
    )))


if __name__ == "__main__":
    main()
