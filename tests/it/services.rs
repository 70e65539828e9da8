//! Real services for the tests that need them, started once per test binary and stopped by
//! pid when it exits: a one-node Slurm (`tests/services/slurm.sh`: munged, slurmctld, slurmd,
//! listening on 127.0.0.1). A test that needs a service it cannot start fails with the reason;
//! nothing is skipped. `.ci/run` installs the packages (Debian's slurm-wlm and munge).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;

/// A running Slurm: point `SLURM_CONF` at `conf` to use it.
pub struct Slurm {
    pub conf: PathBuf,
}

static SLURM: OnceLock<Slurm> = OnceLock::new();

/// The Slurm of this test binary, started on first use.
pub fn slurm() -> &'static Slurm {
    SLURM.get_or_init(start_slurm)
}

fn start_slurm() -> Slurm {
    let me = std::process::id();
    let dir = std::env::temp_dir().join(format!("pipeline-slurm-{me}"));
    let _ = std::fs::remove_dir_all(&dir);
    // Ports of our own (slurmctld, slurmd), so that two test binaries never share one.
    let port = 20_000 + (me % 20_000) * 2;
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
    Command::new("sh")
        .arg("-c")
        .arg(watch)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("cannot start the Slurm watchdog");
    Slurm { conf: dir.join("slurm.conf") }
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
