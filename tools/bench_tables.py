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


def iter_row(o):
    """stages/gan/examples/bench_iter.rs: one training iteration of the paper's model against PyTorch."""
    us, th = o["candle"], o.get("torch")
    peer = f"{th['impl']}: {g(th['mean_wall_s'])} s ({g(th['cpu_s_per_iteration'])} CPU-s)" if th else ""
    ratio = (
        f"{g(o['ratio_candle_over_torch'], 3)}× its time, {g(us['cpu_s_per_iteration'] / th['cpu_s_per_iteration'], 3)}× its CPU-s"
        if th else ""
    )
    return (
        f"one GAN training iteration, paper widths, batch 64, 32³, {us['threads']} threads (mean of {us['iterations']})",
        f"{g(us['mean_wall_s'])} s ({g(us['cpu_s_per_iteration'])} CPU-s)", peer, ratio,
    )


def conv_layer(name):
    """`conv3d_64_128_16` → `conv3d 64→128, 16³→8³` (a transposed layer doubles the size)."""
    kind, cin, cout, size = name.split("_")
    out = int(size) * 2 if kind == "convT" else int(size) // 2
    return f"{'conv_transpose3d' if kind == 'convT' else 'conv3d'} {cin}→{cout}, {size}³→{out}³"


def conv_rows(o):
    """tools/bench_conv.py: conv3d forward + backward per layer against PyTorch, run by run."""
    rows = []
    for i, first in enumerate(o["runs"][0]):
        runs = [r[i] for r in o["runs"]]

        def s(side, k, runs=runs):
            return ", ".join(g(r[side][k]) for r in runs)

        rows.append((
            f"{conv_layer(first['layer'])}, batch {first['batch']}, forward + backward, {o['threads']} threads ({len(runs)} runs alternating with `bench_conv_torch.py`, medians of {o['reps']})",
            f"{s('ours', 'forward_backward_s')} s (forward {s('ours', 'forward_s')})",
            f"{first['torch']['impl']}: {s('torch', 'forward_backward_s')} s (forward {s('torch', 'forward_s')})",
            ", ".join(f"{g(r['ratio_ours_over_torch'], 3)}×" for r in runs) + " its time",
        ))
    return rows


def ms(x):
    """Milliseconds, shown as seconds from one second up."""
    return f"{g(x / 1000)} s" if x >= 1000 else f"{g(x)} ms"


PEER_NAMES = {"dvc": "DVC", "snakemake": "Snakemake"}


def noop_rows(o):
    """examples/bench_noop.rs: no-op re-runs and first runs of a chain and a fan-out, with peers."""
    peers = o.get("peers", {})
    shapes = {"chain10": "10-stage chain", "fan567": "567-stage fan-out"}
    rows = []
    for us in o["results"]:
        found = [(n, peers["versions"].get(k), r) for k, n in PEER_NAMES.items() for r in peers.get(k, []) if r["pipeline"] == us["pipeline"]]
        left = [PEER_NAMES[s.split(":")[0]] for s in peers.get("skipped", []) if s.split(":")[1] == us["pipeline"]]
        skipped = "; " + ", ".join(left) + " left out (`--skip`)" if left else ""
        for what, field, key in [("no-op re-run", "noop_median_ms", f"median of {us['repeats']}"), ("first run", "first_run_ms", "")]:
            ours = f"{ms(us[field])}" + (f" ({key})" if key else "")
            peer = ", ".join(
                f"{n} {v}: " + (ms(r[field]) if r[field] is not None else f"not timed (reached with `{r['seeded']}`)")
                for n, v, r in found
            ) + skipped
            ratio = ", ".join(f"{g(r[field] / us[field], 3)}× ({n})" for n, _, r in found if r[field] is not None)
            rows.append((f"{what}, {shapes.get(us['pipeline'], us['pipeline'])}", ours, peer, ratio))
    return rows


def matrix_rows(o):
    """examples/bench_matrix.rs: a 1,000-instance `matrix:` through check, dag and runs, with peers."""
    us, p = o["ours"], o.get("peers", {})
    v = p.get("versions", {})
    peer, ratio = [], []
    if "snakemake" in p:
        sm = p["snakemake"]
        peer.append(f"Snakemake {v['snakemake']}: `-n` {ms(sm['dry_run']['median_ms'])}, no-op run {ms(sm['noop_run']['median_ms'])}")
        ratio.append(f"`-n` {g(sm['dry_run']['median_ms'] / us['check']['median_ms'], 3)}× our check, its no-op run {g(sm['noop_run']['median_ms'] / us['noop_run']['median_ms'], 3)}× ours")
    if "dvc" in p:
        d = p["dvc"]
        peer.append(f"DVC {v['dvc']}: `repro` no-op {ms(d['repro_noop']['median_ms'])}, `dag` {ms(d['dag']['median_ms'])}")
        ratio.append(f"DVC {g(d['repro_noop']['median_ms'] / us['noop_run']['median_ms'], 3)}× (no-op), {g(d['dag']['median_ms'] / us['dag']['median_ms'], 3)}× (dag)")
    peer += [f"{PEER_NAMES.get(n, n)} left out (`--skip`)" for n in p.get("skipped", [])]
    rows = [(
        f"{o['instances']:,}-instance `matrix:` (`constant`): `check`, no-op re-run, `dag` (medians of {us['check']['repeats']})",
        f"{ms(us['check']['median_ms'])}, {ms(us['noop_run']['median_ms'])}, {ms(us['dag']['median_ms'])}",
        "; ".join(peer), "; ".join(ratio),
    )]
    timed = [(PEER_NAMES[k], p[k]["first_run_ms"], p[k].get("seeded")) for k in ("snakemake", "dvc") if k in p]
    firsts = [f"{n} {ms(t)}" if t is not None else f"{n} not timed (reached with `{how}`)" for n, t, how in timed]
    ratios = [f"{g(t / us['first_run_ms'], 3)}× ({n})" for n, t, _ in timed if t is not None]
    rows.append((f"first run of the {o['instances']:,}-instance `matrix:`", f"{ms(us['first_run_ms'])}", ", ".join(firsts), ", ".join(ratios)))
    return rows


def grasp_rows(o):
    """stages/grasp/examples/bench_grasp.rs: robust grasp quality, then the 6-D hull against Qhull."""
    h = o["hull"]
    return [
        (
            f"robust grasp quality, {o['params']}, {o['objects']} {o['object_kind']}",
            f"{g(o['threads_1']['objects_per_second_per_core'])} objects/s/core (1 thread), {g(o['threads_2']['objects_per_second_per_core'])} (2)"
            + (f"; per CPU-s {g(o['threads_1']['objects_per_cpu_second'])} (1), {g(o['threads_2']['objects_per_cpu_second'])} (2)" if "objects_per_cpu_second" in o["threads_1"] else ""),
            "", "",
        ),
        (
            f"6-D hull of a {h['points_per_set']}-point wrench set ({h['sets']} sets; same force-closure decisions: {'yes' if h['same_force_closure_decisions'] else 'NO'})",
            f"{g(h['ours_microseconds'])} µs", f"Qhull (`qhull-enhanced`) {g(h['qhull_enhanced_microseconds'])} µs",
            f"{g(h['speedup'], 2)}×",
        ),
    ]


def push_sim_row(o):
    """stages/video/examples/bench_push_sim.rs: push_sim frames against pybullet's TinyRenderer."""
    us, p = o["ours"], o.get("peer") or {}
    peer = (
        f"pybullet {p.get('pybullet_version', p.get('pybullet'))} TinyRenderer, KUKA iiwa + {p['objects']} objects{' + table' if p.get('table') else ''} at {p['resolution']}×{p['resolution']}, "
        f"same {p['substeps']} steps of {p['dt']} s: {g(p['frames_per_cpu_s'])} frames/CPU-s (render alone {g(p['render_frames_per_cpu_s'])})"
        if p else ""
    )
    return (
        f"`push_sim` frames ({o['sequences']} sequences of {o['length']} frames, {o['resolution']}×{o['resolution']} from {o['supersample']}× supersampling, {o['substeps']} physics steps a frame)",
        f"{g(us['threads_1']['frames_per_cpu_s'])} frames/CPU-s on 1 thread; {g(us['threads_2']['frames_per_s'])} frames/s wall on 2",
        peer, f"{g(o['ratio_per_core'], 3)}× per core" if p else "",
    )


def remesh_row(o):
    """stages/geometry/examples/bench_remesh.rs: remesh + components in one process against scikit-image + trimesh."""
    one, two = o["ours_1_thread_seconds"], o["ours_2_threads_seconds"]
    v = o.get("peer_versions", {})
    peer = (
        f"scikit-image {v.get('skimage', '?')} + trimesh {v.get('trimesh', '?')}: {g(o['peer_cpu_seconds']['total'])} CPU-s"
        if "peer_cpu_seconds" in o else ""
    )
    ratio = (
        f"{g(o['speedup_1_thread_cpu'], 3)}× (1 thread, CPU-s), {g(o['speedup_2_threads_wall'], 3)}× (2 threads, our wall)"
        if "peer_cpu_seconds" in o else ""
    )
    differ = o.get("volumes_with_different_v_f_or_components")
    return (
        f"remesh + components in one process, {o['volumes']} {o['data']} {o['resolution']}³ volumes (marching cubes, 3 smoothing passes, components; {differ} volumes differ in V, F or components)",
        f"{g(one['cpu']['total'])} CPU-s on 1 thread, {g(two['wall']['total'])} s wall on 2", peer, ratio,
    )


def scale_rows(o):
    """examples/bench_scale.rs: a fan-out on Slurm, push/pull through S3, the no-op re-run with a remote."""
    rows = []
    if "slurm" in o:
        s = o["slurm"]
        calls = lambda c: f"{c['sbatch']} `sbatch`, {c['squeue']} `squeue`, {c['scontrol']} `scontrol`, {c['srun']} `srun`; {c['jobs_ended']} jobs"  # noqa: E731
        us = s["ours"]
        ours = f"{g(us['wall_s_median'])} s (median of {len(us['runs'])}), {calls(us['runs'][0]['calls'])}"
        at = s.get("ours_at_peer_fan", us)
        peer = "; ".join(
            f"Snakemake {p['version']} + slurm plugin{' (job arrays)' if p['arrays'] else ''}: {g(p['wall_s'])} s, {calls(p['calls'])}"
            for p in [s[k] for k in ("snakemake", "snakemake_arrays") if k in s])
        ratio = "; ".join(
            f"{g(p['wall_s_over_ours'], 3)}× wall, {g(p['calls']['sbatch'] / at['runs'][0]['calls']['sbatch'], 3)}× `sbatch`{' (arrays)' if p['arrays'] else ''}"
            for p in [s[k] for k in ("snakemake", "snakemake_arrays") if k in s])
        n = f"{us['stages']}-stage" + (f" ({at['stages']} against the peer)" if at is not us else "")
        rows.append((f"{n} fan-out on a one-node Slurm, submit to done (calls to Slurm; jobs it ran)", ours, peer, ratio))
    if "s3" in o:
        s3, d = o["s3"], o["s3"].get("dvc")
        sizes = {"small": f"{o['fan']} small artifacts", "big": f"one {g(s3['big_bytes'] / 2**30)} GiB artifact"}
        for size, name in sizes.items():
            for op in ("push", "pull"):
                us = s3["ours"][size][op]
                cell = lambda r: f"{g(r['wall_s_median'])} s, {g(r['cpu_s_median'])} CPU-s, {r['requests_median']:.0f} requests (median of {len(r['runs'])})"  # noqa: E731
                peer = f"DVC {d['version']} + dvc-s3: {cell(d[size][op])}" if d else ""
                x = d[size][op]["over_ours"] if d else {}
                ratio = f"{g(x['wall_s_median'], 3)}× wall, {g(x['cpu_s_median'], 3)}× CPU-s" if d else ""
                rows.append((f"`{op}` of {name} {'to' if op == 'push' else 'from'} moto's S3 server{' (into an empty cache)' if op == 'pull' else ' (into an empty bucket)'}", cell(us), peer, ratio))
    if "noop" in o:
        n = o["noop"]
        rows.append((
            f"no-op re-run, {n['stages']}-stage fan-out, everything local, with `--remote` (median of {n['repeats']})",
            f"{g(n['with_remote_median_ms'])} ms with the remote ({n['with_remote_requests']} requests to it), {g(n['without_remote_median_ms'])} ms without",
            "", "",
        ))
    return rows


ROWS = {"hash": hash_row, "csg_prior": csg_row, "handoff": handoff_rows, "ssim+psnr": ssim_row, "vaegan_step": vaegan_rows,
        "full training iteration, paper model, batch 64, 32³": iter_row, "conv3d forward + backward": conv_rows,
        "noop": noop_rows, "matrix": matrix_rows, "grasp": grasp_rows, "push_sim": push_sim_row,
        "remesh": remesh_row}
ROWS["scale"] = scale_rows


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
