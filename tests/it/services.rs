//! Real services for the tests that need them, started once per test binary and stopped by
//! pid when it exits: a one-node Slurm (`tests/services/slurm.sh`: munged, slurmctld, slurmd,
//! listening on 127.0.0.1) and an S3-compatible server (`moto_server`, in memory). A test that needs a service it cannot start fails with the reason;
//! nothing is skipped. `.ci/run` installs the packages (Debian's slurm-wlm and munge; moto from PyPI).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;

/// A running Slurm: point `SLURM_CONF` at `conf` to use it.
pub struct Slurm {
    pub conf: PathBuf,
}

static SLURM: OnceLock<Slurm> = OnceLock::new();

/// The services' places in a test binary's block of ports (see [`free_ports`]).
#[derive(Clone, Copy)]
pub enum Service {
    /// slurmctld and slurmd.
    Slurm = 0,
    /// The shared S3 server.
    S3 = 2,
    /// The S3 server that a test kills and restarts.
    RestartedS3 = 3,
}

/// The first port of `service`, in a block of four that this test binary picks from its pid:
/// below the kernel's ephemeral range (32768 and up, where outgoing connections take their
/// ports, so a daemon could otherwise find its port taken), and moved on to the next block
/// while one of the service's ports is in use (another test binary, or anything else).
pub fn free_ports(service: Service) -> u16 {
    let (offset, count) = match service {
        Service::Slurm => (0, 2),
        s => (s as u16, 1),
    };
    let mut block = (std::process::id() % 3_000) as u16;
    loop {
        let first = 20_000 + block * 4 + offset;
        if (first..first + count).all(|p| std::net::TcpListener::bind(("127.0.0.1", p)).is_ok()) {
            return first;
        }
        block = (block + 1) % 3_000;
    }
}

/// The Slurm of this test binary, started on first use.
pub fn slurm() -> &'static Slurm {
    SLURM.get_or_init(start_slurm)
}

fn start_slurm() -> Slurm {
    let me = std::process::id();
    let dir = std::env::temp_dir().join(format!("pipeline-slurm-{me}"));
    let _ = std::fs::remove_dir_all(&dir);
    let port = free_ports(Service::Slurm);
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/services/slurm.sh");
    let out = Command::new("bash")
        .arg(&script)
        .arg(&dir)
        .arg(port.to_string())
        .output()
        .unwrap_or_else(|e| panic!("cannot run {}: {e}", script.display()));
    let pids = String::from_utf8_lossy(&out.stdout).trim().to_string();
    assert!(
        out.status.success() && !pids.is_empty(),
        "cannot start Slurm ({}): {}\n{}",
        script.display(),
        String::from_utf8_lossy(&out.stderr),
        pids
    );
    // Stops the daemons by pid once this test binary has exited, then removes their state.
    let watch = format!(
        "while kill -0 {me} 2>/dev/null; do sleep 1; done; kill {pids} 2>/dev/null; sleep 8; \
         kill -9 {pids} 2>/dev/null; rm -rf '{}'",
        dir.display()
    );
    watchdog(&watch, "Slurm");
    Slurm { conf: dir.join("slurm.conf") }
}

/// Runs `script` in the background, detached: it outlives this test binary (that is its job:
/// stopping a service once the binary has exited), so the shell that starts it exits at once
/// and is waited for, and the script itself is adopted by init.
fn watchdog(script: &str, service: &str) {
    let status = Command::new("sh")
        .arg("-c")
        .arg(format!("({script}) </dev/null >/dev/null 2>&1 &"))
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .unwrap_or_else(|e| panic!("cannot start the {service} watchdog: {e}"));
    assert!(status.success(), "cannot start the {service} watchdog: {status}");
}

impl Slurm {
    /// `squeue`'s job ids (one per array task).
    pub fn queue(&self) -> Vec<String> {
        let out = Command::new("squeue")
            .env("SLURM_CONF", &self.conf)
            .args(["-h", "-r", "-o", "%i"])
            .output()
            .expect("squeue");
        String::from_utf8_lossy(&out.stdout).lines().map(str::to_string).collect()
    }

    /// Runs a Slurm command (`scancel`, `scontrol`) against this cluster.
    pub fn command(&self, program: &str, args: &[&str]) -> String {
        let out = Command::new(program)
            .env("SLURM_CONF", &self.conf)
            .args(args)
            .output()
            .unwrap_or_else(|e| panic!("{program}: {e}"));
        assert!(
            out.status.success(),
            "{program} {args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).into_owned()
    }
}

/// A real S3-compatible server on 127.0.0.1: the `moto` server from PyPI (`moto_server`, or
/// the program `$PIPELINE_MOTO_SERVER` names), in memory, with one bucket per test. `.ci/run`
/// installs it when it is missing.
pub struct S3 {
    pub port: u16,
    child: std::sync::Mutex<Option<std::process::Child>>,
    /// The server's log, one line per request (read by `examples/bench_scale_peers.py` too).
    pub log: PathBuf,
}

static S3_SHARED: OnceLock<S3> = OnceLock::new();

/// The S3 server of this test binary, started on first use (tests use buckets of their own).
pub fn s3() -> &'static S3 {
    S3_SHARED.get_or_init(|| S3::start(free_ports(Service::S3)))
}

fn moto_program() -> String {
    std::env::var("PIPELINE_MOTO_SERVER").unwrap_or_else(|_| "moto_server".to_string())
}

/// What moto takes for a signed request (it does not check signatures).
const DUMMY_AUTH: &str = "AWS4-HMAC-SHA256 Credential=test/20260101/us-east-1/s3/aws4_request, \
                          SignedHeaders=host, Signature=0";

/// One HTTP/1.1 request to `127.0.0.1:port`: status and body. Moto does not check signatures,
/// but it answers an object request without an `Authorization` header as an anonymous one (403
/// on a private object), so the request carries a header of the right shape with a dummy
/// signature; the body goes as raw bytes (a form content type would have moto parse it).
pub fn http(port: u16, method: &str, path: &str, body: &[u8]) -> std::io::Result<(u16, Vec<u8>)> {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect(("127.0.0.1", port))?;
    s.set_read_timeout(Some(std::time::Duration::from_secs(30)))?;
    let head = format!(
        "{method} {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nAuthorization: {DUMMY_AUTH}\r\n\
         Content-Type: application/octet-stream\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
        body.len()
    );
    s.write_all(head.as_bytes())?;
    s.write_all(body)?;
    let mut all = Vec::new();
    s.read_to_end(&mut all)?;
    let end = all.windows(4).position(|w| w == b"\r\n\r\n").map_or(all.len(), |p| p + 4);
    let status = String::from_utf8_lossy(&all[..end])
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    Ok((status, all[end..].to_vec()))
}

impl S3 {
    /// Starts a server of its own on `port` (stopped when dropped, or by the watchdog when the
    /// test binary exits).
    pub fn start(port: u16) -> S3 {
        let log =
            std::env::temp_dir().join(format!("pipeline-moto-{}-{port}.log", std::process::id()));
        let s3 = S3 { port, child: std::sync::Mutex::new(None), log };
        s3.launch();
        s3
    }

    fn launch(&self) {
        let program = moto_program();
        let log = std::fs::File::create(&self.log).expect("moto log file");
        let child = Command::new(&program)
            .args(["-H", "127.0.0.1", "-p", &self.port.to_string()])
            .stdin(Stdio::null())
            .stdout(log.try_clone().expect("moto log file"))
            .stderr(log)
            .spawn()
            .unwrap_or_else(|e| {
                panic!(
                    "cannot start the S3 server `{program}` ({e}): install it with \
                     `pip install 'moto[server]'` (or name it in $PIPELINE_MOTO_SERVER); .ci/run does"
                )
            });
        let pid = child.id();
        let me = std::process::id();
        watchdog(
            &format!("while kill -0 {me} 2>/dev/null; do sleep 1; done; kill {pid} 2>/dev/null"),
            "S3",
        );
        *self.child.lock().unwrap() = Some(child);
        let start = std::time::Instant::now();
        while http(self.port, "GET", "/", b"").is_err() {
            if let Some(status) =
                self.child.lock().unwrap().as_mut().and_then(|c| c.try_wait().ok().flatten())
            {
                panic!(
                    "the S3 server `{program}` exited ({status}): {}",
                    std::fs::read_to_string(&self.log).unwrap_or_default()
                );
            }
            assert!(
                start.elapsed() < std::time::Duration::from_secs(60),
                "the S3 server `{program}` did not answer on 127.0.0.1:{} within 60 s: {}",
                self.port,
                std::fs::read_to_string(&self.log).unwrap_or_default()
            );
            std::thread::sleep(std::time::Duration::from_millis(100));
        }
    }

    /// Kills the server with SIGKILL (its in-memory buckets are gone with it).
    pub fn kill(&self) {
        if let Some(mut c) = self.child.lock().unwrap().take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }

    /// Starts it again on the same port (empty: buckets must be made again).
    pub fn restart(&self) {
        self.kill();
        self.launch();
    }

    /// What the server logged (one line per request).
    pub fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// A new bucket; the URL of a remote cache in it.
    pub fn bucket(&self, name: &str) -> String {
        let (status, body) =
            http(self.port, "PUT", &format!("/{name}"), b"").expect("create bucket");
        assert_eq!(status, 200, "PUT /{name}: {}", String::from_utf8_lossy(&body));
        format!("s3://{name}/cache")
    }

    /// The environment a `pipeline` process needs to reach this server.
    pub fn env(&self, c: &mut Command) {
        c.env("AWS_ENDPOINT", format!("http://127.0.0.1:{}", self.port))
            .env("AWS_ALLOW_HTTP", "true")
            .env("AWS_ACCESS_KEY_ID", "test")
            .env("AWS_SECRET_ACCESS_KEY", "test")
            .env("AWS_REGION", "us-east-1")
            .env_remove("AWS_PROFILE")
            .env_remove("PIPELINE_REMOTE");
    }

    /// The keys under `prefix` in `bucket`.
    pub fn keys(&self, bucket: &str, prefix: &str) -> Vec<String> {
        let (status, body) =
            http(self.port, "GET", &format!("/{bucket}?list-type=2&prefix={prefix}"), b"")
                .expect("list");
        let text = String::from_utf8_lossy(&body).into_owned();
        assert_eq!(status, 200, "list {bucket}: {text}");
        text.split("<Key>")
            .skip(1)
            .filter_map(|k| k.split("</Key>").next())
            .map(str::to_string)
            .collect()
    }

    /// The bytes of one object.
    pub fn get(&self, bucket: &str, key: &str) -> Vec<u8> {
        let (status, body) = http(self.port, "GET", &format!("/{bucket}/{key}"), b"").expect("get");
        assert_eq!(status, 200, "GET {bucket}/{key}");
        body
    }

    /// Replaces one object.
    pub fn put(&self, bucket: &str, key: &str, bytes: &[u8]) {
        let (status, body) =
            http(self.port, "PUT", &format!("/{bucket}/{key}"), bytes).expect("put");
        assert_eq!(status, 200, "PUT {bucket}/{key}: {}", String::from_utf8_lossy(&body));
    }
}

impl Drop for S3 {
    fn drop(&mut self) {
        self.kill();
    }
}
