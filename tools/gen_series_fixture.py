#!/usr/bin/env python3
"""Writes stages/fixtures/series_numpy.json: reference numbers from numpy for the `summary` and
`histogram` stage kinds (statistics, shared-range histograms, continuous and integer modes).

Scores are stored as the bit patterns of their float64 values (so that they reach the Rust test
exactly); expected results as JSON numbers, compared with a tolerance.

Run from the repository root: python3 tools/gen_series_fixture.py
"""

import json
import struct

import numpy as np

BINS = 30
MODE_BINS = 30


def bits(values):
    return [struct.unpack("<Q", struct.pack("<d", float(v)))[0] for v in values]


def stats(values, integer):
    v = np.asarray(values, dtype=np.float64)
    if integer:
        uniq, counts = np.unique(v, return_counts=True)
        mode = float(uniq[np.argmax(counts)])  # np.unique sorts: argmax takes the smallest on ties
    else:
        counts, edges = np.histogram(v, bins=MODE_BINS)
        i = int(np.argmax(counts))
        mode = float(0.5 * (edges[i] + edges[i + 1]))
    return {
        "n": int(v.size),
        "mean": float(v.mean()),
        "std": float(v.std(ddof=1)),
        "median": float(np.median(v)),
        "mode": mode,
        "min": float(v.min()),
        "max": float(v.max()),
    }


def main():
    rng = np.random.default_rng(20240607)
    # Like the paper's grasp qualities: two overlapping, positive, continuous series.
    pg = np.abs(rng.normal(0.000886, 0.000263, size=567))
    plain = np.abs(rng.normal(0.001013, 0.000315, size=567))
    # Like component counts: integer-valued.
    comp_pg = rng.poisson(5.13, size=300).astype(np.float64)
    comp_plain = rng.poisson(14.86, size=300).astype(np.float64)

    series = {"pg": pg, "plain": plain, "comp_pg": comp_pg, "comp_plain": comp_plain}
    integer = {"pg": False, "plain": False, "comp_pg": True, "comp_plain": True}

    out = {"bins": BINS, "mode_bins": MODE_BINS, "series": {}, "histograms": []}
    for name, v in series.items():
        out["series"][name] = {"bits": bits(v), "stats": stats(v, integer[name])}

    for group in (["pg", "plain"], ["comp_pg", "comp_plain"]):
        lo = min(series[g].min() for g in group)
        hi = max(series[g].max() for g in group)
        entry = {"series": group, "range": None, "edges": None, "counts": {}, "density": {}}
        for g in group:
            counts, edges = np.histogram(series[g], bins=BINS, range=(lo, hi))
            density, _ = np.histogram(series[g], bins=BINS, range=(lo, hi), density=True)
            entry["edges"] = [float(e) for e in edges]
            entry["counts"][g] = [int(c) for c in counts]
            entry["density"][g] = [float(d) for d in density]
        out["histograms"].append(entry)

    # An explicit range that leaves values out on both sides.
    lo, hi = 0.0005, 0.0012
    entry = {"series": ["pg", "plain"], "range": [lo, hi], "edges": None, "counts": {}, "density": {}}
    for g in ("pg", "plain"):
        counts, edges = np.histogram(series[g], bins=BINS, range=(lo, hi))
        density, _ = np.histogram(series[g], bins=BINS, range=(lo, hi), density=True)
        entry["edges"] = [float(e) for e in edges]
        entry["counts"][g] = [int(c) for c in counts]
        entry["density"][g] = [float(d) for d in density]
    out["histograms"].append(entry)

    with open("stages/fixtures/series_numpy.json", "w") as f:
        json.dump(out, f, indent=None, separators=(",", ":"))
        f.write("\n")


if __name__ == "__main__":
    main()
