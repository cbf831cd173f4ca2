//! `staleness.csv` (HIL runs): how old, in ticks, the neighbour data each edge
//! used was.

use std::collections::BTreeMap;
use std::path::Path;

use super::ReportError;
use super::csv::Reader;

/// edge (like `"2->1"`) → `(age [ticks], count)`, ages ascending.
#[derive(Debug, Default)]
pub(crate) struct Staleness {
    pub edges: BTreeMap<String, Vec<(u64, u64)>>,
}

impl Staleness {
    /// Reads `path`; `Ok(None)` if there is no such file.
    pub(crate) fn read(path: &Path) -> Result<Option<Self>, ReportError> {
        let text = match std::fs::read_to_string(path) {
            Ok(text) => text,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(ReportError::io(path, e)),
        };
        let mut reader = Reader::new(path, &text)?;
        let edge = reader.column("edge")?;
        let age = reader.column("age_ticks")?;
        let count = reader.column("count")?;
        let mut out = Self::default();
        let mut fields = Vec::new();
        while let Some(line) = reader.next_row(&mut fields)? {
            let whole = |k: usize| -> Result<u64, ReportError> {
                let x = reader.number(line, k, fields[k])?;
                if x >= 0.0 && x.fract() == 0.0 && x.is_finite() {
                    // Exact: counts and ages of any real run are far below 2^53.
                    Ok(x as u64)
                } else {
                    Err(ReportError::NotNumeric {
                        path: path.to_path_buf(),
                        line,
                        column: reader.header[k].to_string(),
                        column_index: k + 1,
                        value: fields[k].to_string(),
                    })
                }
            };
            let (a, c) = (whole(age)?, whole(count)?);
            out.edges
                .entry(fields[edge].to_string())
                .or_default()
                .push((a, c));
        }
        for ages in out.edges.values_mut() {
            ages.sort_unstable();
        }
        Ok(Some(out))
    }
}

/// `staleness.png`: per edge, how many samples had each age, as grouped bars
/// on a log count axis.
pub(crate) fn draw(path: &Path, staleness: &Staleness) -> Result<(), ReportError> {
    use plotters::prelude::*;

    use super::chart::{FONT, legend, log_tick, palette, render, tick};

    let max_age = staleness
        .edges
        .values()
        .flat_map(|ages| ages.iter().map(|&(a, _)| a))
        .max()
        .unwrap_or(0);
    let max_count = staleness
        .edges
        .values()
        .flat_map(|ages| ages.iter().map(|&(_, c)| c))
        .max()
        .unwrap_or(1)
        .max(1);
    let edges = staleness.edges.len().max(1);
    render(path, "Staleness of neighbour data per edge", |area| {
        let x_range = -0.5..max_age as f64 + 0.5;
        let y_range = (0.5..max_count as f64 * 2.0).log_scale();
        let mut chart = ChartBuilder::on(area)
            .caption("samples by age at use", (FONT, 20))
            .margin(8)
            .margin_right(20)
            .x_label_area_size(48)
            .y_label_area_size(72)
            .build_cartesian_2d(x_range, y_range)?;
        let x_fmt = |v: &f64| tick(*v);
        let y_fmt = |v: &f64| log_tick(*v);
        chart
            .configure_mesh()
            .x_desc("age [ticks]")
            .y_desc("samples")
            .x_label_formatter(&x_fmt)
            .y_label_formatter(&y_fmt)
            .x_labels((max_age as usize + 1).min(20))
            .label_style((FONT, 14))
            .axis_desc_style((FONT, 16))
            .light_line_style(RGBColor(235, 235, 235))
            .bold_line_style(RGBColor(200, 200, 200))
            .draw()?;
        let width = 0.8 / edges as f64;
        for (k, (edge, ages)) in staleness.edges.iter().enumerate() {
            let color = palette(k);
            let left = -0.4 + k as f64 * width;
            let bars = ages.iter().filter(|&&(_, c)| c > 0).map(|&(a, c)| {
                let x0 = a as f64 + left;
                Rectangle::new(
                    [(x0, 0.5), (x0 + width, c as f64)],
                    color.mix(0.85).filled(),
                )
            });
            chart
                .draw_series(bars)?
                .label(format!("edge {edge}"))
                .legend(move |(x, y)| {
                    Rectangle::new([(x, y - 6), (x + 16, y + 6)], color.filled())
                });
        }
        legend(&mut chart, SeriesLabelPosition::UpperRight)
    })
}
