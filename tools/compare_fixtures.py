#!/usr/bin/env python3
"""Writes stages/tests/fixtures/compare.json: inputs and the numbers SciPy and numpy give for
them, for the tests of the `compare` stage kind (stages/src/compare/tests.rs). Run once:

    python3 -m venv /tmp/v && /tmp/v/bin/pip install scipy numpy blake3
    /tmp/v/bin/python tools/compare_fixtures.py

The bootstrap numbers come from an independent implementation of the resampling scheme that
stages/src/compare/stats.rs documents (indices from blake3 of seed, resample and draw as
little-endian u64s; numpy's default `linear` quantiles of the resampled means).
"""
import json
import pathlib

import blake3
import numpy as np
from scipy import stats

rng = np.random.default_rng(20261217)
out = {"scipy": __import__("scipy").__version__, "numpy": np.__version__}


def floats(a):
    return [float(x) for x in a]


# Welch's t-test.
welch = []
for n1, n2, shift in [(30, 45, 0.4), (3, 4, -1.0), (567, 567, -0.05), (12, 9, 0.0)]:
    a = rng.normal(1.0 + shift, 1.0 + 0.3 * rng.random(), n1).round(6)
    b = rng.normal(1.0, 1.0, n2).round(6)
    r = stats.ttest_ind(a, b, equal_var=False)
    welch.append({"a": floats(a), "b": floats(b), "t": float(r.statistic), "df": float(r.df), "p": float(r.pvalue)})
out["welch"] = welch

# Student's t quantiles.
out["t_ppf"] = [{"q": q, "df": df, "x": float(stats.t.ppf(q, df))} for q, df in [(0.975, 3.0), (0.975, 57.3), (0.9, 10.5), (0.995, 1000.0)]]

# Mann-Whitney U, scipy's default method ('auto').
mw = []
cases = [
    (rng.normal(0, 1, 5).round(4), rng.normal(0.5, 1, 7).round(4)),          # exact, no ties
    (rng.normal(0, 1, 4).round(4), rng.normal(0.3, 1, 20).round(4)),         # exact (one side <= 8)
    (rng.integers(0, 12, 40).astype(float), rng.integers(2, 14, 35).astype(float)),  # ties: asymptotic
    (rng.normal(0, 1, 60).round(5), rng.normal(0.2, 1, 50).round(5)),        # asymptotic, no ties
    (np.array([1.0, 2.0, 2.0, 3.0]), np.array([2.0, 3.0, 4.0])),             # small with ties: asymptotic
]
for a, b in cases:
    r = stats.mannwhitneyu(a, b, alternative="two-sided")
    mw.append({"a": floats(a), "b": floats(b), "u": float(r.statistic), "p": float(r.pvalue)})
out["mann_whitney"] = mw

# Sign test.
out["sign_test"] = [{"k": k, "n": n, "p": float(stats.binomtest(k, n, 0.5).pvalue)} for k, n in [(0, 5), (1, 5), (4, 5), (3, 6), (5, 10), (9, 12), (0, 1), (7, 7)]]


def index(seed, b, i, r):
    h = blake3.blake3(seed.to_bytes(8, "little") + b.to_bytes(8, "little") + i.to_bytes(8, "little")).digest()
    return int.from_bytes(h[:8], "little") % r


def bootstrap(values, resamples, seed, level):
    r = len(values)
    means = np.array([np.mean([values[index(seed, b, i, r)] for i in range(r)]) for b in range(resamples)])
    alpha = (1 - level) / 2
    return float(np.quantile(means, alpha)), float(np.quantile(means, 1 - alpha))


boot = []
for values, resamples, seed, level in [([-0.3, 0.1, -0.5, -0.2, 0.05], 2000, 7, 0.95), ([0.2, 0.4, -0.1], 500, 123, 0.9), ([1.5], 100, 0, 0.95)]:
    lo, hi = bootstrap(values, resamples, seed, level)
    boot.append({"values": values, "resamples": resamples, "seed": seed, "level": level, "low": lo, "high": hi, "first_indices": [index(seed, 0, i, len(values)) for i in range(len(values))]})
out["bootstrap"] = boot

# A whole comparison: three seeds, treatment shifted down; the compare stage's table.
treat, ctrl = {}, {}
for seed in [1, 2, 3]:
    treat[seed] = rng.normal(0.9, 0.3, 40 + seed).round(6)
    ctrl[seed] = rng.normal(1.0, 0.3, 38 + 2 * seed).round(6)
rows = []
for seed in [1, 2, 3]:
    a, b = treat[seed], ctrl[seed]
    w = stats.ttest_ind(a, b, equal_var=False)
    m = stats.mannwhitneyu(a, b, alternative="two-sided")
    sc = np.std(b, ddof=1)
    shift = (a.mean() - b.mean()) / sc
    se = np.sqrt(a.var(ddof=1) / len(a) + b.var(ddof=1) / len(b))
    half = stats.t.ppf(0.975, w.df) * se / sc
    rows.append({"seed": seed, "n_treatment": len(a), "n_control": len(b), "mean_treatment": float(a.mean()), "mean_control": float(b.mean()),
                 "std_treatment": float(a.std(ddof=1)), "std_control": float(sc), "shift_std": float(shift), "shift_low": float(shift - half),
                 "shift_high": float(shift + half), "welch_t": float(w.statistic), "welch_df": float(w.df), "welch_p": float(w.pvalue),
                 "mannwhitney_u": float(m.statistic), "mannwhitney_p": float(m.pvalue)})
shifts = [r["shift_std"] for r in rows]
lo, hi = bootstrap(shifts, 1000, 11, 0.95)
favoring = sum(1 for s in shifts if s < 0)
out["comparison"] = {
    "treatment": {str(k): floats(v) for k, v in treat.items()},
    "control": {str(k): floats(v) for k, v in ctrl.items()},
    "bootstrap": 1000, "seed": 11,
    "rows": rows,
    "pooled": {"shift_std": float(np.mean(shifts)), "shift_low": lo, "shift_high": hi, "sign_test_p": float(stats.binomtest(favoring, 3, 0.5).pvalue)},
}

path = pathlib.Path(__file__).resolve().parent.parent / "stages/tests/fixtures/compare.json"
path.write_text(json.dumps(out, indent=1) + "\n")
print(f"wrote {path}")
