//! Run directories: `trajectory.csv`, `summary.json`.

use std::fs::{self, File};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};

use crate::summary::Summary;

/// An I/O failure naming the path.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {source}")]
pub struct OutputError {
    pub path: PathBuf,
    #[source]
    pub source: io::Error,
}

impl OutputError {
    pub fn at(path: &Path) -> impl FnOnce(io::Error) -> Self + '_ {
        move |source| Self {
            path: path.to_path_buf(),
            source,
        }
    }
}

/// A test hook of a record writer thread: stop once, for a while, at the
/// first record of a given tick or later (so the queue in front of it
/// fills, or a process is killed with records not yet written).
#[derive(Debug, Clone, Copy, Default)]
pub struct WriterStall(Option<(u64, std::time::Duration)>);

impl WriterStall {
    pub fn new(at: Option<(u64, std::time::Duration)>) -> Self {
        Self(at)
    }

    /// Before the writer handles a record of `tick`.
    pub fn before(&mut self, tick: u64) {
        if let Some((at, pause)) = self.0
            && tick >= at
        {
            std::thread::sleep(pause);
            self.0 = None;
        }
    }
}

/// Creates `dir` (and parents).
pub fn create_dir(dir: &Path) -> Result<(), OutputError> {
    fs::create_dir_all(dir).map_err(OutputError::at(dir))
}

/// Opens `dir/trajectory.csv` for writing.
pub fn trajectory_writer(dir: &Path) -> Result<Box<dyn Write + Send>, OutputError> {
    let path = dir.join("trajectory.csv");
    let f = File::create(&path).map_err(OutputError::at(&path))?;
    Ok(Box::new(BufWriter::with_capacity(1 << 20, f)))
}

/// Writes `dir/scenario.toml`: the scenario a run ran (what a replay reads).
pub fn write_scenario(dir: &Path, text: &str) -> Result<(), OutputError> {
    let path = dir.join("scenario.toml");
    fs::write(&path, text).map_err(OutputError::at(&path))
}

/// Opens `dir/dataflow.bin` for writing (what a replay follows).
pub fn dataflow_writer(dir: &Path) -> Result<Box<dyn Write + Send>, OutputError> {
    let path = dir.join("dataflow.bin");
    let f = File::create(&path).map_err(OutputError::at(&path))?;
    Ok(Box::new(f))
}

/// Writes `dir/summary.json`.
pub fn write_summary(dir: &Path, summary: &Summary) -> Result<(), OutputError> {
    let path = dir.join("summary.json");
    let text = serde_json::to_string_pretty(summary).map_err(|e| OutputError {
        path: path.clone(),
        source: io::Error::other(e),
    })?;
    fs::write(&path, text + "\n").map_err(OutputError::at(&path))
}
