#!/usr/bin/env python3
"""The action probes of the single-frame video model (specs/video.md, "What reproducing means"):
do reversed actions move the predicted arm the other way, and do doubled actions change the
prediction? Reads the predicted states of `predict_video` (`states_single.parquet`) and the true
frames (`frames_test_seen.parquet`) of a video run and prints, per step, the mean displacement
of the predicted end effector from its observed start under each probe, projected on the
direction the recorded actions moved the true arm, and the share of sequences where the reversed
probe's displacement points against it.

    python3 tools/video_probes.py results/video-quick
"""

import sys

import numpy as np
import pyarrow.parquet as pq


def main(folder):
    states = pq.read_table(f"{folder}/states_single.parquet").to_pydict()
    frames = pq.read_table(f"{folder}/frames_test_seen.parquet", columns=["seq_id", "t", "state"]).to_pydict()
    truth = {(s, t): np.array(v[:2]) for s, t, v in zip(frames["seq_id"], frames["t"], frames["state"])}
    rows = {}
    for model, probe, seq, t, step, x, y in zip(
        states["model"], states["probe"], states["seq_id"], states["t"], states["step"], states["x"], states["y"]
    ):
        rows[(model, probe, seq, step)] = (t, np.array([x, y]))
    start = 6
    print("| step | true arm moved (m) | predicted along it: true | reversed | double | reversed against it |")
    print("|---|---|---|---|---|---|")
    steps = sorted({k[3] for k in rows})
    for step in steps:
        moved, along, against = [], {"true": [], "reversed": [], "double": []}, []
        for (model, probe, seq, s), (t, p) in rows.items():
            if s != step or probe != "true":
                continue
            s0 = truth[(seq, start)]
            d = truth[(seq, t)] - s0
            norm = np.linalg.norm(d)
            if norm < 1e-4:
                continue
            u = d / norm
            moved.append(norm)
            for q in along:
                if (model, q, seq, s) in rows:
                    along[q].append(float(np.dot(rows[(model, q, seq, s)][1] - s0, u)))
            if (model, "reversed", seq, s) in rows:
                against.append(np.dot(rows[(model, "reversed", seq, s)][1] - s0, u) < 0)
        mean = lambda v: f"{np.mean(v):+.3f}" if v else "–"
        share = f"{np.mean(against):.0%}" if against else "–"
        print(f"| {step} | {np.mean(moved):.3f} | {mean(along['true'])} | {mean(along['reversed'])} | {mean(along['double'])} | {share} (n {len(against)}) |")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "results/video-quick")
