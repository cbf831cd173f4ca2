//! `--processes` mode: one OS process per executor.

use std::sync::atomic::AtomicBool;

use super::{RunConfig, RunError};
use crate::summary::Summary;

/// Runs every executor as an `armada task` child process (not yet built).
pub fn run_processes(_cfg: &RunConfig, _stop: &AtomicBool) -> Result<Summary, RunError> {
    Err(RunError::Process("--processes is not implemented yet".into()))
}
