//! What every figure shares: the embedded font, the canvas, the palette and
//! one line-plot panel with labelled axes and a legend.

use std::error::Error;
use std::path::Path;
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::coord::ranged1d::{AsRangedCoord, Ranged, ValueFormatter};
use plotters::prelude::*;

use super::ReportError;

/// Every picture is this size [px].
pub(crate) const SIZE: (u32, u32) = (1200, 800);

/// plotters' default family, under which the embedded DejaVu Sans is registered.
pub(crate) const FONT: &str = "sans-serif";

/// A region of the picture being drawn.
pub(crate) type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

/// What drawing into an [`Area`] returns.
pub(crate) type DrawResult = Result<(), Box<dyn Error>>;

/// Registers DejaVu Sans (regular and bold) as `"sans-serif"`, once per process.
fn ensure_fonts() -> Result<(), ReportError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = REGISTERED.get_or_init(|| {
        let regular =
            plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular());
        let bold = plotters::style::register_font(FONT, FontStyle::Bold, dejavu::sans::bold());
        regular.is_ok() && bold.is_ok()
    });
    if *ok { Ok(()) } else { Err(ReportError::Font) }
}

/// Draws one picture at `path`: a white [`SIZE`] canvas with `title` on top
/// and `draw` filling the rest.
pub(crate) fn render(
    path: &Path,
    title: &str,
    draw: impl FnOnce(&Area<'_>) -> DrawResult,
) -> Result<(), ReportError> {
    ensure_fonts()?;
    let result = (|| -> DrawResult {
        let root = BitMapBackend::new(path, SIZE).into_drawing_area();
        root.fill(&WHITE)?;
        let body = root.titled(title, (FONT, 26, FontStyle::Bold))?;
        draw(&body)?;
        root.present()?;
        Ok(())
    })();
    result.map_err(|e| ReportError::Plot {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })
}

/// Splits `area` into `count` panels: one column up to three, then two columns.
pub(crate) fn grid<'a>(area: &Area<'a>, count: usize) -> Vec<Area<'a>> {
    let count = count.max(1);
    let (rows, cols) = if count <= 3 {
        (count, 1)
    } else {
        (count.div_ceil(2), 2)
    };
    area.split_evenly((rows, cols))
}

/// The `k`-th of ten distinguishable colours (Tableau 10), cycling.
pub(crate) fn palette(k: usize) -> RGBColor {
    const COLOURS: [RGBColor; 10] = [
        RGBColor(31, 119, 180),
        RGBColor(255, 127, 14),
        RGBColor(44, 160, 44),
        RGBColor(214, 39, 40),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(127, 127, 127),
        RGBColor(188, 189, 34),
        RGBColor(23, 190, 207),
    ];
    COLOURS[k % COLOURS.len()]
}

/// One line of a panel.
#[derive(Debug, Clone)]
pub(crate) struct Series {
    /// Legend text; `None` keeps it out of the legend.
    pub label: Option<String>,
    pub points: Vec<(f64, f64)>,
    pub color: RGBColor,
    /// Stroke width [px].
    pub width: u32,
    pub dashed: bool,
}

impl Series {
    pub(crate) fn line(label: impl Into<String>, points: Vec<(f64, f64)>, color: RGBColor) -> Self {
        Self {
            label: Some(label.into()),
            points,
            color,
            width: 2,
            dashed: false,
        }
    }

    pub(crate) fn width(mut self, width: u32) -> Self {
        self.width = width;
        self
    }

    pub(crate) fn dashed(mut self) -> Self {
        self.dashed = true;
        self
    }

    /// A dashed horizontal line at `y` across `[x0, x1]`.
    pub(crate) fn level(
        label: impl Into<String>,
        y: f64,
        (x0, x1): (f64, f64),
        color: RGBColor,
    ) -> Self {
        Self::line(label, vec![(x0, y), (x1, y)], color).dashed()
    }
}

/// One line-plot panel.
#[derive(Debug, Clone)]
pub(crate) struct Panel {
    pub caption: String,
    pub x_desc: String,
    pub y_desc: String,
    pub x_log: bool,
    pub y_log: bool,
    /// Turns an x value into its tick label; `None`: [`tick`].
    pub x_ticks: Option<fn(f64) -> String>,
    pub series: Vec<Series>,
    pub legend: SeriesLabelPosition,
}

impl Panel {
    pub(crate) fn new(caption: impl Into<String>, x_desc: &str, y_desc: impl Into<String>) -> Self {
        Self {
            caption: caption.into(),
            x_desc: x_desc.into(),
            y_desc: y_desc.into(),
            x_log: false,
            y_log: false,
            x_ticks: None,
            series: Vec::new(),
            legend: SeriesLabelPosition::UpperRight,
        }
    }

    /// Draws the panel into `area`; an empty panel says so.
    pub(crate) fn draw(&self, area: &Area<'_>) -> DrawResult {
        let xs = self
            .series
            .iter()
            .flat_map(|s| s.points.iter().map(|p| p.0));
        let ys = self
            .series
            .iter()
            .flat_map(|s| s.points.iter().map(|p| p.1));
        let (Some(x), Some(y)) = (bounds(xs, self.x_log, 0.0), bounds(ys, self.y_log, 0.05)) else {
            return self.draw_empty(area);
        };
        let (x, y) = (x.0..x.1, y.0..y.1);
        match (self.x_log, self.y_log) {
            (false, false) => self.draw_in(area, x, y),
            (false, true) => self.draw_in(area, x, y.log_scale()),
            (true, false) => self.draw_in(area, x.log_scale(), y),
            (true, true) => self.draw_in(area, x.log_scale(), y.log_scale()),
        }
    }

    fn draw_empty(&self, area: &Area<'_>) -> DrawResult {
        let area = area.titled(&self.caption, (FONT, 20))?;
        let (w, h) = area.dim_in_pixel();
        let text = "no data";
        let style =
            TextStyle::from((FONT, 18).into_font()).pos(plotters::style::text_anchor::Pos::new(
                plotters::style::text_anchor::HPos::Center,
                plotters::style::text_anchor::VPos::Center,
            ));
        area.draw_text(text, &style, (w as i32 / 2, h as i32 / 2))?;
        Ok(())
    }

    fn draw_in<X, Y>(&self, area: &Area<'_>, x: X, y: Y) -> DrawResult
    where
        X: AsRangedCoord<Value = f64>,
        Y: AsRangedCoord<Value = f64>,
        X::CoordDescType: Ranged<ValueType = f64> + ValueFormatter<f64>,
        Y::CoordDescType: Ranged<ValueType = f64> + ValueFormatter<f64>,
    {
        let mut chart = ChartBuilder::on(area)
            .caption(&self.caption, (FONT, 20))
            .margin(8)
            .margin_right(20)
            .x_label_area_size(48)
            .y_label_area_size(72)
            .build_cartesian_2d(x, y)?;
        let x_fmt = |v: &f64| self.x_ticks.map_or_else(|| tick(*v), |f| f(*v));
        let y_fmt = |v: &f64| if self.y_log { log_tick(*v) } else { tick(*v) };
        chart
            .configure_mesh()
            .x_desc(&self.x_desc)
            .y_desc(&self.y_desc)
            .x_label_formatter(&x_fmt)
            .y_label_formatter(&y_fmt)
            .x_labels(8)
            .y_labels(6)
            .label_style((FONT, 14))
            .axis_desc_style((FONT, 16))
            .light_line_style(RGBColor(235, 235, 235))
            .bold_line_style(RGBColor(200, 200, 200))
            .draw()?;
        let mut labelled = false;
        for s in &self.series {
            let style = s.color.stroke_width(s.width);
            let drawn = if s.dashed {
                chart.draw_series(DashedLineSeries::new(
                    s.points.iter().copied(),
                    10,
                    6,
                    style,
                ))?
            } else {
                chart.draw_series(LineSeries::new(s.points.iter().copied(), style))?
            };
            if let Some(label) = &s.label {
                labelled = true;
                drawn
                    .label(label)
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], style));
            }
        }
        if labelled {
            legend(&mut chart, self.legend.clone())?;
        }
        Ok(())
    }
}

/// Draws the chart's series labels in the report's legend box (light
/// background, grey border, 14 px labels) at `position`.
pub(crate) fn legend<'a, CT: CoordTranslate>(
    chart: &mut ChartContext<'a, BitMapBackend<'a>, CT>,
    position: SeriesLabelPosition,
) -> DrawResult {
    chart
        .configure_series_labels()
        .position(position)
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(160, 160, 160))
        .label_font((FONT, 14))
        .draw()?;
    Ok(())
}

/// Range of the finite values (positive ones on a log axis), widened by
/// `pad` of its span each side (a decade fraction on log axes); a single
/// value gets a unit (or one-decade) window.
pub(crate) fn bounds(values: impl Iterator<Item = f64>, log: bool, pad: f64) -> Option<(f64, f64)> {
    let (lo, hi) = values
        .filter(|v| v.is_finite() && (!log || *v > 0.0))
        .fold(None, |acc: Option<(f64, f64)>, v| {
            Some(acc.map_or((v, v), |(lo, hi)| (lo.min(v), hi.max(v))))
        })?;
    if !(hi - lo).is_finite() {
        return None;
    }
    if log {
        let (lo, hi) = (lo.log10(), hi.log10());
        let (lo, hi) = if hi - lo < 1e-9 {
            (lo - 0.5, hi + 0.5)
        } else {
            let pad = pad.max(0.02) * (hi - lo);
            (lo - pad, hi + pad)
        };
        return Some((10f64.powf(lo), 10f64.powf(hi)));
    }
    if hi - lo <= f64::EPSILON * hi.abs().max(1.0) {
        let half = (hi.abs() * 0.1).max(0.5);
        return Some((lo - half, hi + half));
    }
    let pad = pad * (hi - lo);
    Some((lo - pad, hi + pad))
}

/// A linear-axis tick label: short, no trailing zeros.
pub(crate) fn tick(v: f64) -> String {
    let a = v.abs();
    if a < 1e-12 {
        return "0".into();
    }
    if !(1e-3..1e5).contains(&a) {
        return log_tick(v);
    }
    let text = format!("{v:.4}");
    text.trim_end_matches('0').trim_end_matches('.').to_string()
}

/// A log-axis tick label: `1e-3`, `2e-3`, …; plain for 0.1..=1000.
pub(crate) fn log_tick(v: f64) -> String {
    if (0.1..=1000.0).contains(&v.abs()) {
        let text = format!("{v:.1}");
        return text.trim_end_matches('0').trim_end_matches('.').to_string();
    }
    format!("{v:.0e}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_short() {
        assert_eq!(tick(0.25), "0.25");
        assert_eq!(tick(2.0), "2");
        assert_eq!(tick(-1.5), "-1.5");
        assert_eq!(tick(1e-12 / 2.0), "0");
        assert_eq!(log_tick(1e-3), "1e-3");
        assert_eq!(log_tick(100.0), "100");
        assert_eq!(log_tick(0.5), "0.5");
    }

    #[test]
    fn bounds_widen_flat_series_and_skip_non_positive_on_log() {
        assert_eq!(
            bounds([2.0, 2.0].into_iter(), false, 0.05),
            Some((1.5, 2.5))
        );
        let (lo, hi) = bounds([0.0, -1.0, 1e-3, 1.0].into_iter(), true, 0.0).expect("some");
        assert!(lo < 1e-3 && lo > 1e-4 && hi > 1.0 && hi < 10.0);
        assert_eq!(bounds([f64::NAN].into_iter(), false, 0.0), None);
    }
}
