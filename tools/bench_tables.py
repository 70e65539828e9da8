#!/usr/bin/env python3
"""Renders the README's recorded Benchmarks tables from docs/bench/*.json (the files
`tools/bench_record.py` writes): one table per build (profile, opt-level, features) and CPU,
each row one recorded run, each cell traceable to its file.

    python3 tools/bench_tables.py            # rewrite the README between the markers
    python3 tools/bench_tables.py --check    # exit 1 if the README is not what the files give

The tables go between `<!-- bench-tables:begin -->` and `<!-- bench-tables:end -->`. A bench
without a summarizer below still gets a row, with its top-level numbers.
"""

import argparse
import json
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent
BENCH = ROOT / "docs" / "bench"
README = ROOT / "README.md"
BEGIN, END = "<!-- bench-tables:begin -->", "<!-- bench-tables:end -->"


def g(x, digits=3):
    """A number to `digits` significant figures."""
    return f"{x:.{digits}g}" if isinstance(x, (int, float)) else str(x)


def hash_row(o):
    md5 = o.get("python_md5_gb_per_s")
    ours = (
        f"{g(o['digest_bytes_gb_per_s'])} GB/s (blake3, {o['threads']} threads; "
        f"{g(o['blake3_single_thread_gb_per_s'])} on 1)"
    )
    peer = f"md5 (DVC's) {g(md5)} GB/s" if md5 else ""
    ratio = f"{g(o['digest_bytes_over_md5'], 2)}×" if md5 else ""
    return f"hashing a {g(o['bytes'] / 2**30)} GiB artifact", ours, peer, ratio


def csg_row(o):
    ours = f"{g(o['seconds'])} s ({o['threads']} threads), {g(o['seconds_one_thread'])} s (1)"
    return f"`csg_prior`, {o['objects']} objects at {o['resolution']}³", ours, "", ""


def generic_row(o):
    nums = [f"{k} {g(v)}" for k, v in sorted(o.items()) if isinstance(v, (int, float)) and not isinstance(v, bool)]
    return o.get("bench", "?"), ", ".join(nums[:6]), "", ""


ROWS = {"hash": hash_row, "csg_prior": csg_row}


def load():
    records = []
    for path in sorted(BENCH.glob("*.json")):
        doc = json.loads(path.read_text())
        records.append((path, doc["record"], doc["output"]))
    return records


def render(records):
    groups = {}
    for path, rec, out in records:
        b, cpu = rec["build"], rec["cpu"]
        key = (b["profile"], b["opt_level"], tuple(b["features"]), cpu["model"], cpu["cores"])
        groups.setdefault(key, []).append((path, rec, out))
    parts = []
    for (profile, opt, features, model, cores), rows in sorted(groups.items()):
        feats = ", ".join(f"`{f}`" for f in features) or "default features"
        isa = "AVX-512" if rows[0][1]["cpu"]["avx512f"] else "AVX2" if rows[0][1]["cpu"]["avx2"] else "no AVX2"
        parts.append(
            f"Build `{profile}` (opt-level: {opt}), {feats}; {cores}-core {model} ({isa}). "
            f"Built with `{rows[0][1]['build']['command'].replace(rows[0][1]['example'], 'EXAMPLE')}`."
        )
        parts.append("")
        parts.append("| what | ours | peer | ratio | bench | load (before → after) | record |")
        parts.append("|---|---|---|---|---|---|---|")
        for path, rec, out in rows:
            what, ours, peer, ratio = ROWS.get(out.get("bench"), generic_row)(out)
            cmd = " ".join([rec["example"], *rec["args"]])
            env = f"RAYON_NUM_THREADS={rec['threads']} " if rec.get("threads") else ""
            load = f"{rec['loadavg_before']} → {rec['loadavg_after']}"
            link = f"[{rec['date']}, {rec['commit']}](docs/bench/{path.name})"
            parts.append(f"| {what} | {ours} | {peer} | {ratio} | `{env}{cmd}` | {load} | {link} |")
        parts.append("")
    return "\n".join(parts).rstrip() + "\n"


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--check", action="store_true")
    args = p.parse_args()
    text = README.read_text()
    if BEGIN not in text or END not in text:
        sys.exit(f"{README}: no {BEGIN} … {END} markers")
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    new = head + BEGIN + "\n" + render(load()) + END + tail
    if args.check:
        if new != text:
            sys.exit("README.md: the recorded Benchmarks tables differ from docs/bench; run python3 tools/bench_tables.py")
        print("README.md: recorded Benchmarks tables match docs/bench")
        return
    README.write_text(new)


if __name__ == "__main__":
    main()
