//! The deadline part of a real-time run's outputs: `summary.json`'s
//! `deadline` object, `deadline/<task>-<metric>.hgrm` and a cyclictest-style
//! text summary.

use std::fs;
use std::io::Write;
use std::path::Path;

use armada_runtime::histogram::write_hgrm;
use std::collections::HashSet;

use armada_runtime::baseline::BaselineReport;
use armada_runtime::{Miss, MissCause, MissClass, TaskMonitor, percentiles};
use hdrhistogram::Histogram;
use serde_json::{Value, json};

use super::group::GroupOutcome;
use super::placement::TaskRef;
use crate::output::OutputError;
use crate::record::{Role, TaskName};
use crate::topology::Topology;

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

/// Run-level deadline totals, in ticks: a tick is missed when a command
/// reached its plant after the deadline.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DeadlineTotals {
    pub ticks: u64,
    pub missed: u64,
    pub preempted: u64,
    pub overruns: u64,
    /// Misses of any task (plants, leader, agents), for the record.
    pub task_misses: u64,
    /// Whether some monitor kept only the first misses (classes then come
    /// from its own counters, without upstream attribution).
    pub truncated: bool,
}

/// The monitored tasks of the executors ahead of `task`'s executor on its core.
fn core_ahead(topo: &Topology, task: TaskName) -> Vec<TaskName> {
    let placed = match task.role {
        Role::Plant | Role::Sample => TaskRef::Plant(task.id),
        Role::Leader => TaskRef::Leader,
        Role::Agent => TaskRef::Agent(task.id),
    };
    let mut out = Vec::new();
    for &e in topo.ahead(topo.executor_of(placed)) {
        for &i in topo.plants(e) {
            out.push(TaskName::of(TaskRef::Plant(i)));
            out.push(TaskName::sample(i));
        }
        out.extend(topo.controls(e).iter().map(|&t| TaskName::of(t)));
    }
    out
}

/// What the host baseline saw, and where the run's frames lay in time.
#[derive(Debug)]
pub struct HostEvidence<'a> {
    /// None where no baseline ran beside the tasks (a deployment's host
    /// whose baseline did not start): no miss is then the host's by the
    /// baseline's evidence.
    pub baseline: Option<&'a BaselineReport>,
    /// CLOCK_MONOTONIC ns of tick 0.
    pub t0_abs: u64,
    pub period_ns: u64,
    pub deadline_ns: u64,
}

/// Every recorded miss of the run, reclassified `preempted` where the
/// evidence of the whole run says the host caused it, and the run totals:
/// an overrun of a task's own during which the host baseline was stalled
/// as long (`HostStall`); a late-input miss whose upstream producer was
/// preempted in the same or the previous tick, likewise a core-busy miss
/// whose core was held by a task (in `core_ahead`: task → the tasks that
/// run before it on its core) that was (`UpstreamPreempted`); a late-input
/// miss that no upstream miss explains, with the baseline stalled as long
/// (`HostStall`).
pub fn joined_misses(
    topo: &Topology,
    groups: &[GroupOutcome],
    recorded: &[(TaskName, Miss)],
    host: &HostEvidence<'_>,
) -> (Vec<(TaskName, Miss)>, DeadlineTotals) {
    let mut t = DeadlineTotals::default();
    for g in groups {
        t.ticks = t.ticks.max(g.summary.ticks);
        for m in &g.monitors {
            t.task_misses += m.missed();
        }
    }
    // Misses travel with the records; a full queue drops them, never blocks.
    t.truncated = (recorded.len() as u64) < t.task_misses;
    let mut all: Vec<(TaskName, Miss)> = recorded.to_vec();
    // Whether the bare baseline loop was stalled for `need` ns in a row
    // around miss `m`'s tick.
    let baseline_stalled = |m: &Miss, need: u64| {
        let start = host.t0_abs + m.tick * host.period_ns;
        let end = start + host.deadline_ns + m.lateness_ns;
        host.baseline
            .is_some_and(|b| b.stalled_within(start.saturating_sub(host.period_ns), end, need))
    };
    // An overrun of the task's own (not of its inputs) is the host's when
    // the baseline beside it was stalled at least as long as the part of
    // the lateness that the task's own evidence (its late wake-up, the
    // stalls it saw) leaves unexplained.
    for (_, m) in all.iter_mut() {
        let unexplained = m
            .lateness_ns
            .saturating_sub(m.wakeup_ns.saturating_add(m.stalled_ns));
        if m.class == MissClass::Overrun
            && m.cause != MissCause::LateInputs
            && baseline_stalled(m, unexplained)
        {
            m.cause = MissCause::HostStall;
            m.class = MissClass::Preempted;
        }
    }
    let missed: HashSet<(TaskName, u64)> = all.iter().map(|(n, m)| (*n, m.tick)).collect();
    let mut preempted: HashSet<(TaskName, u64)> = all
        .iter()
        .filter(|(_, m)| m.class == MissClass::Preempted)
        .map(|(n, m)| (*n, m.tick))
        .collect();
    let in_tick = |set: &HashSet<(TaskName, u64)>, u: TaskName, tick: u64| {
        set.contains(&(u, tick)) || tick > 0 && set.contains(&(u, tick - 1))
    };
    // Until nothing changes: a miss made `preempted` here explains its own
    // consumers' late inputs in turn, down a chain of any depth and
    // whatever the order the misses were recorded in.
    loop {
        let mut changed = false;
        for (name, m) in all.iter_mut() {
            let up = match m.cause {
                MissCause::LateInputs => topo.upstream_monitors(*name),
                MissCause::CoreBusy => core_ahead(topo, *name),
                _ => continue,
            };
            if up.iter().any(|&u| in_tick(&preempted, u, m.tick)) {
                m.cause = MissCause::UpstreamPreempted;
            } else if m.cause == MissCause::LateInputs
                && !up.iter().any(|&u| in_tick(&missed, u, m.tick))
                && baseline_stalled(m, m.lateness_ns)
            {
                // Late inputs that no upstream miss explains: the host's if
                // the baseline was stalled as long meanwhile. Those an
                // upstream overrun explains stay overruns: that overrun's
                // lateness, not this task's, was weighed against the
                // baseline above.
                m.cause = MissCause::HostStall;
            } else {
                continue;
            }
            m.class = MissClass::Preempted;
            preempted.insert((*name, m.tick));
            changed = true;
        }
        if !changed {
            break;
        }
    }
    all.sort_by_key(|(_, m)| m.tick);
    if t.truncated {
        // Without every miss, the ticks missed are at least those of the
        // plant that missed most, and none can be attributed to the host:
        // each counts as an overrun.
        t.missed = groups
            .iter()
            .flat_map(|g| g.monitors.iter())
            .filter(|m| m.name().starts_with("plant/"))
            .map(|m| m.missed())
            .max()
            .unwrap_or(0);
        t.overruns = t.missed;
        t.preempted = 0;
    } else {
        // A tick is missed when any command reached its plant late; it is an
        // overrun if any of those late arrivals is one.
        let mut ticks: std::collections::BTreeMap<u64, bool> = std::collections::BTreeMap::new();
        for (_, m) in all.iter().filter(|(n, _)| n.role == Role::Plant) {
            *ticks.entry(m.tick).or_insert(false) |= m.class == MissClass::Overrun;
        }
        t.missed = ticks.len() as u64;
        t.overruns = ticks.values().filter(|&&o| o).count() as u64;
        t.preempted = t.missed - t.overruns;
    }
    (all, t)
}

/// The `deadline` object of `summary.json`.
pub fn deadline_json(
    topo: &Topology,
    groups: &[GroupOutcome],
    recorded: &[(TaskName, Miss)],
    host: &HostEvidence<'_>,
    rt: &[String],
) -> Value {
    let (joined, t) = joined_misses(topo, groups, recorded, host);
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
    for (task, miss) in &joined {
        misses.push(json!({
            "tick": miss.tick,
            "task": task.to_string(),
            "class": match miss.class { MissClass::Preempted => "preempted", MissClass::Overrun => "overrun" },
            "cause": format!("{:?}", miss.cause),
            "lateness_us": miss.lateness_ns as f64 / 1e3,
            "wakeup_us": miss.wakeup_ns as f64 / 1e3,
            "input_wait_us": miss.input_wait_ns as f64 / 1e3,
            "stalled_us": miss.stalled_ns as f64 / 1e3,
            "core_busy_us": miss.core_busy_ns as f64 / 1e3,
            "wall_us": miss.wall_ns as f64 / 1e3,
            "cpu_us": miss.cpu_ns as f64 / 1e3,
            "involuntary_switches": miss.involuntary_switches,
        }));
    }
    json!({
        "ticks": t.ticks,
        "missed": t.missed,
        "preempted": t.preempted,
        "overruns": t.overruns,
        "task_misses": t.task_misses,
        "misses_truncated": t.truncated,
        "held_inputs": groups.iter().map(|g| g.held_inputs).sum::<u64>(),
        "tasks": tasks,
        "frame_latency": frames,
        "host_baseline": host.baseline.map(|b| pct(&b.wakeup)),
        "host_stalls": host.baseline.map(|b| b.stalls.len()),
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
            let frames = d.join("frame");
            fs::create_dir_all(&frames).map_err(OutputError::at(&frames))?;
            let path = frames.join(format!("{}.hgrm", g.name));
            let mut f = fs::File::create(&path).map_err(OutputError::at(&path))?;
            write_hgrm(&g.frame, &mut f).map_err(OutputError::at(&path))?;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::realtime::placement::{ExecutorSpec, Placement};
    use armada_agents::ExchangePolicy;
    use armada_runtime::histogram::new_histogram;
    use armada_runtime::rt::RtGranted;

    const MS: u64 = 1_000_000;

    /// Two agents in a chain: plants on one executor, controllers on another.
    fn topology() -> Topology {
        let plants = (0..=2).map(TaskRef::Plant).collect();
        let control = vec![TaskRef::Leader, TaskRef::Agent(1), TaskRef::Agent(2)];
        let placement = Placement {
            executors: vec![
                ExecutorSpec::new("plants", Some(0), plants),
                ExecutorSpec::new("control", Some(1), control),
            ],
        };
        Topology::from_graph(
            ExchangePolicy::SameTick,
            &[true, false],
            &[vec![], vec![1]],
            &placement,
        )
        .expect("topology")
    }

    fn miss(tick: u64, cause: MissCause, lateness_ns: u64) -> Miss {
        Miss {
            tick,
            class: cause.class(),
            cause,
            lateness_ns,
            wakeup_ns: 0,
            input_wait_ns: 0,
            wall_ns: 0,
            cpu_ns: 0,
            involuntary_switches: 0,
            stalled_ns: 0,
            core_busy_ns: 0,
        }
    }

    fn name(role: Role, id: u32) -> TaskName {
        TaskName { role, id }
    }

    /// `(class, cause)` of every joined miss, by task and tick, and the totals.
    fn join(
        recorded: &[(TaskName, Miss)],
        stalls: Vec<(u64, u64)>,
    ) -> (Vec<(TaskName, u64, MissClass, MissCause)>, DeadlineTotals) {
        let baseline = BaselineReport {
            wakeup: new_histogram(),
            ticks: 0,
            granted: RtGranted::default(),
            stalls,
        };
        let host = HostEvidence {
            baseline: Some(&baseline),
            t0_abs: 0,
            period_ns: MS,
            deadline_ns: 700_000,
        };
        let (all, t) = joined_misses(&topology(), &[], recorded, &host);
        (
            all.iter()
                .map(|(n, m)| (*n, m.tick, m.class, m.cause))
                .collect(),
            t,
        )
    }

    #[test]
    fn a_plant_starved_by_an_agents_overrun_is_an_overrun_even_beside_a_short_host_stall() {
        // Tick 500: agent 1 computes 250 µs too long; its plant's command
        // comes 10 µs after the plant's deadline. The baseline stalled
        // 200 µs in that tick: enough to cover the plant's 10 µs, not the
        // agent's 250 µs.
        let recorded = [
            (
                name(Role::Agent, 1),
                miss(500, MissCause::SlowExecution, 250_000),
            ),
            (
                name(Role::Plant, 1),
                miss(500, MissCause::LateInputs, 10_000),
            ),
        ];
        let stall = vec![(500 * MS + 100_000, 500 * MS + 300_000)];
        let (all, t) = join(&recorded, stall.clone());
        assert!(all.iter().all(|m| m.2 == MissClass::Overrun), "{all:?}");
        assert_eq!((t.missed, t.overruns), (1, 1));
        // A host stall as long as the agent's lateness is the host's, and
        // so is the plant's miss it caused.
        let long = vec![(500 * MS + 100_000, 500 * MS + 400_000)];
        let (all, t) = join(&recorded, long);
        assert_eq!(all[0].3, MissCause::HostStall, "{all:?}");
        assert_eq!(all[1].3, MissCause::UpstreamPreempted, "{all:?}");
        assert_eq!((t.missed, t.preempted), (1, 1));
    }

    #[test]
    fn only_what_a_late_wake_up_leaves_unexplained_is_weighed_against_the_baseline() {
        // Tick 3125: the control executor woke 2 819 µs late and agent 1
        // finished 3 082 µs late, with no stall of its own seen: 263 µs are
        // its own, as it was measured.
        let mut m = miss(3125, MissCause::SlowExecution, 3_082_000);
        m.wakeup_ns = 2_819_000;
        let recorded = [(name(Role::Agent, 1), m)];
        let at = 3125 * MS;
        // The baseline stalled 400 µs meanwhile: the host's.
        let (all, t) = join(&recorded, vec![(at + 100_000, at + 500_000)]);
        assert_eq!(
            (all[0].2, all[0].3),
            (MissClass::Preempted, MissCause::HostStall)
        );
        assert_eq!(t.overruns, 0);
        // 100 µs, less than the 263 µs to explain: an overrun.
        let (all, _) = join(&recorded, vec![(at + 100_000, at + 200_000)]);
        assert_eq!(all[0].2, MissClass::Overrun, "{all:?}");
        // Seen stalls count as explained too: 200 µs seen, 63 µs left.
        m.stalled_ns = 200_000;
        let (all, _) = join(
            &[(name(Role::Agent, 1), m)],
            vec![(at + 100_000, at + 200_000)],
        );
        assert_eq!(all[0].3, MissCause::HostStall, "{all:?}");
    }

    #[test]
    fn late_inputs_that_no_upstream_miss_explains_are_weighed_against_the_baseline() {
        // The plant's command is 10 µs late and no controller missed.
        let recorded = [(
            name(Role::Plant, 2),
            miss(40, MissCause::LateInputs, 10_000),
        )];
        let (all, t) = join(&recorded, vec![]);
        assert_eq!(all[0].2, MissClass::Overrun);
        assert_eq!(t.overruns, 1);
        let (all, t) = join(&recorded, vec![(40 * MS, 40 * MS + 250_000)]);
        assert_eq!(all[0].3, MissCause::HostStall);
        assert_eq!(t.preempted, 1);
        // A stall in another tick explains nothing.
        let (all, _) = join(&recorded, vec![(90 * MS, 90 * MS + 250_000)]);
        assert_eq!(all[0].2, MissClass::Overrun);
    }

    #[test]
    fn a_preemption_explains_late_inputs_down_the_whole_chain_in_any_recorded_order() {
        // Tick 9998: agent 1 woke late; agent 2, which reads it, and agent
        // 2's plant were late for their inputs. Recorded consumers first.
        let recorded = [
            (
                name(Role::Plant, 2),
                miss(9998, MissCause::LateInputs, 150_000),
            ),
            (
                name(Role::Agent, 2),
                miss(9998, MissCause::LateInputs, 160_000),
            ),
            (
                name(Role::Agent, 1),
                miss(9998, MissCause::LateWakeup, 170_000),
            ),
        ];
        let (all, t) = join(&recorded, vec![]);
        assert!(all.iter().all(|m| m.2 == MissClass::Preempted), "{all:?}");
        assert_eq!(all[0].3, MissCause::UpstreamPreempted, "{all:?}");
        assert_eq!((t.missed, t.overruns), (1, 0));
        // Rooted in an overrun of agent 1's own, the same chain stays overruns.
        let mut own = recorded;
        own[2].1 = miss(9998, MissCause::SlowExecution, 170_000);
        let (all, t) = join(&own, vec![]);
        assert!(all.iter().all(|m| m.2 == MissClass::Overrun), "{all:?}");
        assert_eq!(t.overruns, 1);
    }

    #[test]
    fn a_preempted_producer_explains_its_consumers_late_inputs_in_the_next_tick_too() {
        let recorded = [
            (
                name(Role::Sample, 1),
                miss(7, MissCause::LateWakeup, 900_000),
            ),
            (name(Role::Agent, 1), miss(8, MissCause::LateInputs, 30_000)),
            (name(Role::Agent, 2), miss(8, MissCause::LateInputs, 30_000)),
            (
                name(Role::Agent, 2),
                miss(10, MissCause::LateInputs, 30_000),
            ),
        ];
        let (all, _) = join(&recorded, vec![]);
        // Agent 2 reads agent 1, which read the late sample.
        assert_eq!(all[1].3, MissCause::UpstreamPreempted, "{all:?}");
        assert_eq!(all[2].3, MissCause::UpstreamPreempted, "{all:?}");
        // Two ticks later that preemption explains nothing.
        assert_eq!(all[3].2, MissClass::Overrun, "{all:?}");
    }
}
