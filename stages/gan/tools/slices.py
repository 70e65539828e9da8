"""Max-projections along z of the grids that examples/train_tiny.rs writes: top rows real
objects, bottom rows samples (white = density 1), and the mean losses per tenth of the run.

    python3 stages/gan/tools/slices.py OUT_DIR
"""
import csv
import sys

import numpy as np
from PIL import Image

out = sys.argv[1]
res = 16
rows = []
for name in ("real", "samples"):
    g = np.fromfile(f"{out}/{name}.f32", dtype="<f4").reshape(-1, res, res, res)  # (n, z, y, x)
    proj = g.max(axis=1)  # along z
    mid = g[:, res // 2]  # the middle z slice
    rows.append(np.concatenate([np.pad(p, 1, constant_values=0.3) for p in proj], axis=1))
    rows.append(np.concatenate([np.pad(p, 1, constant_values=0.3) for p in mid], axis=1))
img = np.concatenate(rows, axis=0)
Image.fromarray((img * 255).astype(np.uint8)).resize((img.shape[1] * 4, img.shape[0] * 4), Image.NEAREST).save(f"{out}/slices.png")
log = list(csv.DictReader(open(f"{out}/log.csv")))
tenth = max(1, len(log) // 10)
for i in range(0, len(log), tenth):
    part = log[i:i + tenth]
    m = lambda k: sum(float(r[k]) for r in part) / len(part)
    print(f"it {part[0]['iteration']:>5}-{part[-1]['iteration']:>5}: loss_d {m('loss_d'):.3f} loss_g {m('loss_g'):.3f} d_real {m('d_real'):.3f} d_fake {m('d_fake'):.3f}")
print(f"{out}/slices.png")
