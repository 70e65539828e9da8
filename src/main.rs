//! The `pipeline` binary: the command line, terminal and JSON reporting, exit codes. The only
//! code that prints or exits; everything else is in the `engine`, `cache` and `stages` crates.
//!
//! Exit codes: 0 success, 1 a stage failed, 2 invalid pipeline or usage, 101 internal error.

mod cli;
mod commands;
mod kinds;
mod output;
mod report;
mod slurm;
mod worker;

use std::process::ExitCode;

use clap::Parser;

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// `mi_option_purge_delay` in mimalloc's `mimalloc.h` (the v3 that `libmimalloc-sys` builds):
/// how long freed memory stays committed before it is returned to the system (1000 ms by
/// default in v3's `options.c`, −1 never). `libmimalloc-sys` has no constant for it.
const MI_OPTION_PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

/// Keeps freed memory committed for the life of the process (unless `MIMALLOC_PURGE_DELAY` says
/// otherwise): candle allocates a fresh buffer per op, and with mimalloc's default purging every
/// large one comes back as page faults, 20% of a GAN training iteration at the paper's widths.
fn retain_freed_memory() {
    if std::env::var_os("MIMALLOC_PURGE_DELAY").is_none() {
        // SAFETY: a plain setter of a process-wide allocator option, valid at any time.
        unsafe { libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, -1) };
    }
}

/// An invalid pipeline or bad usage: printed as is, exit code 2.
#[derive(Debug)]
pub struct Usage(pub String);

impl std::fmt::Display for Usage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for Usage {}

impl From<engine::Diagnostics> for Usage {
    fn from(d: engine::Diagnostics) -> Self {
        Usage(d.to_string())
    }
}

impl From<engine::Diagnostic> for Usage {
    fn from(d: engine::Diagnostic) -> Self {
        Usage(d.to_string())
    }
}

/// The exit codes of DESIGN.md.
pub mod exit {
    pub const OK: u8 = 0;
    pub const STAGE_FAILED: u8 = 1;
    pub const USAGE: u8 = 2;
    pub const INTERNAL: u8 = 101;
}

fn main() -> ExitCode {
    retain_freed_memory();
    let cli = match cli::Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            let _ = e.print();
            return ExitCode::from(if e.use_stderr() { exit::USAGE } else { exit::OK });
        }
    };
    match commands::dispatch(cli.command) {
        Ok(code) => ExitCode::from(code),
        Err(e) => {
            if let Some(usage) = e.downcast_ref::<Usage>() {
                eprintln!("error: {usage}");
                return ExitCode::from(exit::USAGE);
            }
            eprintln!("error: {e}");
            for cause in e.chain().skip(1) {
                eprintln!("  caused by: {cause}");
            }
            ExitCode::from(exit::INTERNAL)
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_purge_delay_option_is_the_one_we_set() {
        // SAFETY: plain getters and setters of allocator options.
        let (before, after) = unsafe {
            let before = libmimalloc_sys::mi_option_get(super::MI_OPTION_PURGE_DELAY);
            super::retain_freed_memory();
            (before, libmimalloc_sys::mi_option_get(super::MI_OPTION_PURGE_DELAY))
        };
        if std::env::var_os("MIMALLOC_PURGE_DELAY").is_none() {
            // 1000 ms is the default of exactly this option in mimalloc v3's options table.
            assert_eq!(before, 1000, "option {} is not purge_delay", super::MI_OPTION_PURGE_DELAY);
            assert_eq!(after, -1);
        }
    }
}
