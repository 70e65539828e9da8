//! The allocator setting of the bench examples that time training, shared by every crate's
//! (`#[path]`): mimalloc with purging disabled, as the `pipeline` binary runs (freed buffers
//! stay committed instead of coming back as page faults).

/// Unless `MIMALLOC_PURGE_DELAY` is set already, runs this executable again with the same
/// arguments and `MIMALLOC_PURGE_DELAY=-1` (mimalloc reads it at start, so it cannot be set from
/// inside), and exits with its status.
pub fn reexec_without_purging() {
    if std::env::var_os("MIMALLOC_PURGE_DELAY").is_some() {
        return;
    }
    let exe = std::env::current_exe().expect("own path");
    let status = std::process::Command::new(exe)
        .args(std::env::args_os().skip(1))
        .env("MIMALLOC_PURGE_DELAY", "-1")
        .status()
        .expect("re-exec with MIMALLOC_PURGE_DELAY");
    std::process::exit(status.code().unwrap_or(1));
}
