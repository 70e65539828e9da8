//! `pipeline report`: the HTML parses strictly (it is written as well-formed XML), every stage
//! has its section with the right state, every image decodes, nothing points outside the file;
//! a pipeline never run, a failed stage, a damaged entry and a corrupt object each give a
//! report that says so at the stage concerned. `pipelines.rs` checks the reports of the
//! shipped pipelines (figures, tables, training curves) with [`check`].

use std::collections::BTreeMap;
use std::path::Path;

use base64::Engine as _;
use roxmltree::{Document, Node};

use crate::support::{Project, CHAIN};

/// What [`check`] found in a report.
pub struct Checked {
    /// The order of the stage sections.
    pub order: Vec<String>,
    /// Stage name → the state class of its section (`fresh`, `stale`, `never`, `failed`).
    pub states: BTreeMap<String, String>,
    /// Stage name → the text of its section.
    pub texts: BTreeMap<String, String>,
    /// Decoded images: (alt text, format, width, height).
    pub images: Vec<(String, &'static str, u32, u32)>,
    pub bytes: usize,
}

/// Runs `pipeline report ARGS -o report.html` in `p` and checks the file's structure.
pub fn check(p: &Project, args: &[&str]) -> Checked {
    let out = p.join("report.html");
    let mut all = vec!["report"];
    all.extend_from_slice(args);
    all.extend(["-o", out.to_str().unwrap()]);
    let run = p.run(&all);
    assert_eq!(run.code, 0, "report failed: {}\n{}", run.stderr, run.stdout);
    assert!(run.stderr.starts_with("wrote "), "{}", run.stderr);
    let html = std::fs::read_to_string(&out).unwrap();
    structure(&html)
}

/// The checks of one report's text.
pub fn structure(html: &str) -> Checked {
    assert!(html.starts_with("<!DOCTYPE html>\n"), "{}", &html[..40]);
    let doc = Document::parse_with_options(
        html,
        roxmltree::ParsingOptions { allow_dtd: true, ..Default::default() },
    )
    .unwrap_or_else(|e| panic!("the report is not well-formed: {e}"));
    let root = doc.root_element();
    assert_eq!(root.tag_name().name(), "html");
    for node in doc.descendants().filter(Node::is_element) {
        let tag = node.tag_name().name();
        assert!(!matches!(tag, "script" | "link" | "iframe" | "object" | "embed"), "<{tag}>");
        for a in node.attributes() {
            if a.name() == "xmlns" {
                continue;
            }
            let local = a.value().starts_with('#')
                || a.value().starts_with("data:")
                || !a.value().contains("://");
            assert!(local, "<{tag} {}=\"{}\"> points outside the file", a.name(), a.value());
        }
    }
    let style: String =
        doc.descendants().filter(|n| n.has_tag_name("style")).filter_map(|n| n.text()).collect();
    assert!(!style.contains("url(") && !style.contains("@import"), "external style");
    // Every link inside the file names an element that exists.
    let all_ids: Vec<&str> = doc.descendants().filter_map(|n| n.attribute("id")).collect();
    let unique: std::collections::BTreeSet<&str> = all_ids.iter().copied().collect();
    assert_eq!(unique.len(), all_ids.len(), "ids are unique");
    for href in doc.descendants().filter_map(|n| n.attribute("href")) {
        let target = href.strip_prefix('#').unwrap_or_else(|| panic!("href {href}"));
        assert!(unique.contains(target), "dangling link {href}");
    }
    let mut states = BTreeMap::new();
    let mut texts = BTreeMap::new();
    let mut ids = BTreeMap::new();
    for section in doc.descendants().filter(|n| n.has_tag_name("section")) {
        let Some(name) = section.attribute("data-stage") else { continue };
        let id = section.attribute("id").expect("a stage section has an id");
        assert!(id.starts_with("stage-"), "{name}: id {id}");
        let classes: Vec<&str> = section.attribute("class").unwrap_or("").split(' ').collect();
        assert!(classes.contains(&"stage"), "{name}: {classes:?}");
        let state = classes.iter().find(|c| ["fresh", "stale", "never", "failed"].contains(c));
        let state = state.unwrap_or_else(|| panic!("{name}: no state in {classes:?}"));
        assert!(states.insert(name.to_string(), state.to_string()).is_none(), "two {name}");
        let text: String =
            section.descendants().filter(Node::is_text).filter_map(|n| n.text()).collect();
        texts.insert(name.to_string(), text);
        ids.insert(name.to_string(), id.to_string());
    }
    // The graph links every stage's section and shows its state.
    let graph = doc
        .descendants()
        .find(|n| {
            n.has_tag_name("svg")
                && n.attribute("class").is_some_and(|c| c.split(' ').any(|c| c == "dag"))
        })
        .expect("the graph");
    for (name, state) in &states {
        let href = format!("#{}", ids[name]);
        let link = graph
            .descendants()
            .find(|n| n.attribute("href") == Some(href.as_str()))
            .unwrap_or_else(|| panic!("no node links {name}"));
        let g = link.first_element_child().unwrap();
        assert_eq!(g.attribute("class"), Some(format!("node {state}").as_str()), "{name}");
    }
    let mut images = Vec::new();
    for img in doc.descendants().filter(|n| n.has_tag_name("img")) {
        let alt = img.attribute("alt").expect("every image has alt text").to_string();
        let src = img.attribute("src").unwrap();
        let (kind, data) = src
            .strip_prefix("data:image/png;base64,")
            .map(|d| ("png", d))
            .or_else(|| src.strip_prefix("data:image/svg+xml;base64,").map(|d| ("svg", d)))
            .unwrap_or_else(|| panic!("{alt}: src is not an inline PNG or SVG"));
        let bytes = base64::engine::general_purpose::STANDARD.decode(data).unwrap();
        let (w, h) = if kind == "png" { png_size(&bytes) } else { svg_size(&bytes) };
        assert!(w > 0 && h > 0, "{alt}: {w}×{h}");
        if let (Some(aw), Some(ah)) = (img.attribute("width"), img.attribute("height")) {
            assert_eq!((aw.parse::<u32>().unwrap(), ah.parse::<u32>().unwrap()), (w, h), "{alt}");
        }
        images.push((alt, kind, w, h));
    }
    let order =
        doc.descendants().filter_map(|n| n.attribute("data-stage")).map(str::to_string).collect();
    Checked { order, states, texts, images, bytes: html.len() }
}

/// Decodes a PNG fully; its size.
pub(crate) fn png_size(bytes: &[u8]) -> (u32, u32) {
    let mut reader = png::Decoder::new(bytes).read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    (info.width, info.height)
}

/// Parses an SVG strictly; the size its root declares. It must not point outside itself.
fn svg_size(bytes: &[u8]) -> (u32, u32) {
    let text = std::str::from_utf8(bytes).unwrap();
    let doc = Document::parse(text).unwrap_or_else(|e| panic!("bad svg: {e}"));
    let root = doc.root_element();
    assert_eq!(root.tag_name().name(), "svg");
    for a in doc.descendants().flat_map(|n| n.attributes()) {
        assert!(a.name() == "xmlns" || !a.value().contains("://"), "{}={}", a.name(), a.value());
    }
    let dim = |name: &str| root.attribute(name).and_then(|v| v.parse().ok()).unwrap_or(0);
    (dim("width"), dim("height"))
}

const STAGES: [&str; 5] = ["a", "c", "d", "e", "s"];

#[test]
fn a_pipeline_never_run_gives_a_report_that_says_so() {
    let p = Project::new();
    p.file("chain.yaml", CHAIN);
    let r = check(&p, &["chain.yaml"]);
    assert!(!p.join(".pipeline").exists(), "report does not create the cache");
    let names: Vec<&str> = r.states.keys().map(String::as_str).collect();
    assert_eq!(names, [&STAGES[..], &["t"]].concat());
    assert!(r.states.values().all(|s| s == "never"), "{:?}", r.states);
    assert!(r.texts["a"].contains("never run"));
    assert!(r.texts["a"].contains("not known until its inputs are computed"));
    let html = std::fs::read_to_string(p.join("report.html")).unwrap();
    assert!(html.contains("There is no cache at"));
    assert!(r.images.is_empty());
}

#[test]
fn a_run_report_shows_states_reasons_parameters_tables_and_problems() {
    let p = Project::new();
    p.file("chain.yaml", CHAIN);
    p.run(&["run", "chain.yaml", "-q"]).ok();
    let r = check(&p, &["chain.yaml"]);
    assert!(r.states.values().all(|s| s == "fresh"), "{:?}", r.states);
    // Parameters differing from the defaults are marked; tables are summarized.
    let c = &r.texts["c"];
    assert!(c.contains("2 of 4 differ from the kind's defaults"), "{c}");
    assert!(c.contains("3 rows × 1 columns; metadata label = constant"), "{c}");
    assert!(c.contains("min 1 · max 1 · mean 1 · std 0"), "{c}");
    assert!(r.texts["a"].contains("c.value"), "inputs name their producer");

    // A changed parameter: `c` and what follows are stale, with the reason `status` gives.
    let r = check(&p, &["chain.yaml", "--set", "c.value=2"]);
    assert_eq!(r.states["c"], "stale");
    assert!(r.texts["c"].contains("with.value 1.0 → 2.0"), "{}", r.texts["c"]);
    assert_eq!(r.states["a"], "stale");
    assert!(r.texts["a"].contains("input a comes from c, which will re-run"));
    assert_eq!(r.states["e"], "fresh");

    // A damaged entry and a corrupt object are said where they are.
    let status = p.run(&["run", "chain.yaml", "--json", "-q"]).ok();
    let keys = status.keys();
    let outputs = status.outputs();
    let key = keys["d"].trim_matches('"').to_string();
    std::fs::write(p.join(&format!(".pipeline/entries/{}/{}.json", &key[..2], &key[2..])), "{")
        .unwrap();
    let digest = outputs["e"]["value"].as_str().unwrap().to_string();
    let object = p.join(&format!(".pipeline/objects/{}/{}", &digest[..2], &digest[2..]));
    let mut bytes = std::fs::read(&object).unwrap();
    bytes[10] ^= 0x40;
    std::fs::write(&object, bytes).unwrap();
    let r = check(&p, &["chain.yaml"]);
    assert_eq!(r.states["d"], "stale");
    assert!(r.texts["d"].contains("cached result missing"), "{}", r.texts["d"]);
    assert!(r.texts["d"].contains("is damaged (it does not parse)"), "{}", r.texts["d"]);
    assert!(r.texts["e"].contains("the stored object is corrupt"), "{}", r.texts["e"]);
}

#[test]
fn a_failed_stage_is_shown_failed_with_its_error_and_its_dependents_never_run() {
    let p = Project::new();
    p.file(
        "f.yaml",
        "name: f\nstages:\n  c: { kind: constant, with: { value: 3 } }\n  bad: { kind: fail, inputs: { input: c.value }, with: { message: disk on fire } }\n  after: { kind: add, inputs: { a: bad.value } }\n",
    );
    assert_eq!(p.run(&["run", "f.yaml", "-q"]).code, 1);
    let r = check(&p, &["f.yaml"]);
    assert_eq!(r.states["c"], "fresh");
    assert_eq!(r.states["bad"], "failed");
    let bad = &r.texts["bad"];
    assert!(bad.contains("its last run failed: the fail stage gave up: disk on fire"), "{bad}");
    assert!(bad.contains("failed after "), "{bad}");
    assert_eq!(r.states["after"], "never");
    // `status` says the same.
    let status = p.run(&["status", "f.yaml"]).ok();
    let line = "stale  bad: never run; its last run failed: the fail stage gave up: disk on fire";
    assert!(status.stdout.contains(line), "{}", status.stdout);
    // With another message the key is another, and the old failure is not this key's.
    let r = check(&p, &["f.yaml", "--set", "bad.message=other"]);
    assert_eq!(r.states["bad"], "never");
}

#[test]
fn a_wide_fan_out_reports_every_stage() {
    let mut text =
        String::from("name: fan\nstages:\n  root: { kind: constant, with: { rows: 4 } }\n");
    for i in 0..40 {
        text.push_str(&format!(
            "  leaf{i}: {{ kind: add, inputs: {{ a: root.value }}, with: {{ offset: {i} }} }}\n"
        ));
    }
    text.push_str("  total:\n    kind: sum\n    inputs:\n");
    for i in 0..40 {
        text.push_str(&format!("      t{i}: leaf{i}.sum\n"));
    }
    let p = Project::new();
    p.file("fan.yaml", &text);
    p.run(&["run", "fan.yaml", "-q"]).ok();
    let r = check(&p, &["fan.yaml"]);
    assert_eq!(r.states.len(), 42);
    assert!(r.states.values().all(|s| s == "fresh"));
}

#[test]
fn report_needs_an_output_and_a_valid_pipeline() {
    let p = Project::new();
    p.file("chain.yaml", CHAIN);
    assert_eq!(p.run(&["report", "chain.yaml"]).code, 2);
    let bad = p.run(&["report", "missing.yaml", "-o", "r.html"]);
    assert_eq!(bad.code, 2, "{}", bad.stderr);
    assert!(!Path::new(&p.join("r.html")).exists());
}
