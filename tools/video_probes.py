#!/usr/bin/env python3
"""The action probes of the single-frame video model (specs/video.md, "What reproducing means"):
do reversed actions move the predicted arm the other way, and do doubled actions change the
prediction? Reads the predicted states of `predict_video` (`states_single.parquet`) and the true
frames (`frames_test_seen.parquet`) of a video run and prints, per step, the mean displacement
of the predicted end effector from its observed start under each probe, projected on the
direction the recorded actions moved the true arm, and the share of sequences where the reversed
probe's displacement points against it.

With `--frames` it also reads the predicted frames (`predictions_single.parquet`) and measures
the same displacements with the arm's position segmented from the pixels: the end effector is
the one whose rendered arm (the simulator's inverse kinematics and link widths, drawn as two
capsules from the base) best overlaps the frame's arm-coloured pixels (intersection over union,
a 4 cm grid refined to 2.5 mm). Checked first on the true frames against the simulator's ground
truth (the error in metres is printed); then the predicted frames' end effector is measured
from the segmented end effector of the last observed frame.

    python3 tools/video_probes.py results/video-quick [--frames]
"""

import sys

import numpy as np
import pyarrow.parquet as pq


# The arm as video::sim draws it (sim/mod.rs, sim/render.rs): base, link lengths, half widths,
# and its colours (upper arm, forearm, joint, pusher).
N = 64
BASE = np.array([0.0, -0.62])
LINK = 0.55
HALF_UPPER, HALF_FORE = 0.0375, 0.0275
ARM_COLOURS = np.array([[88, 90, 98], [125, 128, 138], [45, 45, 50], [30, 30, 34]], float)
_R, _C = np.mgrid[0:N, 0:N]
PIXELS = np.stack([-0.5 + (_C + 0.5) / N, 0.5 - (_R + 0.5) / N], -1).reshape(-1, 2)


def elbow(ee):
    """The elbow for end effectors `ee` (…, 2): video::sim::arm::inverse_kinematics."""
    d = ee - BASE
    r = np.clip(np.linalg.norm(d, axis=-1), 1e-4, 2 * LINK - 1e-4)
    q2 = -np.arccos(np.clip((r * r - 2 * LINK * LINK) / (2 * LINK * LINK), -1, 1))
    q1 = np.arctan2(d[..., 1], d[..., 0]) - np.arctan2(LINK * np.sin(q2), LINK + LINK * np.cos(q2))
    return BASE + LINK * np.stack([np.cos(q1), np.sin(q1)], -1)


def segment_distance(a, b):
    """Distance of every pixel centre to the segments a→b, one row per segment (K, N·N)."""
    ab = b - a
    t = ((PIXELS[None] - a[:, None]) * ab[:, None]).sum(-1) / (ab * ab).sum(-1)[:, None]
    q = a[:, None] + np.clip(t, 0, 1)[..., None] * ab[:, None]
    return np.linalg.norm(PIXELS[None] - q, axis=-1)


def arm_overlap(mask, candidates):
    """Intersection over union of the arm drawn at each candidate end effector with `mask`."""
    el = elbow(candidates)
    base = np.broadcast_to(BASE, candidates.shape)
    drawn = (segment_distance(base, el) < HALF_UPPER + 0.5 / N) | (
        segment_distance(el, candidates) < HALF_FORE + 0.5 / N
    )
    return (drawn & mask[None]).sum(1) / np.maximum((drawn | mask[None]).sum(1), 1)


COARSE = np.stack(np.meshgrid(*[np.arange(-0.48, 0.49, 0.04)] * 2), -1).reshape(-1, 2)


def segmented_end_effector(image, tolerance=30.0):
    """The end effector (m) whose drawn arm best matches the arm-coloured pixels, or None."""
    rgb = np.frombuffer(image, np.uint8).reshape(-1, 3).astype(float)
    mask = np.linalg.norm(rgb[:, None] - ARM_COLOURS[None], axis=-1).min(1) < tolerance
    if mask.sum() < 5:
        return None
    best = COARSE[np.argmax(arm_overlap(mask, COARSE))]
    for step in (0.01, 0.0025):
        grid = np.stack(np.meshgrid(*[np.arange(-4, 5) * step] * 2), -1).reshape(-1, 2) + best
        best = grid[np.argmax(arm_overlap(mask, grid))]
    return best


def segmented(folder):
    """The probes measured on the pixels: the arm segmented from the predicted frames."""
    frames = pq.read_table(f"{folder}/frames_test_seen.parquet", columns=["seq_id", "t", "state", "image"]).to_pydict()
    preds = pq.read_table(f"{folder}/predictions_single.parquet").to_pydict()
    true = {(s, t): (np.array(v[:2]), im) for s, t, v, im in zip(frames["seq_id"], frames["t"], frames["state"], frames["image"])}
    wanted = set()
    for seq, c, t in zip(preds["seq_id"], preds["context_t"], preds["t"]):
        wanted |= {(seq, c), (seq, t)}
    seg = {k: segmented_end_effector(true[k][1]) for k in sorted(wanted)}
    errors = [np.linalg.norm(seg[k] - true[k][0]) for k in seg if seg[k] is not None]
    print(f"\nSegmentation on {len(errors)} true frames against the simulator's state: median error "
          f"{np.median(errors):.4f} m, 90th percentile {np.percentile(errors, 90):.4f} m, largest {np.max(errors):.4f} m "
          f"({len(seg) - len(errors)} frames without arm pixels)\n")
    rows = {}
    for model, probe, seq, c, t, step, image in zip(
        preds["model"], preds["probe"], preds["seq_id"], preds["context_t"], preds["t"], preds["step"], preds["image"]
    ):
        rows[(model, probe, seq, step)] = (c, t, segmented_end_effector(image))
    print("| step | true arm moved (m) | segmented from the predicted frames, along it: true | reversed | double | reversed against it | true-action prediction's error (m) |")
    print("|---|---|---|---|---|---|---|")
    for step in sorted({k[3] for k in rows}):
        moved, along, against, error = [], {"true": [], "reversed": [], "double": []}, [], []
        for (model, probe, seq, s), (c, t, _) in rows.items():
            if s != step or probe != "true" or seg[(seq, c)] is None:
                continue
            d = true[(seq, t)][0] - true[(seq, c)][0]
            if np.linalg.norm(d) < 1e-4:
                continue
            u = d / np.linalg.norm(d)
            moved.append(np.linalg.norm(d))
            start = seg[(seq, c)]
            for q in along:
                p = rows.get((model, q, seq, s), (None, None, None))[2]
                if p is not None:
                    along[q].append(float(np.dot(p - start, u)))
                    if q == "true":
                        error.append(np.linalg.norm(p - true[(seq, t)][0]))
                    if q == "reversed":
                        against.append(np.dot(p - start, u) < 0)
        mean = lambda v: f"{np.mean(v):+.3f}" if v else "–"
        share = f"{np.mean(against):.0%}" if against else "–"
        print(f"| {step} | {np.mean(moved):.3f} | {mean(along['true'])} | {mean(along['reversed'])} | {mean(along['double'])} | {share} (n {len(against)}) | {np.median(error):.3f} |")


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
    args = [a for a in sys.argv[1:] if a != "--frames"]
    folder = args[0] if args else "results/video-quick"
    main(folder)
    if "--frames" in sys.argv[1:]:
        segmented(folder)
