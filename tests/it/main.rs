//! Integration tests: the real `pipeline` binary (built with `--features test-stages`) run in
//! temporary project folders, checked through its exit codes, stderr and `--json` events.

mod bad;
mod cli;
mod crash;
mod freshness;
mod matrix;
mod parallel;
mod parquet;
mod pipelines;
mod remote;
mod report;
mod resume;
mod services;
mod slurm;
mod support;
