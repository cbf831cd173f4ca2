//! `jitter.png`: per task, latency percentile distributions in HdrHistogram's
//! plotter layout (x = 1/(1−p) on a log axis, labelled as percentiles; y =
//! latency [µs], log), with the host's wake-up baseline overlaid.

use std::path::Path;

use plotters::prelude::{RGBColor, SeriesLabelPosition};

use super::ReportError;
use super::chart::{Panel, Series, grid, palette, render};
use super::hgrm::{Curve, Distributions};

/// The metrics drawn, in legend order, with their legend names.
const METRICS: [(&str, &str); 3] = [
    ("wakeup", "wake-up"),
    ("execution", "execution"),
    ("completion", "completion"),
];

/// Below this a latency is drawn at this value on the log axis [µs].
const FLOOR_US: f64 = 1e-3;

fn points(curve: &Curve) -> Vec<(f64, f64)> {
    curve.iter().map(|&(x, y)| (x, y.max(FLOOR_US))).collect()
}

/// `1/(1−p)` as the percentile it stands for: 10 → `90%`, 1000 → `99.9%`.
pub(crate) fn percentile_label(inverse_tail: f64) -> String {
    if inverse_tail <= 1.0 {
        return "0%".into();
    }
    let p = 100.0 * (1.0 - 1.0 / inverse_tail);
    let decimals = (inverse_tail.log10() - 2.0).ceil().max(0.0) as usize;
    format!("{p:.decimals$}%")
}

/// Draws `jitter.png` from every distribution in `dists` (not empty).
pub(crate) fn jitter(path: &Path, dists: &Distributions) -> Result<(), ReportError> {
    let baseline = dists.baseline();
    let tasks: Vec<_> = dists.run_tasks().collect();
    render(path, "Latency distributions per task", |area| {
        let count = tasks.len().max(1);
        let cells = grid(area, count);
        let mut panels = Vec::new();
        for (task, metrics) in &tasks {
            let mut panel = Panel::new(format!("task {task}"), "percentile", "latency [µs]");
            for (k, (metric, name)) in METRICS.iter().enumerate() {
                if let Some(curve) = metrics.get(*metric) {
                    panel
                        .series
                        .push(Series::line(*name, points(curve), palette(k)));
                }
            }
            panels.push(panel);
        }
        if panels.is_empty() {
            panels.push(Panel::new("host", "percentile", "latency [µs]"));
        }
        for (panel, cell) in panels.iter_mut().zip(&cells) {
            panel.x_log = true;
            panel.y_log = true;
            panel.x_ticks = Some(percentile_label);
            panel.legend = SeriesLabelPosition::UpperLeft;
            if let Some(curve) = baseline {
                let grey = RGBColor(110, 110, 110);
                panel
                    .series
                    .push(Series::line("host baseline (wake-up)", points(curve), grey).dashed());
            }
            panel.draw(cell)?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inverse_tails_read_as_percentiles() {
        assert_eq!(percentile_label(1.0), "0%");
        assert_eq!(percentile_label(2.0), "50%");
        assert_eq!(percentile_label(10.0), "90%");
        assert_eq!(percentile_label(100.0), "99%");
        assert_eq!(percentile_label(1000.0), "99.9%");
        assert_eq!(percentile_label(1e5), "99.999%");
    }
}
