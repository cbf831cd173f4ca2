//! The one error of [`write_report`](super::write_report).

use std::path::PathBuf;

/// Why a report could not be written. Every variant names the file it is about;
/// row-level problems also name the 1-based line (the header is line 1).
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// A file the report cannot do without is absent (only `trajectory.csv`).
    #[error("{}: not found (every run directory has one)", path.display())]
    Missing {
        /// The absent file.
        path: PathBuf,
    },
    /// Reading, listing or creating a file failed.
    #[error("{}: {error}", path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// What the operating system said.
        error: std::io::Error,
    },
    /// The header row is absent, repeats a name or lacks a needed column.
    #[error("{}: bad header: {reason}", path.display())]
    BadHeader {
        /// The CSV file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// A header but not one data row.
    #[error("{}: no data rows after the header", path.display())]
    NoRows {
        /// The CSV file.
        path: PathBuf,
    },
    /// A row with more or fewer fields than the header.
    #[error("{}:{line}: expected {expected} fields, found {found}", path.display())]
    RowLength {
        /// The CSV file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// Fields in the header.
        expected: usize,
        /// Fields in this row.
        found: usize,
    },
    /// A cell that should hold a number does not.
    #[error(
        "{}:{line}: column {column_index} ({column}): `{value}` is not a number",
        path.display()
    )]
    NotNumeric {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// The column's header name.
        column: String,
        /// 1-based column number.
        column_index: usize,
        /// The offending text.
        value: String,
    },
    /// `summary.json` is not valid JSON or has a field of the wrong type.
    #[error("{}: {error}", path.display())]
    Json {
        /// The JSON file.
        path: PathBuf,
        /// serde_json's message, with line and column.
        error: serde_json::Error,
    },
    /// A malformed line of an HdrHistogram percentile file.
    #[error("{}:{line}: {reason}", path.display())]
    Hgrm {
        /// The `.hgrm` file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// The embedded font could not be registered with plotters.
    #[error("cannot register the embedded DejaVu font with plotters")]
    Font,
    /// plotters failed while drawing or encoding a picture.
    #[error("{}: drawing failed: {reason}", path.display())]
    Plot {
        /// The picture being written.
        path: PathBuf,
        /// plotters' message.
        reason: String,
    },
}

impl ReportError {
    pub(crate) fn io(path: impl Into<PathBuf>, error: std::io::Error) -> Self {
        let path = path.into();
        if error.kind() == std::io::ErrorKind::NotFound {
            Self::Missing { path }
        } else {
            Self::Io { path, error }
        }
    }
}
