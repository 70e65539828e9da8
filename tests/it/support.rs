//! A small project builder: a temp dir with pipeline files, and helpers to run the binary in
//! it and read its JSON events.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

pub struct Project {
    dir: tempfile::TempDir,
}

/// The result of one command.
pub struct Run {
    pub code: i32,
    pub stdout: String,
    pub stderr: String,
}

impl Run {
    /// Every stdout line parsed as JSON.
    pub fn events(&self) -> Vec<Value> {
        self.stdout
            .lines()
            .map(|l| {
                serde_json::from_str(l)
                    .unwrap_or_else(|e| panic!("not json ({e}): {l}\nstderr: {}", self.stderr))
            })
            .collect()
    }

    /// The summary event (asserted to be the last one).
    pub fn summary(&self) -> Value {
        let events = self.events();
        let last =
            events.last().cloned().unwrap_or_else(|| panic!("no events; stderr: {}", self.stderr));
        assert_eq!(last["event"], "summary", "last event is not the summary: {last}");
        last
    }

    /// Stage name → status from the summary.
    pub fn statuses(&self) -> BTreeMap<String, String> {
        self.summary()["stages"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| {
                (s["name"].as_str().unwrap().to_string(), s["status"].as_str().unwrap().to_string())
            })
            .collect()
    }

    /// Stage name → key from the summary.
    pub fn keys(&self) -> BTreeMap<String, String> {
        self.summary()["stages"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| (s["name"].as_str().unwrap().to_string(), s["key"].to_string()))
            .collect()
    }

    /// Stage name → outputs from the summary.
    pub fn outputs(&self) -> BTreeMap<String, Value> {
        self.summary()["stages"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| (s["name"].as_str().unwrap().to_string(), s["outputs"].clone()))
            .collect()
    }

    /// The names of the stages whose summary status is `status`.
    pub fn with_status(&self, status: &str) -> Vec<String> {
        self.statuses().into_iter().filter(|(_, s)| s == status).map(|(n, _)| n).collect()
    }

    #[track_caller]
    pub fn ok(self) -> Self {
        assert_eq!(
            self.code, 0,
            "exit code {}\nstdout: {}\nstderr: {}",
            self.code, self.stdout, self.stderr
        );
        self
    }
}

impl Project {
    pub fn new() -> Self {
        Self { dir: tempfile::tempdir().unwrap() }
    }

    pub fn path(&self) -> &Path {
        self.dir.path()
    }

    /// Write `text` to `name` inside the project.
    pub fn file(&self, name: &str, text: &str) -> &Self {
        let path = self.dir.path().join(name);
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent).unwrap();
        }
        std::fs::write(path, text).unwrap();
        self
    }

    pub fn join(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }

    /// Run `pipeline ARGS` in the project folder.
    pub fn run(&self, args: &[&str]) -> Run {
        self.run_in(self.dir.path(), args)
    }

    /// Run `pipeline ARGS` with `cwd` as working directory.
    pub fn run_in(&self, cwd: &Path, args: &[&str]) -> Run {
        let out: Output = command(cwd).args(args).output().unwrap();
        Run {
            code: out.status.code().unwrap_or(-1),
            stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
            stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
        }
    }
}

/// The binary with a clean environment for the cache location.
pub fn command(cwd: &Path) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_pipeline"));
    c.current_dir(cwd).env_remove("PIPELINE_CACHE_DIR");
    c
}

/// A chain and a side branch:
/// `c` (constant) → `a` (add, b from `d`) → `s` (sleep) → `t` (text); `d` (constant) → `a`;
/// `e` (constant) on its own.
pub const CHAIN: &str = "\
name: chain
seed: 7
stages:
  c:
    kind: constant
    with: { value: 1, rows: 3 }
  d:
    kind: constant
    with: { value: 10, rows: 3 }
  a:
    kind: add
    inputs: { a: c.value, b: d.value }
  s:
    kind: sleep
    inputs: { input: a.sum }
    with: { ms: 1 }
  t:
    kind: text
    inputs: { input: s.output }
    with: { text: sums }
  e:
    kind: constant
    with: { value: 5 }
outputs:
  s.output: results/sums.parquet
  t.file: results/sums.txt
";

/// A Parquet file written by the binary, as one table (through the engine's own reader).
pub fn read_table(path: &Path) -> arrow::record_batch::RecordBatch {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    engine::artifact::parquet_to_table(bytes)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .0
}

/// A constant, a fan-out of one `add` per offset (a `matrix:` stage), their sums gathered into a
/// total, and a text file: the pipeline of the Slurm and remote-cache tests.
pub fn fan_pipeline(offsets: &[u32]) -> String {
    let offsets: Vec<String> = offsets.iter().map(u32::to_string).collect();
    format!(
        "\
name: fan
seed: 5
stages:
  c:
    kind: constant
    with: {{ value: 2, rows: 3 }}
  d:
    kind: add
    matrix: {{ offset: [{}] }}
    inputs: {{ a: c.value }}
    with: {{ offset: \"${{matrix.offset}}\" }}
  total:
    kind: sum
    inputs: {{ all: \"d.sum[*]\" }}
  t:
    kind: text
    inputs: {{ input: total.total }}
    with: {{ text: done }}
outputs:
  d.sum[*]: out/all.parquet
  total.total: out/total.parquet
  t.file: out/done.txt
",
        offsets.join(", ")
    )
}

/// The output files of [`fan_pipeline`].
pub const FAN_FILES: [&str; 3] = ["out/all.parquet", "out/total.parquet", "out/done.txt"];
