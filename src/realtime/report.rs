//! The deadline part of a real-time run's outputs: `summary.json`'s
//! `deadline` object, `deadline/<task>-<metric>.hgrm` and a cyclictest-style
//! text summary.

use std::fs;
use std::io::Write;
use std::path::Path;

use armada_runtime::histogram::write_hgrm;
use armada_runtime::{MissClass, TaskMonitor, percentiles};
use hdrhistogram::Histogram;
use serde_json::{Value, json};

use super::group::GroupOutcome;
use crate::output::OutputError;

fn pct(h: &Histogram<u64>) -> Value {
    let p = percentiles(h);
    json!({ "p50_us": p.p50_us, "p99_us": p.p99_us, "p999_us": p.p999_us, "max_us": p.max_us, "count": h.len() })
}

fn metrics(m: &TaskMonitor) -> [(&'static str, &Histogram<u64>); 4] {
    [
        ("wakeup", &m.wakeup),
        ("input_wait", &m.input_wait),
        ("execution", &m.execution),
        ("completion", &m.completion),
    ]
}

/// Run-level deadline totals: a tick is missed when a command reached its
/// plant after the deadline, so the totals count plant-task misses.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DeadlineTotals {
    pub ticks: u64,
    pub missed: u64,
    pub preempted: u64,
    pub overruns: u64,
    /// Misses of any task (plants, leader, agents), for the record.
    pub task_misses: u64,
}

/// Totals over every executor.
pub fn totals(groups: &[GroupOutcome]) -> DeadlineTotals {
    let mut t = DeadlineTotals::default();
    for g in groups {
        t.ticks = t.ticks.max(g.summary.ticks);
        for m in &g.monitors {
            t.task_misses += m.missed();
            if m.name().starts_with("plant/") {
                t.missed += m.missed();
                t.preempted += m.preempted();
                t.overruns += m.overruns();
            }
        }
    }
    t
}

/// The `deadline` object of `summary.json`.
pub fn deadline_json(groups: &[GroupOutcome], baseline: &Histogram<u64>, rt: &[String]) -> Value {
    let t = totals(groups);
    let mut tasks = serde_json::Map::new();
    let mut misses = Vec::new();
    let mut frames = serde_json::Map::new();
    let mut violations = serde_json::Map::new();
    for g in groups {
        for m in &g.monitors {
            let mut o = serde_json::Map::new();
            for (name, h) in metrics(m) {
                o.insert(name.into(), pct(h));
            }
            o.insert("missed".into(), m.missed().into());
            o.insert("preempted".into(), m.preempted().into());
            o.insert("overruns".into(), m.overruns().into());
            o.insert("executor".into(), g.name.clone().into());
            tasks.insert(m.name().into(), Value::Object(o));
            for miss in m.first_misses() {
                misses.push(json!({
                    "tick": miss.tick,
                    "task": m.name(),
                    "class": match miss.class { MissClass::Preempted => "preempted", MissClass::Overrun => "overrun" },
                    "cause": format!("{:?}", miss.cause),
                    "lateness_us": miss.lateness_ns as f64 / 1e3,
                    "wakeup_us": miss.wakeup_ns as f64 / 1e3,
                    "input_wait_us": miss.input_wait_ns as f64 / 1e3,
                    "wall_us": miss.wall_ns as f64 / 1e3,
                    "cpu_us": miss.cpu_ns as f64 / 1e3,
                    "involuntary_switches": miss.involuntary_switches,
                }));
            }
        }
        if !g.frame.is_empty() {
            frames.insert(g.name.clone(), pct(&g.frame));
        }
        for (stream, c) in &g.violations {
            if c.rejected() > 0 || c.missing > 0 {
                violations.insert(
                    stream.clone(),
                    json!({ "wrong_sender": c.wrong_sender, "stale_tick": c.stale_tick,
                            "repeated_tick": c.repeated_tick, "non_finite": c.non_finite,
                            "wrong_dof": c.wrong_dof, "missing": c.missing }),
                );
            }
        }
    }
    misses.sort_by_key(|m| m["tick"].as_u64());
    json!({
        "ticks": t.ticks,
        "missed": t.missed,
        "preempted": t.preempted,
        "overruns": t.overruns,
        "task_misses": t.task_misses,
        "held_inputs": groups.iter().map(|g| g.held_inputs).sum::<u64>(),
        "tasks": tasks,
        "frame_latency": frames,
        "host_baseline": pct(baseline),
        "misses": misses,
        "rejected_inputs": violations,
        "rt": rt,
    })
}

/// Writes `deadline/<task>-<metric>.hgrm`, the baseline's and `deadline/cyclictest.txt`.
pub fn write_deadline_files(
    dir: &Path,
    groups: &[GroupOutcome],
    baseline: &Histogram<u64>,
    period_us: u64,
) -> Result<(), OutputError> {
    let d = dir.join("deadline");
    fs::create_dir_all(&d).map_err(OutputError::at(&d))?;
    let write = |name: String, h: &Histogram<u64>| -> Result<(), OutputError> {
        let path = d.join(name);
        let mut f = fs::File::create(&path).map_err(OutputError::at(&path))?;
        write_hgrm(h, &mut f).map_err(OutputError::at(&path))
    };
    let mut text = String::new();
    let mut index = 0;
    for g in groups {
        for m in &g.monitors {
            let task = m.name().replace('/', "");
            for (metric, h) in metrics(m) {
                write(format!("{task}-{metric}.hgrm"), h)?;
            }
            text.push_str(&m.cyclictest_line(index, 0, 80, period_us));
            text.push_str(&format!("  {} ({})\n", m.name(), g.name));
            index += 1;
        }
        if !g.frame.is_empty() {
            write(format!("frame-{}.hgrm", g.name), &g.frame)?;
        }
    }
    write("host_baseline-wakeup.hgrm".into(), baseline)?;
    let mut b = TaskMonitor::new("host_baseline");
    b.wakeup = baseline.clone();
    text.push_str(&b.cyclictest_line(index, 0, 90, period_us));
    text.push_str("  host baseline (bare clock_nanosleep loop)\n");
    let path = d.join("cyclictest.txt");
    let mut f = fs::File::create(&path).map_err(OutputError::at(&path))?;
    f.write_all(text.as_bytes()).map_err(OutputError::at(&path))
}
