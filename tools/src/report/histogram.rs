//! A histogram of settle times (`armada sweep`'s `settle.png`): one bar
//! per set side by side in each bin, and a dashed line at the claimed time.

use std::path::Path;

use plotters::prelude::*;

use super::ReportError;
use super::chart::{Area, DrawResult, FONT, legend, palette, render, tick};

/// Draws `sets` (label, settle times in s) into `path`, binned alike, with
/// a dashed line at `claim` s.
pub fn settle_histogram(
    path: &Path,
    title: &str,
    sets: &[(String, Vec<f64>)],
    claim: f64,
) -> Result<(), ReportError> {
    render(path, title, |area| draw(area, sets, claim))
}

fn draw(area: &Area<'_>, sets: &[(String, Vec<f64>)], claim: f64) -> DrawResult {
    let finite = || {
        sets.iter()
            .flat_map(|(_, v)| v.iter().copied())
            .filter(|v| v.is_finite())
    };
    let top = finite().fold(claim, f64::max).max(f64::MIN_POSITIVE);
    let largest = sets.iter().map(|(_, v)| v.len()).max().unwrap_or(0);
    let bins = ((largest as f64).sqrt().ceil() as usize).clamp(10, 50);
    let width = top / bins as f64;
    let counts: Vec<Vec<u32>> = sets
        .iter()
        .map(|(_, v)| {
            let mut c = vec![0u32; bins];
            for x in v.iter().filter(|x| x.is_finite()) {
                c[((x / width) as usize).min(bins - 1)] += 1;
            }
            c
        })
        .collect();
    let peak = counts.iter().flatten().copied().max().unwrap_or(0).max(1);
    let x_max = top + width;
    let y_max = f64::from(peak) * 1.1;
    let mut chart = ChartBuilder::on(area)
        .margin(8)
        .margin_right(20)
        .x_label_area_size(48)
        .y_label_area_size(72)
        .build_cartesian_2d(0.0..x_max, 0.0..y_max)?;
    let x_fmt = |v: &f64| tick(*v);
    let y_fmt = |v: &f64| tick(*v);
    chart
        .configure_mesh()
        .x_desc("settle time [s]")
        .y_desc("cases")
        .x_label_formatter(&x_fmt)
        .y_label_formatter(&y_fmt)
        .x_labels(10)
        .y_labels(8)
        .label_style((FONT, 14))
        .axis_desc_style((FONT, 16))
        .light_line_style(RGBColor(235, 235, 235))
        .bold_line_style(RGBColor(200, 200, 200))
        .draw()?;
    let k = sets.len().max(1) as f64;
    let bar = width * 0.9 / k;
    for (s, ((label, _), c)) in sets.iter().zip(&counts).enumerate() {
        let color = palette(s);
        let x0 = width * 0.05 + bar * s as f64;
        chart
            .draw_series(c.iter().enumerate().filter(|(_, n)| **n > 0).map(|(b, n)| {
                let left = b as f64 * width + x0;
                Rectangle::new([(left, 0.0), (left + bar, f64::from(*n))], color.filled())
            }))?
            .label(label)
            .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 16, y + 6)], color.filled()));
    }
    let line = BLACK.stroke_width(2);
    chart
        .draw_series(DashedLineSeries::new(
            [(claim, 0.0), (claim, y_max)],
            10,
            6,
            line,
        ))?
        .label(format!("claim: {claim} s"))
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], line));
    legend(&mut chart, SeriesLabelPosition::UpperRight)
}
