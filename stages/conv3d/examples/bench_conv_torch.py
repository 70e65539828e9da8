"""PyTorch peer of bench_conv.rs: conv3d / conv_transpose3d forward + backward, same layers.

python3 bench_conv_torch.py [--threads N] [--reps R] [--layers all|paper]
prints one JSON object per layer (median seconds over the repetitions, after one warm-up).
"""
import argparse
import json
import time

import torch
import torch.nn.functional as F

LAYERS = [
    ("conv3d_64_128_16", False, 64, 64, 128, 16),
    ("convT_128_64_8", True, 64, 128, 64, 8),
    ("conv3d_1_64_32", False, 64, 1, 64, 32),
    ("conv3d_128_256_8", False, 64, 128, 256, 8),
    ("convT_256_128_4", True, 64, 256, 128, 4),
    ("convT_64_1_16", True, 64, 64, 1, 16),
]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--layers", default="all")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    layers = LAYERS[:2] if a.layers == "paper" else LAYERS
    for name, transpose, n, cin, cout, size in layers:
        k = 4
        x = (torch.rand(n, cin, size, size, size) - 0.5).requires_grad_()
        wshape = (cin, cout, k, k, k) if transpose else (cout, cin, k, k, k)
        w = ((torch.rand(*wshape) - 0.5) * 0.02).requires_grad_()
        osz = size * 2 if transpose else size // 2
        g = torch.rand(n, cout, osz, osz, osz) - 0.5
        fwd, total, cpu = [], [], []
        for _ in range(a.reps + 1):
            x.grad = None
            w.grad = None
            c0 = time.process_time()
            t0 = time.perf_counter()
            if transpose:
                y = F.conv_transpose3d(x, w, stride=2, padding=1)
            else:
                y = F.conv3d(x, w, stride=2, padding=1)
            t1 = time.perf_counter()
            (y * g).sum().backward()
            t2 = time.perf_counter()
            cpu.append(time.process_time() - c0)
            fwd.append(t1 - t0)
            total.append(t2 - t0)
        fwd, total, cpu = sorted(fwd[1:]), sorted(total[1:]), sorted(cpu[1:])
        print(json.dumps({
            "impl": "torch-" + torch.__version__, "layer": name, "threads": a.threads, "batch": n,
            "forward_s": fwd[len(fwd) // 2], "forward_backward_s": total[len(total) // 2],
            "forward_backward_cpu_s": cpu[len(cpu) // 2],
        }), flush=True)


if __name__ == "__main__":
    main()
