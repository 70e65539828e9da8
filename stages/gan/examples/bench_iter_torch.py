"""The PyTorch peer of bench_iter.rs: the same model (paper widths, 32^3, batch 64, minibatch
discrimination B=100, C=5 with weight-normalized T, self-pairs excluded, bias init -1), the same
iteration (D step on 64 real + 64 generated objects, then the non-saturating G step with the
discriminator's parameters frozen), Adam(beta1=0.5). Prints one JSON object.

    python3 bench_iter_torch.py [iterations] [threads]
"""
import json
import sys
import time

import torch
import torch.nn as nn
import torch.nn.functional as F


class MinibatchDiscrimination(nn.Module):
    def __init__(self, a, b, c):
        super().__init__()
        self.theta = nn.Parameter(torch.randn(a, b, c) * 0.05)
        self.log_scale = nn.Parameter(torch.zeros(b, c))
        self.bias = nn.Parameter(torch.full((b,), -1.0))

    def forward(self, x):
        a, b, c = self.theta.shape
        norm = self.theta.pow(2).sum(0).sqrt().reshape(1, b * c)
        scale = self.log_scale.exp().reshape(1, b * c) / norm
        m = (x @ self.theta.reshape(a, b * c) * scale).reshape(-1, b, c)
        l1 = (m.unsqueeze(1) - m.unsqueeze(0)).abs().sum(3)
        n = x.shape[0]
        mask = (1.0 - torch.eye(n)).unsqueeze(2)
        o = (torch.exp(-l1) * mask).sum(1) + self.bias
        return torch.cat([x, o], 1)


class G(nn.Module):
    def __init__(self, z=200, w=(256, 128, 64)):
        super().__init__()
        self.w0 = w[0]
        self.fc = nn.Linear(z, 64 * w[0])
        self.bn0 = nn.BatchNorm3d(w[0])
        layers = []
        for i in range(1, len(w)):
            layers += [nn.ConvTranspose3d(w[i - 1], w[i], 4, 2, 1, bias=False), nn.BatchNorm3d(w[i]), nn.ReLU()]
        layers += [nn.ConvTranspose3d(w[-1], 1, 4, 2, 1, bias=True), nn.Sigmoid()]
        self.net = nn.Sequential(*layers)

    def forward(self, z):
        h = F.relu(self.bn0(self.fc(z).view(-1, self.w0, 4, 4, 4)))
        return self.net(h)


class D(nn.Module):
    def __init__(self, w=(64, 128, 256), b=100, c=5):
        super().__init__()
        layers = []
        cin = 1
        for cout in w:
            layers += [nn.Conv3d(cin, cout, 4, 2, 1, bias=False), nn.BatchNorm3d(cout), nn.LeakyReLU(0.2)]
            cin = cout
        self.net = nn.Sequential(*layers)
        a = w[-1] * 64
        self.mbd = MinibatchDiscrimination(a, b, c)
        self.fc = nn.Linear(a + b, 1)

    def forward(self, x):
        return self.fc(self.mbd(self.net(x).flatten(1))).flatten()


def main():
    iterations = int(sys.argv[1]) if len(sys.argv) > 1 else 3
    threads = int(sys.argv[2]) if len(sys.argv) > 2 else 2
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    g, d = G(), D()
    for m in list(g.modules()) + list(d.modules()):
        if isinstance(m, (nn.Conv3d, nn.ConvTranspose3d, nn.Linear)):
            nn.init.normal_(m.weight, 0.0, 0.02)
        if isinstance(m, nn.BatchNorm3d):
            nn.init.normal_(m.weight, 1.0, 0.02)
            nn.init.zeros_(m.bias)
    opt_g = torch.optim.Adam(g.parameters(), lr=0.0025, betas=(0.5, 0.999))
    opt_d = torch.optim.Adam(d.parameters(), lr=1e-5, betas=(0.5, 0.999))
    data = (torch.rand(64, 1, 32, 32, 32) < 0.1).float()

    def step():
        z = torch.rand(64, 200) * 2 - 1
        fake = g(z)
        opt_d.zero_grad(set_to_none=True)
        lr, lf = d(data), d(fake.detach())
        loss_d = F.binary_cross_entropy_with_logits(lr, torch.full_like(lr, 0.8)) + \
            F.binary_cross_entropy_with_logits(lf, torch.zeros_like(lf))
        loss_d.backward()
        opt_d.step()
        for p in d.parameters():
            p.requires_grad_(False)
        opt_g.zero_grad(set_to_none=True)
        lg = d(fake)
        loss_g = F.binary_cross_entropy_with_logits(lg, torch.ones_like(lg))
        loss_g.backward()
        opt_g.step()
        for p in d.parameters():
            p.requires_grad_(True)

    step()
    wall = []
    cpu0 = time.process_time()
    for _ in range(iterations):
        t = time.perf_counter()
        step()
        wall.append(time.perf_counter() - t)
    cpu = (time.process_time() - cpu0) / iterations
    print(json.dumps({
        "impl": f"pytorch {torch.__version__}",
        "threads": torch.get_num_threads(),
        "iterations": iterations,
        "wall_s": wall,
        "mean_wall_s": sum(wall) / len(wall),
        "cpu_s_per_iteration": cpu,
    }))


if __name__ == "__main__":
    main()
