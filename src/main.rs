//! The `pipeline` binary: the command line, terminal and JSON reporting, exit codes. The only
//! code that prints or exits; everything else is in the `engine`, `cache` and `stages` crates.
//!
//! Exit codes: 0 success, 1 a stage failed, 2 invalid pipeline or usage, 101 internal error.

mod cli;
mod commands;
mod kinds;
mod output;

use std::process::ExitCode;

use clap::Parser;

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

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
