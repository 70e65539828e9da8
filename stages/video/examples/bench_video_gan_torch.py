"""The PyTorch peer of bench_video_gan.rs: the single-frame DNA GAN and the multi-frame CDNA GAN
of `stages/video/src/model/{single.rs,multi/}`, layer for layer from their module docs (channels
max(1, round(c * width)), the same kernels, strides, paddings, output paddings, batch norms,
ReLU / LeakyReLU(0.2) placement, biases only where ours has them, the DNA softmax and
edge-replicated k x k expectation, the CDNA kernel normalization, per-image correlation and
masks, the skip connection), and the same training iteration as `VideoTrainer::train_step_on`:
G forward; D step on BCE(D(real), 0.9) + BCE(D(detached fake), 0), weight clipping of every
discriminator parameter but the batch norms to +-0.01; G step on lambda_lp * mean|G - y|^p
(+ lambda_state * MSE of the state, single-frame) + lambda_adv * BCE(D(G), 1) with D frozen;
Adam(beta1=0.5, beta2=0.999, eps=1e-8). float32 on the CPU. Prints one JSON object.

    python bench_video_gan_torch.py MODEL WIDTH BATCH ITERS --threads N
"""
import argparse
import json
import math
import statistics
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

RELU_SHIFT = 1e-12
SA = 10
STATE = 5


def same_padding(k):
    lo = (k - 1) // 2
    return lo, k - 1 - lo


def pad_same(frame, k):
    lo, hi = same_padding(k)
    return F.pad(frame, (lo, hi, lo, hi), mode="replicate")


def dna(frame, weights, k):
    """out[n,c,y,x] = sum_ij weights[n, i*k+j, y, x] * frame[n, c, y+i-lo, x+j-lo], edge-replicated."""
    n, c, h, w = frame.shape
    cols = F.unfold(pad_same(frame, k), k).view(n, c, k * k, h, w)
    return (cols * weights.unsqueeze(1)).sum(2)


def cdna(frame, kernels):
    """frame (N, C, H, W), kernels (N, K, k, k) -> (N, K, C, H, W): each image's channels correlated
    with its own K kernels (one grouped convolution: the channels as the batch, the images as groups)."""
    n, c, h, w = frame.shape
    _, q, kh, kw = kernels.shape
    x = pad_same(frame, kh).transpose(0, 1)  # (C, N, H', W')
    y = F.conv2d(x, kernels.reshape(n * q, 1, kh, kw), groups=n)  # (C, N*K, H, W)
    return y.view(c, n, q, h, w).permute(1, 2, 0, 3, 4)


def normalize_kernels(k):
    s = F.relu(k - RELU_SHIFT) + RELU_SHIFT
    return s / s.sum((-1, -2), keepdim=True)


def conv_bn(conv, bn, act):
    return nn.Sequential(conv, bn, act)


class SingleG(nn.Module):
    def __init__(self, c, k):
        super().__init__()
        self.k = k
        relu = nn.ReLU

        def down5(i, o):
            return conv_bn(nn.Conv2d(i, o, 5, 2, 2, bias=False), nn.BatchNorm2d(o), relu())

        def up5(i, o):
            return conv_bn(nn.ConvTranspose2d(i, o, 5, 2, 2, output_padding=1, bias=False), nn.BatchNorm2d(o), relu())

        self.encoder = nn.Sequential(down5(3, c(32)), down5(c(32), c(64)), down5(c(64), c(128)), down5(c(128), c(256)))
        self.middle = nn.Sequential(up5(c(256) + SA, c(128)), up5(c(128), c(128)))
        self.state = nn.Sequential(
            conv_bn(nn.Conv2d(c(128), c(64), 3, 2, 1, bias=False), nn.BatchNorm2d(c(64)), relu()),
            conv_bn(nn.Conv2d(c(64), c(32), 3, 2, 1, bias=False), nn.BatchNorm2d(c(32)), relu()),
            nn.Conv2d(c(32), STATE, 4, bias=True),
        )
        self.frame = nn.Sequential(
            up5(c(128), c(128)), nn.ConvTranspose2d(c(128), k * k, 5, 2, 2, output_padding=1, bias=True)
        )

    def forward(self, frames, sa):
        frame, a = frames[:, 0], sa[:, 0]
        h = self.encoder(frame)
        h = torch.cat([h, a[:, :, None, None].expand(-1, -1, h.shape[2], h.shape[3])], 1)
        h = self.middle(h)
        s = self.state(h).reshape(-1, 1, STATE)
        m = torch.softmax(self.frame(h), 1)
        return dna(frame, m, self.k).unsqueeze(1), s


class SingleD(nn.Module):
    def __init__(self, c):
        super().__init__()
        lrelu = lambda: nn.LeakyReLU(0.2)

        def down5(i, o):
            return conv_bn(nn.Conv2d(i, o, 5, 2, 2, bias=False), nn.BatchNorm2d(o), lrelu())

        self.frames = nn.Sequential(nn.Conv2d(6, c(64), 5, 2, 2, bias=True), lrelu(), down5(c(64), c(128)))
        self.joint = nn.Sequential(
            down5(c(128) + SA, c(128)), down5(c(128), c(256)), down5(c(256), c(512)), nn.Conv2d(c(512), 1, 2, bias=True)
        )

    def forward(self, frames, sa, future):
        h = self.frames(torch.cat([frames[:, 0], future[:, 0]], 1))
        a = sa[:, 0]
        h = torch.cat([h, a[:, :, None, None].expand(-1, -1, h.shape[2], h.shape[3])], 1)
        return self.joint(h).flatten()


def conv3(i, o, kernel, stride, padding=(0, 1, 1), bias=False):
    return nn.Conv3d(i, o, kernel, stride, padding, bias=bias)


class CdnaG(nn.Module):
    def __init__(self, c, kernels, k):
        super().__init__()
        self.K, self.k = kernels, k
        relu = nn.ReLU
        enc = [
            (3, c(32), (1, 3, 3), (1, 2, 2)),
            (c(32), c(64), (1, 3, 3), (1, 1, 1)),
            (c(64), c(128), (1, 3, 3), (1, 2, 2)),
            (c(128), c(256), (1, 3, 3), (1, 1, 1)),
            (c(256), c(256), (2, 3, 3), (2, 2, 2)),
        ]
        self.encoder = nn.ModuleList(conv_bn(conv3(i, o, kk, s), nn.BatchNorm3d(o), relu()) for i, o, kk, s in enc)
        self.c5 = c(256)
        self.dense = nn.Linear(self.c5 * 64 + 4 * SA, kernels * 4 * k * k, bias=True)

        def up(i, o):
            return conv_bn(
                nn.ConvTranspose3d(i, o, (1, 4, 4), (1, 2, 2), (0, 1, 1), bias=False), nn.BatchNorm3d(o), relu()
            )

        self.deconv1 = conv_bn(nn.ConvTranspose3d(self.c5 + 4 * SA, c(256), (4, 1, 1), bias=False), nn.BatchNorm3d(c(256)), relu())
        self.deconv2 = up(c(256), c(128))
        self.deconv3 = up(c(128), c(64))
        self.deconv4 = up(c(64) + 2 * c(32), c(32))
        self.masks = nn.Conv3d(c(32), kernels + 1, 1, bias=True)

    def forward(self, frames, sa):
        n = frames.shape[0]
        context = frames[:, :2].transpose(1, 2)  # (N, 3, 2, H, W)
        last = frames[:, 1]
        a = sa[:, 1:5].reshape(n, 4 * SA)
        h = context
        skip = None
        for i, layer in enumerate(self.encoder):
            h = layer(h)
            if i == 0:
                skip = h
        kernels = self.dense(torch.cat([h.flatten(1), a], 1))
        kernels = normalize_kernels(kernels.view(n, self.K, 4, self.k, self.k))
        h = torch.cat([h, a[:, :, None, None, None].expand(-1, -1, 1, 8, 8)], 1)
        h = self.deconv3(self.deconv2(self.deconv1(h)))
        _, c1, t, sh, sw = skip.shape
        skip = skip.reshape(n, c1 * t, 1, sh, sw).expand(-1, -1, 4, -1, -1)
        h = self.deconv4(torch.cat([h, skip], 1))
        masks = torch.softmax(self.masks(h), 1)  # (N, K+1, 4, H, W)
        steps = []
        for t in range(4):
            cand = torch.cat([last.unsqueeze(1), cdna(last, kernels[:, :, t])], 1)  # (N, K+1, 3, H, W)
            steps.append((cand * masks[:, :, t].unsqueeze(2)).sum(1))
        return torch.stack(steps, 1), None


class MultiD(nn.Module):
    def __init__(self, c):
        super().__init__()
        lrelu = lambda: nn.LeakyReLU(0.2)
        self.conv1 = conv3(3 + SA, c(32), (1, 3, 3), (1, 2, 2), bias=True)
        layers = []
        for i, o in [(c(32), c(64)), (c(64), c(128)), (c(128), c(256))]:
            layers.append(conv_bn(conv3(i, o, 3, 2, 1), nn.BatchNorm3d(o), lrelu()))
        self.mid = nn.Sequential(*layers)
        self.conv5 = nn.Conv3d(c(256), 1, (1, 4, 4), bias=True)
        keep = torch.ones(6, SA)
        keep[5, STATE:] = 0.0
        self.register_buffer("keep", keep, persistent=False)

    def forward(self, frames, sa, future):
        n, _, _, h, w = frames.shape
        video = torch.cat([frames[:, :2], future], 1).transpose(1, 2)  # (N, 3, 6, H, W)
        a = (sa[:, :6] * self.keep).transpose(1, 2)[:, :, :, None, None].expand(-1, -1, -1, h, w)
        x = torch.cat([video, a], 1)
        x = F.leaky_relu(self.conv1(x), 0.2)
        return self.conv5(self.mid(x)).flatten()


def init(model):
    for m in model.modules():
        if isinstance(m, (nn.Conv2d, nn.Conv3d, nn.ConvTranspose2d, nn.ConvTranspose3d, nn.Linear)):
            nn.init.normal_(m.weight, 0.0, 0.02)
            if m.bias is not None:
                nn.init.zeros_(m.bias)
        if isinstance(m, (nn.BatchNorm2d, nn.BatchNorm3d)):
            nn.init.normal_(m.weight, 1.0, 0.02)
            nn.init.zeros_(m.bias)


def bce(logits, target):
    return F.binary_cross_entropy_with_logits(logits, torch.full_like(logits, target))


def main():
    p = argparse.ArgumentParser()
    p.add_argument("model", choices=["single_dna", "multi_cdna"])
    p.add_argument("width", type=float)
    p.add_argument("batch", type=int)
    p.add_argument("iters", type=int)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--warmup", type=int, default=2)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    torch.set_num_interop_threads(1)
    torch.manual_seed(0)

    def c(x):  # Architecture::channels: max(1, round(c * width)), halves away from zero as Rust's
        return max(1, int(math.floor(x * args.width + 0.5)))

    if args.model == "single_dna":
        g, d = SingleG(c, 5), SingleD(c)
        t, ctx, pred = 2, 1, 1
        lr, lam_lp, pw, lam_state = 1e-3, 0.05, 1, 1.0
    else:
        g, d = CdnaG(c, 10, 10), MultiD(c)
        t, ctx, pred = 6, 2, 4
        lr, lam_lp, pw, lam_state = 2e-4, 1.0, 2, 0.0
    init(g)
    init(d)
    n = args.batch
    frames = torch.rand(n, t, 3, 64, 64) * 2 - 1
    sa = torch.rand(n, t, SA) * 2 - 1
    future = frames[:, ctx : ctx + pred]
    opt_g = torch.optim.Adam(g.parameters(), lr=lr, betas=(0.5, 0.999), eps=1e-8)
    opt_d = torch.optim.Adam(d.parameters(), lr=lr, betas=(0.5, 0.999), eps=1e-8)
    # Every discriminator parameter but the batch norms' (ours: every variable not named `.bn`).
    clipped = [q for m in d.modules() if isinstance(m, (nn.Conv2d, nn.Conv3d)) for q in m.parameters(recurse=False)]
    g.train()
    d.train()

    def step():
        fake, states = g(frames, sa)
        opt_d.zero_grad(set_to_none=True)
        lr_, lf = d(frames, sa, future), d(frames, sa, fake.detach())
        loss_d = bce(lr_, 0.9) + bce(lf, 0.0)
        loss_d.item()
        loss_d.backward()
        opt_d.step()
        with torch.no_grad():
            for q in clipped:
                q.clamp_(-0.01, 0.01)
        diff = fake - future
        lp = diff.abs().mean() if pw == 1 else diff.pow(2).mean()
        loss = lam_lp * lp
        if states is not None and lam_state > 0:
            truth = sa[:, ctx : ctx + pred, :STATE]
            loss = loss + lam_state * (states - truth).pow(2).mean()
        for q in d.parameters():
            q.requires_grad_(False)
        lg = d(frames, sa, fake)
        loss = loss + bce(lg, 1.0)
        loss.item()
        opt_g.zero_grad(set_to_none=True)
        loss.backward()
        opt_g.step()
        for q in d.parameters():
            q.requires_grad_(True)
        return fake.shape

    for _ in range(args.warmup):
        shape = step()
    wall = []
    c0 = time.process_time()
    for _ in range(args.iters):
        t0 = time.perf_counter()
        step()
        wall.append(time.perf_counter() - t0)
    cpu = (time.process_time() - c0) / args.iters
    count = lambda m: sum(q.numel() for q in m.parameters())
    print(
        json.dumps(
            dict(
                impl="pytorch " + torch.__version__,
                threads=torch.get_num_threads(),
                interop_threads=torch.get_num_interop_threads(),
                mkldnn=torch.backends.mkldnn.is_available(),
                iterations=args.iters,
                warmup=args.warmup,
                wall_s=wall,
                median_s=statistics.median(wall),
                mean_s=statistics.fmean(wall),
                cpu_s_per_iteration=cpu,
                generator_params=count(g),
                discriminator_params=count(d),
                predicted_shape=list(shape),
            )
        )
    )


if __name__ == "__main__":
    main()
