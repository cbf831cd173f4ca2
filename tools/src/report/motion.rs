//! The figures drawn from `trajectory.csv`: tracking (paper Fig. 1), mass
//! estimates (Fig. 2), errors on a log axis and torques.

use std::path::Path;

use plotters::prelude::{BLACK, RGBColor, SeriesLabelPosition};

use super::ReportError;
use super::chart::{DrawResult, Panel, Series, grid, palette, render};
use super::decimate::{MAX_POINTS, envelope};
use super::summary::Summary;
use super::trajectory::{Quantity, Trajectory};

/// The smallest value drawn on a log axis.
const LOG_FLOOR: f64 = 1e-12;

/// The settling bands of the summary table [rad].
const BANDS: [(f64, &str, RGBColor); 2] = [
    (1e-2, "1e-2 band", RGBColor(90, 90, 90)),
    (1e-3, "1e-3 band", RGBColor(170, 170, 170)),
];

fn series(traj: &Trajectory, q: Quantity, i: usize, j: usize) -> Vec<(f64, f64)> {
    traj.get(q, i, j)
        .map(|y| envelope(&traj.t, y, MAX_POINTS))
        .unwrap_or_default()
}

fn time_span(traj: &Trajectory) -> (f64, f64) {
    let first = traj.t.first().copied().unwrap_or(0.0);
    let last = traj.t.last().copied().unwrap_or(first);
    (first, last)
}

/// Unicode subscript digits of `n`.
pub(crate) fn sub(n: usize) -> String {
    n.to_string()
        .chars()
        .map(|c| match c {
            '0'..='9' => char::from_u32(0x2080 + (c as u32 - '0' as u32)).unwrap_or(c),
            _ => c,
        })
        .collect()
}

/// `tracking.png`: per joint, every agent's q_{i,j}(t) over the leader's q_{0,j}.
pub(crate) fn tracking(path: &Path, traj: &Trajectory) -> Result<(), ReportError> {
    render(
        path,
        "Tracking: followers' joint angles and the leader's",
        |area| {
            for (k, cell) in grid(area, traj.joints).iter().enumerate() {
                let j = k + 1;
                let mut panel =
                    Panel::new(format!("joint {j}"), "t [s]", format!("q{} [rad]", sub(j)));
                panel
                    .series
                    .push(Series::line("leader", series(traj, Quantity::Q, 0, j), BLACK).width(4));
                for i in 1..=traj.agents {
                    let points = series(traj, Quantity::Q, i, j);
                    panel
                        .series
                        .push(Series::line(format!("agent {i}"), points, palette(i - 1)));
                }
                panel.draw(cell)?;
            }
            Ok(())
        },
    )
}

/// `estimates.png`: per link, every agent's θ̂_{i,j}(t) and the true mass.
pub(crate) fn estimates(
    path: &Path,
    traj: &Trajectory,
    summary: Option<&Summary>,
) -> Result<(), ReportError> {
    let span = time_span(traj);
    render(
        path,
        "Link-mass estimates against the true masses",
        |area| {
            for (k, cell) in grid(area, traj.joints).iter().enumerate() {
                let j = k + 1;
                let mut panel = Panel::new(
                    format!("link {j}"),
                    "t [s]",
                    format!("estimated m{} [kg]", sub(j)),
                );
                panel.legend = SeriesLabelPosition::LowerRight;
                for i in 1..=traj.agents {
                    let points = series(traj, Quantity::Theta, i, j);
                    panel
                        .series
                        .push(Series::line(format!("agent {i}"), points, palette(i - 1)));
                }
                let truths: Vec<(usize, f64)> = (1..=traj.agents)
                    .filter_map(|i| Some((i, summary?.true_mass(i, j)?)))
                    .collect();
                let shared = truths.windows(2).all(|w| (w[0].1 - w[1].1).abs() <= 1e-12);
                match truths.as_slice() {
                    [] => {}
                    [(_, m), ..] if shared && traj.agents > 1 => {
                        panel.series.push(
                            Series::level(format!("true {m:.3} kg"), *m, span, BLACK).width(2),
                        );
                    }
                    _ => {
                        for &(i, m) in &truths {
                            let label = format!("true, agent {i}");
                            panel
                                .series
                                .push(Series::level(label, m, span, palette(i - 1)).width(2));
                        }
                    }
                }
                panel.draw(cell)?;
            }
            Ok(())
        },
    )
}

fn band_lines(panel: &mut Panel, span: (f64, f64)) {
    for (level, label, color) in BANDS {
        panel.series.push(Series::level(label, level, span, color));
    }
}

/// `errors.png`: ‖q_i − q_0‖ and ‖e_A,i‖ per agent on log axes, with the
/// settling bands.
pub(crate) fn errors(path: &Path, traj: &Trajectory) -> Result<(), ReportError> {
    let span = time_span(traj);
    let norm = |q: Quantity, i: usize, minus_leader: bool| -> Vec<(f64, f64)> {
        let columns: Option<Vec<(&[f64], &[f64])>> = (1..=traj.joints)
            .map(|j| {
                let own = traj.get(q, i, j)?;
                let other = if minus_leader {
                    traj.get(Quantity::Q, 0, j)?
                } else {
                    &[]
                };
                Some((own, other))
            })
            .collect();
        let Some(columns) = columns else {
            return Vec::new();
        };
        let values = traj.norm_over_joints(|row, j| {
            let (own, other) = columns[j - 1];
            own[row] - other.get(row).copied().unwrap_or(0.0)
        });
        let clamped: Vec<f64> = values.iter().map(|v| v.max(LOG_FLOOR)).collect();
        envelope(&traj.t, &clamped, MAX_POINTS)
    };
    let has_ea = traj.has_all(Quantity::EA);
    render(path, "Tracking and consensus errors", |area| {
        let cells = area.split_evenly((if has_ea { 2 } else { 1 }, 1));
        let mut tracking = Panel::new("tracking error ‖q_i − q_0‖", "t [s]", "‖q_i − q_0‖ [rad]");
        let mut consensus =
            Panel::new("position consensus error ‖e_A,i‖", "t [s]", "‖e_A,i‖ [rad]");
        for panel in [&mut tracking, &mut consensus] {
            panel.y_log = true;
        }
        for i in 1..=traj.agents {
            let color = palette(i - 1);
            let label = format!("agent {i}");
            // 1 px: plotters joins wider polylines with mitres, which spike
            // where a noisy error reverses.
            let tracking_error = norm(Quantity::Q, i, true);
            tracking
                .series
                .push(Series::line(&label, tracking_error, color).width(1));
            let consensus_error = norm(Quantity::EA, i, false);
            consensus
                .series
                .push(Series::line(&label, consensus_error, color).width(1));
        }
        band_lines(&mut tracking, span);
        band_lines(&mut consensus, span);
        tracking.draw(&cells[0])?;
        if let Some(cell) = cells.get(1) {
            consensus.draw(cell)?;
        }
        Ok(())
    })
}

/// `torques.png`: one row per agent, applied τ_i on the left and control
/// τ_c,i on the right, one line per joint.
pub(crate) fn torques(path: &Path, traj: &Trajectory) -> Result<(), ReportError> {
    let groups: Vec<(Quantity, &str, &str)> = [
        (Quantity::Tau, "applied torque τ", "τ [N·m]"),
        (Quantity::TauC, "control torque τ_c", "τ_c [N·m]"),
    ]
    .into_iter()
    .filter(|(q, _, _)| traj.has_all(*q))
    .collect();
    render(path, "Joint torques per agent", |area| -> DrawResult {
        let cells = area.split_evenly((traj.agents.max(1), groups.len().max(1)));
        let mut cells = cells.iter();
        for i in 1..=traj.agents {
            for &(q, what, unit) in &groups {
                let mut panel = Panel::new(format!("agent {i}: {what}"), "t [s]", unit);
                for j in 1..=traj.joints {
                    let points = series(traj, q, i, j);
                    let line = Series::line(format!("joint {j}"), points, palette(j - 1)).width(1);
                    panel.series.push(line);
                }
                if let Some(cell) = cells.next() {
                    panel.draw(cell)?;
                }
            }
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn subscripts() {
        assert_eq!(sub(12), "₁₂");
    }
}
