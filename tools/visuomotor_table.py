#!/usr/bin/env python3
"""The seed's success table beside ours, as Markdown, from a visuomotor run's results.

    python3 tools/visuomotor_table.py results/visuomotor-quick

Reads success_teacher, success_rl, success_bilstm, success_none and success_expert (Parquet,
the `success` tables of `evaluate_policy`) and prints, per object of the pick task, the seed's
columns (benign; with disturbances; with the RL module; with the BiLSTM variant, the last three
over the physical and visual conditions together) as "successes/episodes" beside the seed's
percentages, then the same for push and the orderings of specs/visuomotor.md. Needs pyarrow.
"""
import sys
from pathlib import Path

import pyarrow.parquet as pq

# The seed's table (pick-up task), per object: benign, disturbances, RL module, BiLSTM (%).
SEED = {
    "bowl": ("red bowl", 75, 70, 75, 75),
    "towel": ("white towel", 75, 70, 75, 80),
    "ball": ("blue ball", 60, 60, 65, 65),
    "plate": ("yellow plate", 50, 50, 65, 55),
    "dumbbell": ("black dumbbell", 80, 75, 80, 80),
    "box": ("red (box)", 40, 40, 45, 45),
}
MEAN = (63.4, 61.7, 65, 66.7)
DISTURBED = {"physical", "visual"}


def rows(folder, name):
    path = Path(folder) / f"success_{name}.parquet"
    if not path.exists():
        return None
    return pq.read_table(path).to_pylist()


def count(table, task, object_=None, conditions=None):
    s = e = 0
    for r in table or []:
        if r["task"] != task or (object_ and r["object"] != object_):
            continue
        if conditions and r["condition"] not in conditions:
            continue
        s += r["successes"]
        e += r["episodes"]
    return s, e


def cell(se):
    s, e = se
    return f"{s}/{e}" if e else "—"


def main():
    folder = sys.argv[1] if len(sys.argv) > 1 else "results/visuomotor-quick"
    t = {n: rows(folder, n) for n in ["teacher", "rl", "bilstm", "none", "expert"]}
    for task in ["pick", "push"]:
        print(f"\n{task}: ours (successes/episodes) and, for pick, the seed's %\n")
        print("| object | benign | with disturbances | with RL module | with BiLSTM | no attention, benign | no attention, disturbed | expert, benign |")
        print("|---|---|---|---|---|---|---|---|")
        objects = sorted({r["object"] for r in t["teacher"] or []}, key=list(SEED).index)
        for o in objects + [None]:
            label = "mean" if o is None else o
            seed = MEAN if o is None else SEED[o][1:]
            cols = [
                count(t["teacher"], task, o, {"benign"}),
                count(t["teacher"], task, o, DISTURBED),
                count(t["rl"], task, o, DISTURBED),
                count(t["bilstm"], task, o, DISTURBED),
                count(t["none"], task, o, {"benign"}),
                count(t["none"], task, o, DISTURBED),
                count(t["expert"], task, o, {"benign"}),
            ]
            out = [cell(c) for c in cols]
            if task == "pick":
                out[:4] = [f"{x} (seed {p} %)" for x, p in zip(out[:4], seed)]
            print(f"| {label} | " + " | ".join(out) + " |")


if __name__ == "__main__":
    main()
