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
    if isinstance(x, (int, float)) and abs(x) >= 10**digits:
        return f"{x:.0f}"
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


def handoff_rows(o):
    """tools/bench_handoff.py: the end-to-end hand-off, remesh's memory, then I/O per table."""
    us, peer = o["ours"], o["peer"]
    rows = [(
        f"remesh + components, {o['count']} {o['volumes']} volumes, end to end through two `pipeline exec` runs (files between them)",
        f"{g(us['total_wall_s'])} s wall, {g(us['total_cpu_s'])} CPU-s",
        f"scikit-image + trimesh + pyarrow {o['versions']['pyarrow']} (zstd): {g(peer['wall_s'])} s, {g(peer['cpu_s'])} CPU-s",
        f"{g(o['speedup_wall'], 3)}× wall, {g(o['speedup_cpu'], 3)}× CPU",
    )]
    m = o["remesh_memory"]
    big = [k for k in m if k.isdigit() and k != str(o["count"])][0]
    rows.append((
        f"peak RSS of `exec remesh`, {o['count']} → {big} volumes",
        f"{g(m[str(o['count'])])} → {g(m[big])} MB", "", f"{g(m['ratio'], 3)}× for 10× the objects",
    ))
    for name, t in o["io"].items():
        w, r = t["write_mb_s"], t["read_mb_s"]
        rows.append((
            f"write / read, {name} table ({t['rows']} rows, {g(t['arrow_mb'])} MB in Arrow; files: ours {g(t['file_mb_ours'])} MB, pyarrow's {g(t['file_mb_pyarrow_zstd'])} MB)",
            f"{g(w['ours'])} / {g(r['ours'])} MB/s (into structs {g(r['ours_into_structs'])})",
            f"pyarrow: {g(w['pyarrow'])} / {g(r['pyarrow'])} MB/s (its own file {g(r['pyarrow_own_file'])})",
            f"write {g(t['write_ratio'], 2)}×, read {g(t['read_ratio'], 2)}× (own files {g(r['ours'] / r['pyarrow_own_file'], 2)}×)",
        ))
    return rows


def ssim_row(o):
    """stages/video/examples/bench_ssim.rs: SSIM + PSNR of frame pairs against scikit-image."""
    us, sk = o["ours"], o["scikit_image"]
    return (
        f"SSIM + PSNR, {o['pairs']} pairs of {o['image']} frames (largest difference {g(max(o['max_abs_diff_ssim'], o['max_abs_diff_psnr']), 2)})",
        f"{g(us['threads_1']['cpu_s'])} CPU-s on 1 thread ({g(us['threads_2']['wall_s'])} s wall on 2)",
        f"scikit-image: {g(sk['cpu_s'])} CPU-s",
        f"{g(o['ratio_per_core'], 3)}× per core",
    )


def video_gan_rows(o):
    """stages/video/examples/bench_video_gan.rs: one training iteration against PyTorch."""
    rows = []
    for r in o["results"]:
        us, th = r["ours"], r["torch"]
        rows.append((
            f"one `{r['model']}` training iteration, width {r['width']}, batch {r['batch']}, {r['threads']} thread(s) (G {us['generator_params']:,} / D {us['discriminator_params']:,} parameters, equal in both)",
            f"{g(us['median_s'])} s ({g(us['cpu_s_per_iteration'])} CPU-s)",
            f"{th['impl']}: {g(th['median_s'])} s ({g(th['cpu_s_per_iteration'])} CPU-s)",
            f"{g(r['ratio_ours_over_torch'], 3)}× its time",
        ))
    return rows


def vaegan_rows(o):
    """tools/bench_vaegan.py: one VAE-GAN training iteration against PyTorch, per thread count."""
    rows = []
    for r in o["results"]:
        us, th = r["ours"], r["torch"]
        equal = "equal in both" if r["params_equal"] else "NOT equal"
        rows.append((
            f"one `{us['gan']}` VAE-GAN training iteration, width {g(us['width'])}, {us['resolution']}×{us['resolution']}, batch {r['batch']}, {r['threads']} thread(s) (E+G {us['eg_params']:,} / D {us['d_params']:,} parameters, {equal})",
            f"{g(us['median_s'])} s ({g(us['cpu_s_per_iteration'])} CPU-s)",
            f"{th['impl']}: {g(th['median_s'])} s ({g(th['cpu_s_per_iteration'])} CPU-s)",
            f"{g(r['ratio_ours_over_torch'], 3)}× its time",
        ))
    return rows


ROWS = {"hash": hash_row, "csg_prior": csg_row, "handoff": handoff_rows, "ssim+psnr": ssim_row, "vaegan_step": vaegan_rows}


def rows_for(out):
    bench = out.get("bench", "")
    if bench.startswith("one training iteration (VideoTrainer"):
        return video_gan_rows(out)
    return ROWS.get(bench, generic_row)(out)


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
            found = rows_for(out)
            cmd = " ".join([rec["example"], *rec["args"]])
            env = f"RAYON_NUM_THREADS={rec['threads']} " if rec.get("threads") else ""
            load = f"{rec['loadavg_before']} → {rec['loadavg_after']}"
            link = f"[{rec['date']}, {rec['commit']}](docs/bench/{path.name})"
            for what, ours, peer, ratio in found if isinstance(found, list) else [found]:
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
