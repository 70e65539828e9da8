//! Bad pipelines, data-driven: every `tests/fixtures/bad/*.yaml` holds its expected messages in
//! header comments (`# expect: …`, one per message, `# at: LINE:COL` for the first, `# args:`
//! for extra arguments). Each is refused by `run` with exit code 2, before anything is
//! written to the cache.

use std::path::Path;

use crate::support::Project;

struct Case {
    args: Vec<String>,
    expect: Vec<String>,
    at: Option<String>,
}

fn parse(text: &str) -> Case {
    let mut case = Case { args: Vec::new(), expect: Vec::new(), at: None };
    for line in text.lines().take_while(|l| l.starts_with('#')) {
        if let Some(e) = line.strip_prefix("# expect: ") {
            case.expect.push(e.to_string());
        } else if let Some(a) = line.strip_prefix("# at: ") {
            case.at = Some(a.to_string());
        } else if let Some(a) = line.strip_prefix("# args: ") {
            case.args = a.split_whitespace().map(str::to_string).collect();
        }
    }
    case
}

#[test]
fn every_bad_fixture_is_refused_with_its_message() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/bad");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "yaml"))
        .collect();
    files.sort();
    assert!(files.len() >= 25, "fixtures missing in {}", dir.display());
    let mut failures = Vec::new();
    for file in &files {
        let name = file.file_name().unwrap().to_string_lossy().into_owned();
        let text = std::fs::read_to_string(file).unwrap();
        let case = parse(&text);
        assert!(!case.expect.is_empty(), "{name} has no `# expect:` line");
        let p = Project::new();
        p.file(&name, &text);
        let mut args = vec!["run".to_string(), name.clone(), "--json".to_string()];
        args.extend(case.args.iter().cloned());
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let r = p.run(&args);
        let mut problems = Vec::new();
        if r.code != 2 {
            problems.push(format!("exit code {} instead of 2", r.code));
        }
        for e in &case.expect {
            if !r.stderr.contains(&format!("error: {e}")) && !r.stderr.contains(e.as_str()) {
                problems.push(format!("missing message `{e}`"));
            }
        }
        if !r.stderr.starts_with("error: ") {
            problems.push("stderr does not start with `error: `".into());
        }
        if let Some(at) = &case.at {
            if !r.stderr.contains(&format!(" --> {name}:{at}\n")) {
                problems.push(format!("no position {name}:{at}"));
            }
            // The offending line is shown with a caret (unless the position is the end of
            // the file, past its last line).
            let line: usize = at.split(':').next().and_then(|l| l.parse().ok()).unwrap_or(0);
            let past_end = line > text.lines().count();
            if !past_end && (!r.stderr.contains(" | ") || !r.stderr.contains('^')) {
                problems.push("no source line with a caret".into());
            }
        }
        if !r.stdout.is_empty() {
            problems.push(format!("stdout is not empty: {}", r.stdout));
        }
        if p.join(".pipeline").exists() {
            problems.push("the cache was created".into());
        }
        if !problems.is_empty() {
            failures.push(format!("{name}: {}\n--- stderr:\n{}", problems.join("; "), r.stderr));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n\n"));
}

#[test]
fn a_missing_or_unreadable_file_is_refused() {
    let p = Project::new();
    let r = p.run(&["run", "nope.yaml"]);
    assert_eq!(r.code, 2);
    assert!(r.stderr.starts_with("error: cannot read pipeline file `nope.yaml`: "), "{}", r.stderr);
    std::fs::create_dir(p.join("dir.yaml")).unwrap();
    let r = p.run(&["check", "dir.yaml"]);
    assert_eq!(r.code, 2);
    assert!(r.stderr.contains("cannot read pipeline file `dir.yaml`"), "{}", r.stderr);
    p.file("bin.yaml", "");
    std::fs::write(p.join("bin.yaml"), [0xff, 0xfe, 0x00]).unwrap();
    let r = p.run(&["check", "bin.yaml"]);
    assert_eq!(r.code, 2);
    assert!(r.stderr.contains("is not utf-8"), "{}", r.stderr);
    assert!(!p.join(".pipeline").exists());
}

#[test]
fn usage_errors_exit_2() {
    let p = Project::new();
    p.file("p.yaml", crate::support::CHAIN);
    for args in [
        vec!["run", "p.yaml", "--only", "cc"],
        vec!["run", "p.yaml", "--force", "zz"],
        vec!["run", "p.yaml", "--jobs", "0"],
        vec!["run", "p.yaml", "--set", "novalue"],
        vec!["frobnicate"],
        vec!["stages", "constnat"],
        vec!["export", "p.yaml", "c.value", "-o", "x.parquet"],
    ] {
        let r = p.run(&args);
        assert_eq!(r.code, 2, "{args:?}: {}", r.stderr);
        assert!(r.stderr.contains("error"), "{args:?}: {}", r.stderr);
    }
    let r = p.run(&["run", "p.yaml", "--only", "cc"]);
    assert!(r.stderr.contains("did you mean `c`?"), "{}", r.stderr);
    assert!(!p.join(".pipeline").exists());
}
