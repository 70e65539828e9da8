#!/usr/bin/env python3
"""Sharpness of video predictions (specs/video.md, "What reproducing means": hybrid L2 + adv
predictions are sharper than CDNA-L2 ones, their mean image-gradient magnitude closer to the
ground truth's). Prints, per step, the mean absolute horizontal + vertical finite difference of
the predicted images of each predictions file and of the true frames they predict.

    python3 tools/video_sharpness.py results/video-quick predictions_cdna predictions_cdna_l2
"""

import sys

import numpy as np
import pyarrow.parquet as pq


def grad(img):
    x = img.astype(np.float64) / 255.0
    return float(np.abs(np.diff(x, axis=0)).mean() + np.abs(np.diff(x, axis=1)).mean())


def main(folder, names):
    frames = pq.read_table(f"{folder}/frames_test_seen.parquet", columns=["seq_id", "t", "image"]).to_pydict()
    n = int(round((len(frames["image"][0]) / 3) ** 0.5))
    truth = {(s, t): np.frombuffer(im, np.uint8).reshape(n, n, 3) for s, t, im in zip(frames["seq_id"], frames["t"], frames["image"])}
    table = {}
    for name in names:
        p = pq.read_table(f"{folder}/{name}.parquet").to_pydict()
        for probe, seq, t, step, im in zip(p["probe"], p["seq_id"], p["t"], p["step"], p["image"]):
            if probe != "true":
                continue
            img = np.frombuffer(im, np.uint8).reshape(n, n, 3)
            table.setdefault(step, {}).setdefault(name, []).append(grad(img))
            table[step].setdefault("truth", []).append(grad(truth[(seq, t)]))
    print("| step | truth | " + " | ".join(names) + " |")
    print("|---|---|" + "---|" * len(names))
    for step in sorted(table):
        row = table[step]
        print(f"| {step} | {np.mean(row['truth']):.4f} | " + " | ".join(f"{np.mean(row[k]):.4f}" for k in names) + " |")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2:])
