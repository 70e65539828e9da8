#!/usr/bin/env python3
"""The README's table of a variants study (issue #13) from what `pipeline export` writes.

    pipeline export pipelines/quick-variants.yaml effect.table -o compare.csv
    pipeline export pipelines/quick-variants.yaml 'pg.log[*]' -o log_pg.csv
    pipeline export pipelines/quick-variants.yaml 'plain.log[*]' -o log_plain.csv
    python3 tools/study_table.py compare.csv log_pg.csv log_plain.csv

Prints one Markdown row per variant: the pooled shift of the evaluation's mean (treatment −
control, in control standard deviations) with its bootstrap 95% interval, how many seeds moved
the objective's way, the sign test, whether the interval excludes zero in the objective's
direction, and from the finetune logs averaged over seeds and iterations: the
batch quality's change from the first to the last 10 iterations (percent of the first), the correlation of D(G(z))
with q, the effective batch size and the share of iterations in which D updated. The control's
own log gives the same columns on the `constant weights` row. Standard library only.
"""

import csv
import statistics
import sys
from collections import defaultdict


def read(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def num(v):
    try:
        return float(v)
    except (TypeError, ValueError):
        return None


def mean(xs):
    xs = [x for x in xs if x is not None]
    return statistics.fmean(xs) if xs else None


def log_stats(rows, key):
    """Per group `key(row)`: averages over seeds and iterations of the log's diagnostics."""
    runs = defaultdict(list)
    for r in rows:
        runs[(key(r), r.get("seed"))].append(r)
    by_group = defaultdict(list)
    for (group, _), it in runs.items():
        it.sort(key=lambda r: int(r["iteration"]))
        q = [num(r["quality_mean"]) for r in it]
        first, last = mean(q[:10]), mean(q[-10:])
        drift = 100.0 * (last - first) / first if len(q) >= 20 and first else None
        by_group[group].append(
            {
                "drift": drift,
                "corr": mean(num(r["quality_d_corr"]) for r in it),
                "eff": mean(num(r["effective_batch"]) for r in it),
                "dup": mean(1.0 if r["d_updated"] in ("true", "True", "1") else 0.0 for r in it),
            }
        )
    return {
        g: {k: mean(s[k] for s in stats) for k in stats[0]} for g, stats in by_group.items()
    }


def fmt(x, spec):
    return "–" if x is None else format(x, spec)


def main():
    args = sys.argv[1:]
    if len(args) != 3:
        sys.exit(__doc__)
    compare, log_pg, log_plain = (read(a) for a in args)
    pg = log_stats(log_pg, lambda r: r["variant"])
    plain = log_stats(log_plain, lambda r: "constant")
    pooled = [r for r in compare if r["row"] == "pooled"]
    replicates = defaultdict(list)
    for r in compare:
        if r["row"] == "replicate":
            replicates[r["variant"]].append(r)
    print(
        "| variant | mean shift (std) | 95% interval | seeds the objective's way | sign p "
        "| interval clear of 0, the objective's way | batch q, last vs first 10 its | corr(D, q) | effective batch | D updated |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in pooled:
        v = r["variant"]
        low, high, shift = num(r["shift_low"]), num(r["shift_high"]), num(r["shift_std"])
        reps = replicates[v]
        way = sum(1 for x in reps if x["favors_treatment"] in ("true", "True", "1"))
        # The objective is `minimize` (the paper's) for every study here; `maximize` is a control
        # whose own objective is the opposite, so its row says whether it moved its own way.
        if v == "maximize":
            reproduced = "yes (up)" if low is not None and low > 0 else "no"
            way = len(reps) - way
        else:
            reproduced = "yes" if high is not None and high < 0 else "no"
        s = pg.get(v, {})
        print(
            f"| {v} | {fmt(shift, '+.3f')} | [{fmt(low, '+.3f')}, {fmt(high, '+.3f')}] "
            f"| {way} of {len(reps)} | {fmt(num(r['sign_test_p']), '.2f')} | {reproduced} "
            f"| {fmt(s.get('drift'), '+.1f')}% | {fmt(s.get('corr'), '+.3f')} "
            f"| {fmt(s.get('eff'), '.1f')} | {fmt(s.get('dup'), '.0%')} |"
        )
    s = plain.get("constant", {})
    print(
        f"| constant weights (control) | 0 | | | | "
        f"| {fmt(s.get('drift'), '+.1f')}% | {fmt(s.get('corr'), '+.3f')} "
        f"| {fmt(s.get('eff'), '.1f')} | {fmt(s.get('dup'), '.0%')} |"
    )


if __name__ == "__main__":
    main()
