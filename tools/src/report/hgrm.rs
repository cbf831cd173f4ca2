//! `deadline/<task>-<metric>.hgrm`: HdrHistogram percentile-distribution text.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use super::ReportError;

/// The task name of the host's own wake-up baseline file.
pub(crate) const HOST_BASELINE: &str = "host_baseline";

/// One percentile curve: `(1/(1−p), latency [µs])`, p < 1, in file order.
pub(crate) type Curve = Vec<(f64, f64)>;

/// Every `.hgrm` file of a run: task → metric → curve.
#[derive(Debug, Default)]
pub(crate) struct Distributions {
    pub tasks: BTreeMap<String, BTreeMap<String, Curve>>,
}

impl Distributions {
    /// Reads every `<task>-<metric>.hgrm` in `folder`; empty if the folder is absent.
    pub(crate) fn read(folder: &Path) -> Result<Self, ReportError> {
        let entries = match std::fs::read_dir(folder) {
            Ok(entries) => entries,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Self::default()),
            Err(e) => return Err(ReportError::io(folder, e)),
        };
        let mut paths: Vec<PathBuf> = Vec::new();
        for entry in entries {
            let path = entry.map_err(|e| ReportError::io(folder, e))?.path();
            if path.extension().is_some_and(|x| x == "hgrm") {
                paths.push(path);
            }
        }
        paths.sort();
        let mut out = Self::default();
        for path in paths {
            let Some(stem) = path.file_stem().and_then(|s| s.to_str()) else {
                continue;
            };
            let Some((task, metric)) = stem.rsplit_once('-') else {
                continue;
            };
            let text = std::fs::read_to_string(&path).map_err(|e| ReportError::io(&path, e))?;
            let curve = parse(&path, &text)?;
            out.tasks
                .entry(task.to_string())
                .or_default()
                .insert(metric.to_string(), curve);
        }
        Ok(out)
    }

    /// The host baseline's wake-up curve, if recorded.
    pub(crate) fn baseline(&self) -> Option<&Curve> {
        self.tasks.get(HOST_BASELINE)?.get("wakeup")
    }

    /// The tasks other than the host baseline.
    pub(crate) fn run_tasks(&self) -> impl Iterator<Item = (&String, &BTreeMap<String, Curve>)> {
        self.tasks.iter().filter(|(task, _)| *task != HOST_BASELINE)
    }

    pub(crate) fn is_empty(&self) -> bool {
        self.tasks.values().all(BTreeMap::is_empty)
    }
}

/// Parses the rows `value percentile total_count 1/(1-percentile)`; skips the
/// column header, blank lines and `#` trailer lines, and the p = 1 row (its
/// 1/(1−p) is infinite).
pub(crate) fn parse(path: &Path, text: &str) -> Result<Curve, ReportError> {
    let mut curve = Vec::new();
    for (k, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') || line.starts_with("Value") {
            continue;
        }
        let error = |reason: String| ReportError::Hgrm {
            path: path.to_path_buf(),
            line: k + 1,
            reason,
        };
        let mut fields = line.split_whitespace();
        let mut number = |what: &str| -> Result<f64, ReportError> {
            let field = fields
                .next()
                .ok_or_else(|| error(format!("no {what} field")))?;
            field
                .parse::<f64>()
                .map_err(|_| error(format!("{what} `{field}` is not a number")))
        };
        let value = number("value")?;
        let p = number("percentile")?;
        if !(0.0..=1.0).contains(&p) {
            return Err(error(format!("percentile {p} is outside [0, 1]")));
        }
        if p < 1.0 && value.is_finite() {
            curve.push((1.0 / (1.0 - p), value));
        }
    }
    Ok(curve)
}

#[cfg(test)]
mod tests {
    use super::*;

    const SAMPLE: &str = "       Value     Percentile TotalCount 1/(1-Percentile)

      12.000 0.000000000000          1           1.00
      15.000 0.500000000000        500           2.00
      40.000 0.990000000000        990         100.00
      90.000 1.000000000000       1000
#[Mean    =       15.000, StdDeviation   =        3.000]
#[Max     =       90.000, Total count    =         1000]
";

    #[test]
    fn rows_become_inverse_tail_points_and_p1_is_dropped() {
        let c = parse(Path::new("a.hgrm"), SAMPLE).expect("valid");
        assert_eq!(&c[..2], &[(1.0, 12.0), (2.0, 15.0)]);
        assert_eq!(c.len(), 3);
        assert!((c[2].0 - 100.0).abs() < 1e-6 && c[2].1 == 40.0);
    }

    #[test]
    fn garbage_row_names_its_line() {
        let e = parse(Path::new("a.hgrm"), "Value Percentile\n1.0 x 3 4\n").expect_err("bad");
        assert!(e.to_string().contains("a.hgrm:2: percentile `x`"), "{e}");
    }
}
