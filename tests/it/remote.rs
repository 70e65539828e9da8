//! `--remote s3://…` against a real S3-compatible server on 127.0.0.1 (see `services.rs`): the
//! same outputs as a local run, byte for byte; a fresh cache that pulls instead of recomputing;
//! no request at all when everything is local; `push`, `pull` and `gc --remote`; a flipped byte
//! in a remote object that is detected and never used; the server killed during an upload and
//! restarted; two controllers on one remote computing each key once; Slurm with a remote.

use std::collections::BTreeMap;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::services::{free_ports, s3, slurm, Service, S3};
use crate::support::{command, fan_pipeline, Project, Run, FAN_FILES};

/// The fan-out of three `add`s (see `support::fan_pipeline`).
fn fan() -> String {
    fan_pipeline(&[1, 2, 3])
}

fn with_remote(server: &S3, p: &Project, args: &[&str], url: &str) -> Command {
    let mut c = command(p.path());
    server.env(&mut c);
    c.args(args).args(["--remote", url]);
    c
}

fn output(mut c: Command) -> Run {
    let out = c.output().unwrap();
    Run {
        code: out.status.code().unwrap_or(-1),
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
    }
}

fn remote_run(server: &S3, p: &Project, args: &[&str], url: &str) -> Run {
    output(with_remote(server, p, args, url))
}

fn read(p: &Project, path: &str) -> Vec<u8> {
    std::fs::read(p.join(path)).unwrap_or_else(|e| panic!("{path}: {e}"))
}

fn same_files(a: &Project, b: &Project, files: &[&str]) {
    for f in files {
        assert_eq!(read(a, f), read(b, f), "{f} differs");
    }
}

fn bucket_of(url: &str) -> &str {
    url.trim_start_matches("s3://").split('/').next().unwrap()
}

/// The digest of output `port` of `stage` in a run's summary.
fn digest(r: &Run, stage: &str, port: &str) -> String {
    r.outputs()[stage][port].as_str().unwrap_or_else(|| panic!("{stage}.{port}")).to_string()
}

#[test]
fn a_pipeline_under_a_remote_matches_a_local_run_and_a_fresh_cache_pulls() {
    let server = s3();
    let url = server.bucket("same");
    let local = Project::new();
    local.file("p.yaml", &fan());
    let here = local.run(&["run", "p.yaml", "--json"]).ok();

    let a = Project::new();
    a.file("p.yaml", &fan());
    let there = remote_run(server, &a, &["run", "p.yaml", "--json"], &url).ok();
    assert_eq!(here.keys(), there.keys());
    assert_eq!(here.outputs(), there.outputs());
    same_files(&local, &a, &FAN_FILES);
    let stages = there.statuses().len();
    assert_eq!(there.with_status("ran").len(), stages);
    // Every entry and every object it names is in the bucket.
    let bucket = bucket_of(&url);
    assert_eq!(server.keys(bucket, "cache/entries/").len(), stages);
    assert!(server.keys(bucket, "cache/leases/").is_empty(), "leases are removed when done");
    for (stage, outputs) in there.outputs() {
        for (port, d) in outputs.as_object().unwrap() {
            let key = format!("cache/objects/{}", d.as_str().unwrap());
            assert!(server.keys(bucket, &key).len() == 1, "{stage}.{port}: {key} is not there");
        }
    }

    // Another machine (a fresh cache) gets every result from the remote: nothing runs.
    let b = Project::new();
    b.file("p.yaml", &fan());
    assert_bucket_sound(server, bucket);
    let pulled = remote_run(server, &b, &["run", "p.yaml", "--json"], &url).ok();
    assert_eq!(pulled.with_status("cached").len(), stages, "{}", pulled.stdout);
    assert_eq!(pulled.keys(), here.keys());
    same_files(&local, &b, &FAN_FILES);
    // What was fetched is kept here, verified.
    let verify = b.run(&["verify"]).ok();
    assert!(verify.stdout.contains("clean"), "{}", verify.stdout);
    let status = remote_run(server, &b, &["status", "p.yaml"], &url).ok();
    assert!(status.stdout.lines().all(|l| l.starts_with("fresh")), "{}", status.stdout);
}

#[test]
fn a_no_op_run_with_everything_local_asks_nothing_of_the_remote() {
    let server = s3();
    let url = server.bucket("noop");
    let p = Project::new();
    p.file("p.yaml", &fan());
    remote_run(server, &p, &["run", "p.yaml", "--json"], &url).ok();
    // The same remote behind an endpoint where nothing listens: any request would fail the
    // run (after the client's retries), so a clean exit means none was sent.
    let closed = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = closed.local_addr().unwrap().port();
    drop(closed);
    let mut c = with_remote(server, &p, &["run", "p.yaml", "--json"], &url);
    c.env("AWS_ENDPOINT", format!("http://127.0.0.1:{port}"));
    let again = output(c).ok();
    assert_eq!(again.with_status("cached").len(), again.statuses().len());
    let mut c = with_remote(server, &p, &["status", "p.yaml"], &url);
    c.env("AWS_ENDPOINT", format!("http://127.0.0.1:{port}"));
    let status = output(c).ok();
    assert!(status.stdout.lines().all(|l| l.starts_with("fresh")), "{}", status.stdout);
}

#[test]
fn push_pull_and_gc_remote() {
    let server = s3();
    let url = server.bucket("sync");
    let bucket = bucket_of(&url);
    // Computed here without a remote, then pushed.
    let a = Project::new();
    a.file("p.yaml", &fan());
    let first = a.run(&["run", "p.yaml", "--json"]).ok();
    let stages = first.statuses().len();
    // What this variant wrote (the second variant's run below writes the same paths).
    let first_files: Vec<Vec<u8>> = FAN_FILES.iter().map(|f| read(&a, f)).collect();
    let push = remote_run(server, &a, &["push", "p.yaml"], &url).ok();
    assert!(push.stdout.contains(&format!("pushed {stages} entries")), "{}", push.stdout);
    let again = remote_run(server, &a, &["push", "p.yaml"], &url).ok();
    assert!(
        again.stdout.contains(&format!("pushed 0 entries to {url} ({stages} were there")),
        "{}",
        again.stdout
    );
    // A second variant (another constant) pushed too.
    let b_run = a.run(&["run", "p.yaml", "--set", "c.value=7", "--json"]).ok();
    remote_run(server, &a, &["push", "p.yaml", "--set", "c.value=7"], &url).ok();
    let both = server.keys(bucket, "cache/entries/").len();
    assert_eq!(both, stages + b_run.with_status("ran").len());

    // A fresh cache pulls the first variant, then runs it without the remote: all cached.
    let b = Project::new();
    b.file("p.yaml", &fan());
    let pull = remote_run(server, &b, &["pull", "p.yaml"], &url).ok();
    assert!(pull.stdout.contains(&format!("pulled {stages} entries")), "{}", pull.stdout);
    let cached = b.run(&["run", "p.yaml", "--json"]).ok();
    assert_eq!(cached.with_status("cached").len(), stages);
    assert_eq!(cached.outputs(), first.outputs());
    for (f, bytes) in FAN_FILES.iter().zip(&first_files) {
        assert_eq!(&read(&b, f), bytes, "{f} differs from the first variant's");
    }

    // gc --remote for the first variant alone drops the second's entries and the objects no
    // remaining entry names; the first still pulls whole.
    let gc = remote_run(server, &a, &["gc", "p.yaml", "--grace", "0"], &url).ok();
    assert!(gc.stdout.contains("remote s3://sync/cache: removed"), "{}", gc.stdout);
    assert_eq!(server.keys(bucket, "cache/entries/").len(), stages);
    let named: std::collections::BTreeSet<String> = first
        .outputs()
        .values()
        .flat_map(|o| {
            o.as_object()
                .unwrap()
                .values()
                .map(|d| d.as_str().unwrap().to_string())
                .collect::<Vec<_>>()
        })
        .collect();
    let objects: std::collections::BTreeSet<String> = server
        .keys(bucket, "cache/objects/")
        .iter()
        .map(|k| k.rsplit('/').next().unwrap().to_string())
        .collect();
    assert_eq!(objects, named, "exactly the objects the kept entries name");
    let c = Project::new();
    c.file("p.yaml", &fan());
    let fresh = remote_run(server, &c, &["run", "p.yaml", "--json"], &url).ok();
    assert_eq!(fresh.with_status("cached").len(), stages);
    assert_bucket_sound(server, bucket);
}

#[test]
fn a_flipped_byte_in_a_remote_object_is_detected_and_never_used() {
    let server = s3();
    let url = server.bucket("flip");
    let bucket = bucket_of(&url);
    let a = Project::new();
    a.file("p.yaml", &fan());
    let first = remote_run(server, &a, &["run", "p.yaml", "--json"], &url).ok();
    let total = digest(&first, "total", "total");
    let key = format!("cache/objects/{total}");
    let good = server.get(bucket, &key);
    let mut bad = good.clone();
    let at = bad.len() / 2;
    bad[at] ^= 0x01;
    server.put(bucket, &key, &bad);

    // A fresh cache: the corrupt object is refused, `total` (whose result it is) is computed
    // again, the right bytes go back up, and the outputs are those of the first run.
    let b = Project::new();
    b.file("p.yaml", &fan());
    let second = remote_run(server, &b, &["run", "p.yaml", "--json"], &url).ok();
    assert_eq!(second.with_status("ran"), vec!["total".to_string()], "{}", second.stdout);
    assert_eq!(second.keys(), first.keys());
    same_files(&a, &b, &FAN_FILES);
    assert_eq!(server.get(bucket, &key), good, "the remote object is right again");
    assert_bucket_sound(server, bucket);
    assert!(b.run(&["verify"]).ok().stdout.contains("clean"));
}

#[test]
fn two_controllers_on_one_remote_compute_each_key_once() {
    let server = s3();
    let url = server.bucket("two");
    // Slow stages, so that the two runs overlap on every key.
    let text = "\
name: two
seed: 1
stages:
  c:
    kind: constant
    with: { value: 1, rows: 2 }
  s:
    kind: sleep
    matrix: { ms: [300, 301, 302, 303] }
    inputs: { input: c.value }
    with: { ms: \"${matrix.ms}\" }
  total:
    kind: sum
    inputs: { all: \"s.output[*]\" }
outputs:
  total.total: out/total.parquet
";
    let a = Project::new();
    a.file("p.yaml", text);
    let b = Project::new();
    b.file("p.yaml", text);
    let spawn = |p: &Project| {
        let mut c = with_remote(server, p, &["run", "p.yaml", "--json"], &url);
        c.stdout(Stdio::piped()).stderr(Stdio::piped());
        c.spawn().unwrap()
    };
    let (ca, cb) = (spawn(&a), spawn(&b));
    let (ra, rb) = (ca.wait_with_output().unwrap(), cb.wait_with_output().unwrap());
    let run = |o: std::process::Output| Run {
        code: o.status.code().unwrap_or(-1),
        stdout: String::from_utf8_lossy(&o.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&o.stderr).into_owned(),
    };
    let (ra, rb) = (run(ra).ok(), run(rb).ok());
    let (sa, sb) = (ra.statuses(), rb.statuses());
    let mut ran: BTreeMap<String, usize> = BTreeMap::new();
    for (stage, status) in sa.iter().chain(sb.iter()) {
        assert!(status == "ran" || status == "cached", "{stage}: {status}");
        *ran.entry(stage.clone()).or_default() += usize::from(status == "ran");
    }
    assert!(ran.values().all(|&n| n == 1), "each key computed exactly once: {ran:?}");
    assert_eq!(ra.keys(), rb.keys());
    same_files(&a, &b, &["out/total.parquet"]);
}

#[test]
fn the_s3_server_killed_during_an_upload_and_restarted() {
    // A server of its own: this test kills it.
    let server = S3::start(free_ports(Service::RestartedS3));
    let url = server.bucket("killed");
    let text = "\
name: big
seed: 3
stages:
  n:
    kind: noise
    with: { bytes: 120000000 }
outputs:
  n.file: out/noise.bin
";
    let p = Project::new();
    p.file("p.yaml", text);
    let mut c = with_remote(&server, &p, &["run", "p.yaml", "--json"], &url);
    c.stdout(Stdio::piped()).stderr(Stdio::piped());
    let child = c.spawn().unwrap();
    // Once the multipart upload of the large object has sent a part, the object is not
    // visible yet; then the server is killed and started again.
    let start = Instant::now();
    while !server.log().contains("partNumber=") {
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "no part upload seen: {}",
            server.log()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    // Visible only once completed (the completion is a POST with the upload id).
    let listed = server.keys("killed", "cache/objects/");
    let log = server.log();
    let completed =
        log.lines().any(|l| l.contains("\"POST /killed/cache/objects/") && l.contains("uploadId="));
    assert!(listed.is_empty() || completed, "a partial upload is visible: {listed:?}");
    server.kill();
    server.restart();
    server.bucket("killed");
    let out = child.wait_with_output().unwrap();
    let first = Run {
        code: out.status.code().unwrap_or(-1),
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
    };
    if first.code != 0 {
        assert!(first.stderr.contains("remote cache `s3://killed/cache`"), "{}", first.stderr);
    }
    assert_bucket_sound(&server, "killed");
    // Run again (and push what the restarted, empty server lacks): the run completes, and the
    // remote holds a complete, correct result that a fresh cache pulls whole.
    remote_run(&server, &p, &["run", "p.yaml", "--json"], &url).ok();
    remote_run(&server, &p, &["push", "p.yaml"], &url).ok();
    assert_bucket_sound(&server, "killed");
    let local = Project::new();
    local.file("p.yaml", text);
    local.run(&["run", "p.yaml"]).ok();
    same_files(&local, &p, &["out/noise.bin"]);
    let fresh = Project::new();
    fresh.file("p.yaml", text);
    let pulled = remote_run(&server, &fresh, &["run", "p.yaml", "--json"], &url).ok();
    assert_eq!(pulled.with_status("cached").len(), 1, "{}", pulled.stdout);
    same_files(&local, &fresh, &["out/noise.bin"]);
    assert!(fresh.run(&["verify"]).ok().stdout.contains("clean"));
}

/// Every object in the bucket hashes to its name, and every entry names objects that are there.
fn assert_bucket_sound(server: &S3, bucket: &str) {
    let objects = server.keys(bucket, "cache/objects/");
    for key in &objects {
        let bytes = server.get(bucket, key);
        let name = key.rsplit('/').next().unwrap();
        assert_eq!(blake3::hash(&bytes).to_hex().as_str(), name, "{key} is corrupt");
    }
    for key in server.keys(bucket, "cache/entries/") {
        let entry: serde_json::Value = serde_json::from_slice(&server.get(bucket, &key)).unwrap();
        for d in entry["outputs"].as_object().unwrap().values() {
            let want =
                format!("{bucket_prefix}/objects/{}", d.as_str().unwrap(), bucket_prefix = "cache");
            assert!(objects.contains(&want), "{key} names {want}, which is not there");
        }
    }
}

#[test]
fn a_pipeline_on_slurm_with_a_remote_matches_a_local_run() {
    let server = s3();
    let url = server.bucket("slurm");
    let local = Project::new();
    local.file("p.yaml", &fan());
    let here = local.run(&["run", "p.yaml", "--json"]).ok();
    let cluster = Project::new();
    cluster.file("p.yaml", &fan());
    let mut c =
        with_remote(server, &cluster, &["run", "p.yaml", "--json", "--executor", "slurm"], &url);
    c.env("SLURM_CONF", &slurm().conf);
    let there = output(c).ok();
    assert_eq!(here.keys(), there.keys());
    same_files(&local, &cluster, &FAN_FILES);
    // The workers' results are in the remote: a fresh cache runs nothing.
    let fresh = Project::new();
    fresh.file("p.yaml", &fan());
    let pulled = remote_run(server, &fresh, &["run", "p.yaml", "--json"], &url).ok();
    assert_eq!(pulled.with_status("cached").len(), pulled.statuses().len());
    same_files(&local, &fresh, &FAN_FILES);
}
