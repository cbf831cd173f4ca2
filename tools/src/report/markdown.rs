//! `report.md`: the summary tables, the missed deadlines and the pictures.

use std::fmt::Write as _;
use std::path::PathBuf;

use super::summary::{HostRun, Percentiles, Summary};
use super::trajectory::Trajectory;

/// Misses listed one by one; the rest are counted.
const MAX_MISSES_LISTED: usize = 50;

/// Metric columns of the deadline table, in this order, then any others.
const METRIC_ORDER: [&str; 4] = ["wakeup", "input_wait", "execution", "completion"];

fn num(v: Option<f64>, decimals: usize) -> String {
    match v {
        Some(v) if v.is_finite() => format!("{v:.decimals$}"),
        _ => "—".into(),
    }
}

fn list(values: &[Option<f64>], decimals: usize) -> String {
    if values.is_empty() {
        return "—".into();
    }
    let parts: Vec<String> = values.iter().map(|v| num(*v, decimals)).collect();
    parts.join(", ")
}

fn cell(text: &str) -> String {
    text.replace('|', "\\|")
}

fn percentiles_row(out: &mut String, task: &str, metric: &str, p: &Percentiles) {
    let _ = writeln!(
        out,
        "| {} | {} | {} | {} | {} | {} |",
        cell(task),
        cell(metric),
        num(p.p50_us, 1),
        num(p.p99_us, 1),
        num(p.p999_us, 1),
        num(p.max_us, 1),
    );
}

fn agents_table(out: &mut String, summary: &Summary) {
    if summary.agents.is_empty() {
        return;
    }
    out.push_str("## Results per agent\n\n");
    out.push_str(
        "| agent | settle 1e-2 [s] | settle 1e-3 [s] | mass settle 2% [s] \
         | final mass error [%] | peak torque [N·m] | ripple rms [N·m] |\n",
    );
    out.push_str("|---:|---:|---:|---:|---:|---:|---:|\n");
    for (k, a) in summary.agents.iter().enumerate() {
        let id =
            a.id.map_or_else(|| (k + 1).to_string(), |id| id.to_string());
        let _ = writeln!(
            out,
            "| {id} | {} | {} | {} | {} | {} | {} |",
            num(a.track_settle_1e2, 3),
            num(a.track_settle_1e3, 3),
            num(a.mass_settle_2pct, 3),
            list(&a.final_mass_error_pct, 2),
            list(&a.peak_torque_nm, 2),
            list(&a.ripple_rms_nm, 3),
        );
    }
    out.push_str(
        "\n—: did not settle within the run (or not recorded). \
         Lists are per joint (link) 1..n.\n\n",
    );
}

/// A count, or a dash where there is none.
fn count(v: Option<u64>) -> String {
    v.map_or_else(|| "—".into(), |v| v.to_string())
}

fn deadline_tables(out: &mut String, summary: &Summary) {
    let Some(d) = &summary.deadline else {
        return;
    };
    if !d.runs.is_empty() {
        host_runs_table(out, &d.runs);
        return;
    }
    out.push_str(
        "## Deadlines\n\n| ticks | missed | preempted | overruns |\n|---:|---:|---:|---:|\n",
    );
    let _ = writeln!(
        out,
        "| {} | {} | {} | {} |\n",
        count(d.ticks),
        count(d.missed),
        count(d.preempted),
        count(d.overruns),
    );
    if d.tasks.is_empty() && d.host_baseline.is_none() {
        return;
    }
    out.push_str("| task | metric | p50 [µs] | p99 [µs] | p99.9 [µs] | max [µs] |\n");
    out.push_str("|---|---|---:|---:|---:|---:|\n");
    for (task, metrics) in &d.tasks {
        let known = METRIC_ORDER
            .iter()
            .filter_map(|m| metrics.get_key_value(*m));
        let others = metrics
            .iter()
            .filter(|(m, _)| !METRIC_ORDER.contains(&m.as_str()));
        for (metric, p) in known.chain(others) {
            percentiles_row(out, task, metric, p);
        }
    }
    if let Some(p) = &d.host_baseline {
        percentiles_row(out, "host baseline", "wakeup", p);
    }
    out.push('\n');
}

/// A deployment's deadline counts: one row per run of each host, as that
/// run counted its own ticks; hosts' misses are not joined with one
/// another, so the table has no total row.
fn host_runs_table(out: &mut String, runs: &[HostRun]) {
    out.push_str(
        "## Deadlines, host by host\n\n| host | run | ticks | missed | preempted | overruns |\n\
         |---|---:|---:|---:|---:|---:|\n",
    );
    for r in runs {
        let c = r.counts.as_ref();
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {} | {} |",
            r.host.as_deref().unwrap_or("?"),
            count(r.generation),
            c.map_or_else(|| "no counts".into(), |c| count(c.ticks)),
            count(c.and_then(|c| c.missed)),
            count(c.and_then(|c| c.preempted)),
            count(c.and_then(|c| c.overruns)),
        );
    }
    out.push('\n');
}

fn misses(out: &mut String, summary: &Summary) {
    // A real-time run lists its misses under `deadline`; older files at the top.
    let list = match &summary.deadline {
        Some(d) if !d.misses.is_empty() => &d.misses,
        _ => &summary.misses,
    };
    if list.is_empty() {
        return;
    }
    let _ = writeln!(out, "## Missed deadlines ({})\n", list.len());
    for m in list.iter().take(MAX_MISSES_LISTED) {
        let tick = m.tick.map_or_else(|| "?".into(), |t| t.to_string());
        let task = m.task.as_deref().unwrap_or("?");
        let class = m
            .class
            .as_deref()
            .map(|c| format!(" ({c})"))
            .unwrap_or_default();
        let late = m
            .lateness_us
            .map(|l| format!(", {l:.1} µs late"))
            .unwrap_or_default();
        let _ = writeln!(out, "- tick {tick}: `{task}`{class}{late}");
    }
    if list.len() > MAX_MISSES_LISTED {
        let _ = writeln!(out, "- … and {} more", list.len() - MAX_MISSES_LISTED);
    }
    out.push('\n');
}

/// The text of `report.md`; `figures` are the pictures written, linked by file name.
pub(crate) fn render(traj: &Trajectory, summary: Option<&Summary>, figures: &[PathBuf]) -> String {
    let mut out = String::new();
    let scenario = summary
        .and_then(|s| s.scenario.as_deref())
        .unwrap_or("unnamed");
    let _ = writeln!(out, "# Run report: {scenario}\n");
    let rows = traj.t.len();
    let duration = traj.t.last().copied().unwrap_or(0.0) - traj.t.first().copied().unwrap_or(0.0);
    let ticks = summary.and_then(|s| s.ticks).unwrap_or(rows as u64);
    let period = summary
        .and_then(|s| s.period_s)
        .map(|p| format!(" at a {:.3} ms period", p * 1e3))
        .unwrap_or_default();
    let _ = writeln!(
        out,
        "{ticks} ticks{period}, {duration:.3} s of trajectory ({rows} rows); \
         {} followers of one leader, {} joints each.\n",
        traj.agents, traj.joints,
    );
    match summary {
        Some(s) => {
            agents_table(&mut out, s);
            deadline_tables(&mut out, s);
            misses(&mut out, s);
        }
        None => out.push_str("No `summary.json` in the run directory: no tables.\n\n"),
    }
    if !figures.is_empty() {
        out.push_str("## Figures\n\n");
        for path in figures {
            let Some(name) = path.file_name().and_then(|n| n.to_str()) else {
                continue;
            };
            let stem = name.trim_end_matches(".png");
            let _ = writeln!(out, "![{stem}]({name})\n");
        }
    }
    out
}
