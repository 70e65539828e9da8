//! Writing a [`Report`] as one HTML file: no scripts, no external fonts, styles or images
//! (figures are data URIs, the graph is inline SVG). The markup is also well-formed XML
//! (every element closed, attributes quoted, only XML's five entities), so that tests can
//! parse it strictly.

use std::fmt::Write;

use base64::Engine as _;

use super::dag::{self, Node};
use super::table::{Stats, TableSummary};
use super::{Content, Output, Report, StageReport, State};

/// Escapes text for element content and quoted attribute values.
pub fn escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

/// The element id of a stage's section: `stage-` and the name, every character outside
/// `[A-Za-z0-9_-]` (such as the `@`, `=` and `,` of an instance name) written as `.` and its
/// UTF-8 bytes in hex, so that ids are plain and distinct (`.` never occurs in a stage name).
pub fn stage_id(name: &str) -> String {
    let mut out = String::from("stage-");
    for c in name.chars() {
        if c.is_ascii_alphanumeric() || c == '_' || c == '-' {
            out.push(c);
        } else {
            let mut buf = [0u8; 4];
            for b in c.encode_utf8(&mut buf).bytes() {
                out.push_str(&format!(".{b:02x}"));
            }
        }
    }
    out
}

const STYLE: &str = r#"
:root { --fresh: #2e7d32; --fresh-bg: #e8f5e9; --stale: #b26a00; --stale-bg: #fff4d6;
  --never: #6b7280; --never-bg: #f1f3f5; --failed: #c62828; --failed-bg: #fdecea; --line: #d9dde3; }
* { box-sizing: border-box; }
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, "DejaVu Sans", sans-serif;
  margin: 0; color: #1f2328; background: #fafbfc; line-height: 1.45; font-size: 15px; }
main { max-width: 1180px; margin: 0 auto; padding: 20px 28px 60px; }
h1 { font-size: 26px; margin: 8px 0 2px; }
h2 { font-size: 20px; margin: 0 0 6px; }
h2.part { font-size: 22px; margin: 30px 0 4px; }
div.group { border-left: 3px solid #c8d1dc; padding-left: 14px; margin: 18px 0; }
h3 { font-size: 15px; margin: 16px 0 6px; color: #444c56; }
a { color: #0b5cad; text-decoration: none; }
a:hover { text-decoration: underline; }
code, .mono { font-family: ui-monospace, "DejaVu Sans Mono", Menlo, Consolas, monospace; font-size: 13px; }
.meta { color: #57606a; margin: 0 0 14px; }
.notice { background: var(--stale-bg); border: 1px solid #f0d58a; padding: 8px 12px; border-radius: 6px; }
section.card { background: #fff; border: 1px solid var(--line); border-radius: 8px; padding: 16px 20px; margin: 18px 0; }
section.stage { border-left: 6px solid var(--line); }
section.stage.fresh { border-left-color: var(--fresh); }
section.stage.stale { border-left-color: var(--stale); }
section.stage.never { border-left-color: var(--never); }
section.stage.failed { border-left-color: var(--failed); }
.badge { display: inline-block; font-size: 12px; font-weight: 600; padding: 1px 8px; border-radius: 10px; vertical-align: 2px; }
.badge.fresh { color: var(--fresh); background: var(--fresh-bg); }
.badge.stale { color: var(--stale); background: var(--stale-bg); }
.badge.never { color: var(--never); background: var(--never-bg); }
.badge.failed { color: var(--failed); background: var(--failed-bg); }
.kind { color: #57606a; font-weight: normal; font-size: 14px; }
.doc { color: #57606a; margin: 0 0 8px; }
ul.reasons { margin: 4px 0 8px; padding-left: 20px; }
dl.facts { display: grid; grid-template-columns: max-content auto; gap: 2px 14px; margin: 6px 0; }
dl.facts dt { color: #57606a; }
dl.facts dd { margin: 0; }
table { border-collapse: collapse; margin: 4px 0 8px; font-size: 13.5px; }
th, td { border-bottom: 1px solid #eceef1; padding: 3px 10px 3px 0; text-align: left; vertical-align: top; }
th { color: #57606a; font-weight: 600; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
tr.changed td { font-weight: 600; }
tr.changed td.default { font-weight: normal; color: #57606a; }
.scroll { overflow-x: auto; max-width: 100%; }
.dag-box { overflow: auto; max-height: 720px; border: 1px solid #eceef1; border-radius: 6px; background: #fcfcfd; }
svg.dag.fit { max-width: 100%; height: auto; }
svg.dag .edges path { fill: none; stroke: #8a8f98; stroke-width: 1.3; }
svg.dag rect { stroke-width: 1.5; }
svg.dag .fresh rect { fill: var(--fresh-bg); stroke: var(--fresh); }
svg.dag .stale rect { fill: var(--stale-bg); stroke: var(--stale); }
svg.dag .never rect { fill: var(--never-bg); stroke: var(--never); }
svg.dag .failed rect { fill: var(--failed-bg); stroke: var(--failed); }
svg.dag text { font-size: 13px; fill: #1f2328; }
svg.dag text.kind { font-size: 11px; fill: #57606a; }
svg.dag a:hover rect { stroke-width: 3; }
.legend span { margin-right: 14px; }
.legend i { display: inline-block; width: 12px; height: 12px; border-radius: 3px; margin-right: 5px; vertical-align: -1px; border: 1.5px solid; }
.legend i.fresh { background: var(--fresh-bg); border-color: var(--fresh); }
.legend i.stale { background: var(--stale-bg); border-color: var(--stale); }
.legend i.never { background: var(--never-bg); border-color: var(--never); }
.legend i.failed { background: var(--failed-bg); border-color: var(--failed); }
figure { margin: 10px 0 14px; }
figure img { max-width: 100%; height: auto; border: 1px solid #eceef1; background: #fff; }
figcaption { color: #57606a; font-size: 13px; }
details > summary { cursor: pointer; color: #0b5cad; margin: 4px 0; }
.unreadable { color: var(--failed); }
footer { color: #8c959f; font-size: 12.5px; margin-top: 30px; }
"#;

/// The whole page.
pub fn render(report: &Report) -> String {
    let mut h = String::with_capacity(1 << 20);
    h.push_str("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\"/>\n");
    h.push_str("<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\"/>\n");
    let _ = writeln!(h, "<title>pipeline report: {}</title>", escape(&report.pipeline));
    let _ = writeln!(h, "<style>{STYLE}</style>\n</head>\n<body>\n<main>");
    header(&mut h, report);
    graph(&mut h, report);
    overview(&mut h, report);
    let mut compare_heading = false;
    for (n, group) in report.groups.iter().enumerate() {
        let is_compare = group.stages.iter().all(|&i| report.stages[i].kind == "compare");
        if n == 0 && is_compare {
            h.push_str("<h2 class=\"part\">Comparisons</h2>\n");
            compare_heading = true;
        } else if compare_heading && !is_compare {
            h.push_str("<h2 class=\"part\">Every stage</h2>\n");
            compare_heading = false;
        }
        match &group.title {
            Some(title) => instance_group(&mut h, report, title, &group.stages),
            None => group.stages.iter().for_each(|&i| stage(&mut h, &report.stages[i])),
        }
    }
    let _ = writeln!(
        h,
        "<footer>Made by <code>pipeline report {}</code> (pipeline {}) from the cache at <code>{}</code>.</footer>",
        escape(&report.origin),
        env!("CARGO_PKG_VERSION"),
        escape(&report.cache.0)
    );
    h.push_str("</main>\n</body>\n</html>\n");
    h
}

fn header(h: &mut String, report: &Report) {
    let _ = writeln!(h, "<header>\n<h1>{}</h1>", escape(&report.pipeline));
    let counts: Vec<String> = [State::Fresh, State::Stale, State::NeverRun, State::Failed]
        .into_iter()
        .map(|s| (s, report.stages.iter().filter(|r| r.state == s).count()))
        .filter(|(_, n)| *n > 0)
        .map(|(s, n)| format!("<span class=\"badge {}\">{n} {}</span>", s.class(), s.label()))
        .collect();
    let total: f64 = report
        .stages
        .iter()
        .filter(|s| s.state == State::Fresh)
        .filter_map(|s| s.last_run.as_ref().map(|r| r.seconds))
        .sum();
    let _ = writeln!(
        h,
        "<p class=\"meta\"><code>{}</code> · {} stages {} · the current results took {} of stage wall time</p>",
        escape(&report.origin),
        report.stages.len(),
        counts.join(" "),
        duration(total)
    );
    if !report.cache.1 {
        let _ = writeln!(
            h,
            "<p class=\"notice\">There is no cache at <code>{}</code>: the pipeline has not run here yet. <code>pipeline run {}</code> computes it.</p>",
            escape(&report.cache.0),
            escape(&report.origin)
        );
    }
    h.push_str("</header>\n");
}

fn graph(h: &mut String, report: &Report) {
    h.push_str("<section class=\"card\" id=\"graph\">\n<h2>Stages</h2>\n<p class=\"legend\">");
    for s in [State::Fresh, State::Stale, State::NeverRun, State::Failed] {
        let _ = write!(h, "<span><i class=\"{}\"></i>{}</span>", s.class(), s.label());
    }
    h.push_str("<span>(click a stage for its section)</span></p>\n<div class=\"dag-box\">");
    let nodes: Vec<Node<'_>> = report
        .stages
        .iter()
        .map(|s| Node { name: &s.name, kind: &s.kind, state: s.state })
        .collect();
    h.push_str(&dag::svg(&nodes, &report.edges));
    h.push_str("</div>\n</section>\n");
}

fn overview(h: &mut String, report: &Report) {
    h.push_str("<section class=\"card\" id=\"overview\">\n<h2>Overview</h2>\n<div class=\"scroll\"><table>\n");
    h.push_str(
        "<tr><th>stage</th><th>kind</th><th>state</th><th>wall time</th><th>key</th></tr>\n",
    );
    for s in &report.stages {
        let time = s
            .last_run
            .as_ref()
            .map(|r| {
                let note = match (r.failed, r.current) {
                    (true, _) => " (failed)",
                    (false, false) => " (earlier run)",
                    (false, true) => "",
                };
                format!("{}{note}", duration(r.seconds))
            })
            .unwrap_or_else(|| "–".into());
        let _ = writeln!(
            h,
            "<tr><td><a href=\"#{id}\">{name}</a></td><td>{kind}</td><td><span class=\"badge {class}\">{state}</span></td><td class=\"num\">{time}</td><td><code>{key}</code></td></tr>",
            id = escape(&stage_id(&s.name)),
            name = escape(&s.name),
            kind = escape(&s.kind),
            class = s.state.class(),
            state = s.state.label(),
            key = s.key.map(|k| short(&k.to_hex())).unwrap_or_else(|| "–".into()),
        );
    }
    h.push_str("</table></div>\n</section>\n");
}

/// The instances of one expanded stage: a table of their axis values and states, then their
/// sections.
fn instance_group(h: &mut String, report: &Report, title: &str, members: &[usize]) {
    let axes: std::collections::BTreeSet<&String> =
        members.iter().flat_map(|&i| report.stages[i].axes.keys()).collect();
    let kind = report.stages[members[0]].kind.as_str();
    let _ = writeln!(
        h,
        "<div class=\"group\" id=\"group-{}\">\n<section class=\"card\"><h2>{} <span class=\"kind\">{} · {} instances over {}</span></h2>",
        escape(&stage_id(title)["stage-".len()..]),
        escape(title),
        escape(kind),
        members.len(),
        escape(&axes.iter().map(|a| a.as_str()).collect::<Vec<_>>().join(", "))
    );
    h.push_str("<div class=\"scroll\"><table>\n<tr><th>instance</th>");
    for a in &axes {
        let _ = write!(h, "<th>{}</th>", escape(a));
    }
    h.push_str("<th>state</th><th>wall time</th></tr>\n");
    for &i in members {
        let s = &report.stages[i];
        let _ = write!(
            h,
            "<tr><td><a href=\"#{}\">{}</a></td>",
            escape(&stage_id(&s.name)),
            escape(&s.name)
        );
        for a in &axes {
            let _ = write!(h, "<td>{}</td>", escape(s.axes.get(*a).map_or("–", String::as_str)));
        }
        let _ = writeln!(
            h,
            "<td><span class=\"badge {}\">{}</span></td><td class=\"num\">{}</td></tr>",
            s.state.class(),
            s.state.label(),
            s.last_run.as_ref().map(|r| duration(r.seconds)).unwrap_or_else(|| "–".into())
        );
    }
    h.push_str("</table></div>\n</section>\n");
    for &i in members {
        stage(h, &report.stages[i]);
    }
    h.push_str("</div>\n");
}

fn stage(h: &mut String, s: &StageReport) {
    let id = escape(&stage_id(&s.name));
    let name = escape(&s.name);
    let _ = writeln!(
        h,
        "<section class=\"card stage {class}\" id=\"{id}\" data-stage=\"{name}\">\n<h2><a href=\"#{id}\">{name}</a> <span class=\"kind\">{kind} v{version}</span> <span class=\"badge {class}\">{state}</span></h2>",
        class = s.state.class(),
        kind = escape(&s.kind),
        version = s.version,
        state = s.state.label(),
    );
    let _ = writeln!(h, "<p class=\"doc\">{}</p>", escape(&s.doc));
    if !s.reasons.is_empty() {
        h.push_str("<ul class=\"reasons\">");
        for r in &s.reasons {
            let _ = write!(h, "<li>{}</li>", escape(r));
        }
        h.push_str("</ul>\n");
    }
    h.push_str("<dl class=\"facts\">");
    match &s.key {
        Some(k) => {
            let hex = k.to_hex();
            let _ = write!(h, "<dt>key</dt><dd><code title=\"{hex}\">{}</code></dd>", short(&hex));
        }
        None => h.push_str("<dt>key</dt><dd>not known until its inputs are computed</dd>"),
    }
    match &s.last_run {
        Some(r) if r.failed => {
            let _ = write!(
                h,
                "<dt>last run</dt><dd>failed after {} of wall time, at {}</dd>",
                duration(r.seconds),
                date(r.finished_unix)
            );
        }
        Some(r) => {
            let which = if r.current { "" } else { " (an earlier run, under another key)" };
            let _ = write!(
                h,
                "<dt>last run</dt><dd>{} of wall time, finished {}{which}</dd>",
                duration(r.seconds),
                date(r.finished_unix)
            );
        }
        None => h.push_str("<dt>last run</dt><dd>none recorded</dd>"),
    }
    h.push_str("</dl>\n");
    params(h, s);
    inputs(h, s);
    outputs(h, s);
    h.push_str("</section>\n");
}

/// The parameters that differ from the kind's defaults, then every parameter (folded).
fn params(h: &mut String, s: &StageReport) {
    if s.params.is_empty() {
        return;
    }
    let changed: Vec<&super::Param> = s.params.iter().filter(|p| p.default.is_some()).collect();
    let _ = writeln!(
        h,
        "<h3>Parameters</h3>\n<p class=\"meta\">{} of {} differ from the kind's defaults{}.</p>",
        changed.len(),
        s.params.len(),
        if changed.is_empty() { "" } else { " (bold)" }
    );
    if !changed.is_empty() {
        param_table(h, &changed);
    }
    let _ = writeln!(h, "<details><summary>all {} parameters</summary>", s.params.len());
    param_table(h, &s.params.iter().collect::<Vec<_>>());
    h.push_str("</details>\n");
}

fn param_table(h: &mut String, params: &[&super::Param]) {
    h.push_str("<div class=\"scroll\"><table class=\"params\">\n<tr><th>parameter</th><th>value</th><th>default</th></tr>\n");
    for p in params {
        let (class, default) = match &p.default {
            Some(d) => (" class=\"changed\"", format!("<code>{}</code>", escape(d))),
            None => ("", String::new()),
        };
        let _ = writeln!(
            h,
            "<tr{class}><td><code>{}</code></td><td><code>{}</code></td><td class=\"default\">{default}</td></tr>",
            escape(&p.path),
            escape(&p.value)
        );
    }
    h.push_str("</table></div>\n");
}

fn inputs(h: &mut String, s: &StageReport) {
    if s.inputs.is_empty() {
        return;
    }
    h.push_str("<h3>Inputs</h3>\n<div class=\"scroll\"><table>\n<tr><th>port</th><th>from</th><th>digest</th><th>size</th></tr>\n");
    for i in &s.inputs {
        let _ = writeln!(
            h,
            "<tr><td><code>{}</code></td><td><a href=\"#{}\"><code>{}</code></a></td><td>{}</td><td class=\"num\">{}</td></tr>",
            escape(&i.port),
            escape(&stage_id(&i.from_stage)),
            escape(&i.from),
            digest_cell(i.digest.as_ref()),
            i.size.map(bytes).unwrap_or_else(|| "–".into())
        );
    }
    h.push_str("</table></div>\n");
}

fn digest_cell(d: Option<&cache::Digest>) -> String {
    match d {
        Some(d) => {
            let hex = d.to_hex();
            format!("<code title=\"{hex}\">{}</code>", short(&hex))
        }
        None => "not computed".into(),
    }
}

fn outputs(h: &mut String, s: &StageReport) {
    h.push_str("<h3>Outputs</h3>\n<div class=\"scroll\"><table>\n<tr><th>port</th><th>type</th><th>digest</th><th>size</th></tr>\n");
    for o in &s.outputs {
        let _ = writeln!(
            h,
            "<tr><td><code>{}</code></td><td>{}</td><td>{}</td><td class=\"num\">{}</td></tr>",
            escape(&o.port),
            escape(&engine::plan::describe(&o.ty)),
            digest_cell(o.digest.as_ref()),
            o.size.map(bytes).unwrap_or_else(|| "–".into())
        );
    }
    h.push_str("</table></div>\n");
    for o in &s.outputs {
        output(h, s, o);
    }
}

fn output(h: &mut String, s: &StageReport, o: &Output) {
    let what = format!("{}.{}", s.name, o.port);
    match &o.content {
        Content::NotComputed | Content::File => {}
        Content::SameAs(port) => {
            let _ = writeln!(
                h,
                "<p class=\"meta\"><code>{}</code> is the figure of <code>{}</code> as SVG.</p>",
                escape(&what),
                escape(port)
            );
        }
        Content::Png(png) => {
            let size = png_size(png)
                .map(|(w, h)| format!(" width=\"{w}\" height=\"{h}\""))
                .unwrap_or_default();
            let _ = writeln!(
                h,
                "<figure><img alt=\"{a}\" src=\"data:image/png;base64,{}\"{size}/><figcaption><code>{a}</code></figcaption></figure>",
                base64(png),
                a = escape(&what)
            );
        }
        Content::Svg(svg) => {
            let _ = writeln!(
                h,
                "<figure><img alt=\"{a}\" src=\"data:image/svg+xml;base64,{}\"/><figcaption><code>{a}</code></figcaption></figure>",
                base64(svg),
                a = escape(&what)
            );
        }
        Content::Table(t) => {
            let _ = writeln!(h, "<h3>Table <code>{}</code></h3>", escape(&what));
            table(h, t);
        }
        Content::Log(t, curves, window) => {
            let _ = writeln!(h, "<h3>Training log <code>{}</code></h3>", escape(&what));
            match curves {
                Ok(svg) => {
                    let smooth = if *window > 1 {
                        format!("; moving average over {window} iterations, faint: as logged")
                    } else {
                        String::new()
                    };
                    let _ = writeln!(
                        h,
                        "<figure><img alt=\"training curves of {a}\" src=\"data:image/svg+xml;base64,{}\"/><figcaption>curves of <code>{a}</code>, drawn as <code>training_curves</code> draws them{smooth}</figcaption></figure>",
                        base64(svg),
                        a = escape(&what)
                    );
                }
                Err(e) => {
                    let _ = writeln!(
                        h,
                        "<p class=\"unreadable\">cannot draw the curves: {}</p>",
                        escape(e)
                    );
                }
            }
            h.push_str("<details><summary>the log as a table</summary>\n");
            table(h, t);
            h.push_str("</details>\n");
        }
        Content::Unreadable(e) => {
            let _ = writeln!(
                h,
                "<p class=\"unreadable\"><code>{}</code>: {}</p>",
                escape(&what),
                escape(e)
            );
        }
    }
}

fn table(h: &mut String, t: &TableSummary) {
    let meta = if t.metadata.is_empty() {
        String::new()
    } else {
        let pairs: Vec<String> = t
            .metadata
            .iter()
            .map(|(k, v)| {
                format!("<code>{}</code> = <code>{}</code>", escape(k), escape(&cut(v, 80)))
            })
            .collect();
        format!("; metadata {}", pairs.join(", "))
    };
    let _ =
        writeln!(h, "<p class=\"meta\">{} rows × {} columns{meta}</p>", t.rows, t.columns.len());
    h.push_str("<div class=\"scroll\"><table class=\"schema\">\n<tr><th>column</th><th>type</th><th>nulls</th><th>statistics</th></tr>\n");
    for c in &t.columns {
        let _ = writeln!(
            h,
            "<tr><td><code>{}</code></td><td><code>{}{}</code></td><td class=\"num\">{}</td><td>{}</td></tr>",
            escape(&c.name),
            escape(&c.ty),
            if c.nullable { "" } else { ", not null" },
            c.nulls,
            escape(&stats(&c.stats))
        );
    }
    h.push_str("</table></div>\n");
    if t.head.is_empty() {
        return;
    }
    let _ = writeln!(h, "<p class=\"meta\">the first {} rows:</p>", t.head.len());
    h.push_str("<div class=\"scroll\"><table class=\"head mono\">\n<tr>");
    for c in &t.columns {
        let _ = write!(h, "<th>{}</th>", escape(&c.name));
    }
    h.push_str("</tr>\n");
    for row in &t.head {
        h.push_str("<tr>");
        for cell in row {
            let _ = write!(h, "<td>{}</td>", escape(cell));
        }
        h.push_str("</tr>\n");
    }
    h.push_str("</table></div>\n");
}

fn stats(s: &Stats) -> String {
    let v = stages::figure::format_value;
    match s {
        Stats::Numeric { count, min, max, mean, std, nan } => {
            let mut t = format!("min {} · max {} · mean {}", v(*min), v(*max), v(*mean));
            if let Some(std) = std {
                t.push_str(&format!(" · std {}", v(*std)));
            }
            if *nan > 0 {
                t.push_str(&format!(" · {nan} NaN or infinite"));
            }
            if *count == 0 {
                t = format!("{nan} NaN or infinite, no finite value");
            }
            t
        }
        Stats::Boolean { trues, falses } => format!("{trues} true · {falses} false"),
        Stats::Text { distinct, min_len, max_len } => {
            format!("{distinct} distinct · length {min_len} to {max_len}")
        }
        Stats::Lengths { min, max, mean } => {
            format!("length {min} to {max} · mean {}", v(*mean))
        }
        Stats::None => String::new(),
    }
}

fn base64(bytes: &[u8]) -> String {
    base64::engine::general_purpose::STANDARD.encode(bytes)
}

/// Width and height from a PNG's header.
fn png_size(png: &[u8]) -> Option<(u32, u32)> {
    if png.len() < 24 || &png[..8] != b"\x89PNG\r\n\x1a\n" || &png[12..16] != b"IHDR" {
        return None;
    }
    let be = |b: &[u8]| u32::from_be_bytes([b[0], b[1], b[2], b[3]]);
    Some((be(&png[16..20]), be(&png[20..24])))
}

/// The first 12 hex digits of a key or digest.
pub fn short(hex: &str) -> String {
    hex.chars().take(12).collect()
}

fn cut(s: &str, n: usize) -> String {
    if s.chars().count() > n {
        let t: String = s.chars().take(n - 1).collect();
        format!("{t}…")
    } else {
        s.to_string()
    }
}

/// A byte count for people: 812 B, 12.4 KiB, 3.1 MiB.
pub fn bytes(n: u64) -> String {
    const UNITS: [&str; 4] = ["KiB", "MiB", "GiB", "TiB"];
    if n < 1024 {
        return format!("{n} B");
    }
    let mut v = n as f64 / 1024.0;
    let mut unit = 0;
    while v >= 1024.0 && unit + 1 < UNITS.len() {
        v /= 1024.0;
        unit += 1;
    }
    if v < 10.0 {
        format!("{v:.1} {}", UNITS[unit])
    } else {
        format!("{v:.0} {}", UNITS[unit])
    }
}

/// A wall time for people: 0.042 s, 3.2 s, 2 min 1 s, 1 h 5 min.
pub fn duration(seconds: f64) -> String {
    if !seconds.is_finite() || seconds < 0.0 {
        return "?".into();
    }
    if seconds < 1.0 {
        return format!("{seconds:.3} s");
    }
    if seconds < 60.0 {
        return format!("{seconds:.1} s");
    }
    let total = seconds.round() as u64;
    let (h, m, s) = (total / 3600, total / 60 % 60, total % 60);
    if h > 0 {
        format!("{h} h {m} min")
    } else {
        format!("{m} min {s} s")
    }
}

/// A Unix time as a UTC date and time, `2024-03-01 14:05 UTC`.
pub fn date(unix: u64) -> String {
    let days = (unix / 86_400) as i64;
    let secs = unix % 86_400;
    // Howard Hinnant's civil_from_days.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!("{year:04}-{month:02}-{day:02} {:02}:{:02} UTC", secs / 3600, secs / 60 % 60)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stage_ids_are_plain_and_distinct() {
        assert_eq!(stage_id("pg"), "stage-pg");
        assert_eq!(stage_id("pg@seed=1,lr=0.5"), "stage-pg.40seed.3d1.2clr.3d0.2e5");
        assert_ne!(stage_id("a@b"), stage_id("a_40b"));
        assert_eq!(stage_id("é"), "stage-.c3.a9");
    }

    #[test]
    fn text_is_escaped_for_content_and_attributes() {
        assert_eq!(escape(r#"a<b & "c" 'd'>"#), "a&lt;b &amp; &quot;c&quot; &#39;d&#39;&gt;");
    }

    #[test]
    fn sizes_durations_and_dates_read_as_people_write_them() {
        assert_eq!(bytes(812), "812 B");
        assert_eq!(bytes(12_700), "12 KiB");
        assert_eq!(bytes(3_250_000), "3.1 MiB");
        assert_eq!(duration(0.0421), "0.042 s");
        assert_eq!(duration(3.21), "3.2 s");
        assert_eq!(duration(121.0), "2 min 1 s");
        assert_eq!(duration(3900.0), "1 h 5 min");
        // Dates checked against `date -u -d @SECONDS`.
        assert_eq!(date(0), "1970-01-01 00:00 UTC");
        assert_eq!(date(951_782_400), "2000-02-29 00:00 UTC");
        assert_eq!(date(1_709_301_900), "2024-03-01 14:05 UTC");
        assert_eq!(date(4_107_542_399), "2100-02-28 23:59 UTC");
    }

    #[test]
    fn png_sizes_come_from_the_header() {
        let mut png = b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR".to_vec();
        png.extend_from_slice(&960u32.to_be_bytes());
        png.extend_from_slice(&600u32.to_be_bytes());
        assert_eq!(png_size(&png), Some((960, 600)));
        assert_eq!(png_size(b"GIF89a"), None);
    }
}
