//! Admission: the estimated frame time of a placement, against the
//! deadline, before anything runs.
//!
//! The estimate adds per-task and per-executor costs taken from the
//! benches on this project's reference machine (2 vCPU KVM guest, Linux
//! 6.18), at the median. Measured: `cargo bench --bench frame_latency`
//! gives 0.57–0.77 µs per agent in one executor (frame p50 / N at N =
//! 64…256) and 12 µs for the paper's two-executor frame (2026-12-15), and
//! 8–14 µs per agent process sharing a core (frame p50 / processes at N =
//! 2…32, 2026-12-23). Assumed: the split of the 12 µs
//! into 6 µs per executor thread, and 1 µs for a plant step in a real
//! frame (2.5 × the 0.4 µs warm RK4 step of `cargo bench --bench
//! control_step`; the plants' own step time is not measured in a frame).
//! It is a median figure for a quiet frame: host stalls come on top.
//!
//! Model. Executors on one core run one after another in priority order;
//! cores run side by side. Commands reach their plants when the busiest
//! core has run all its controllers: `sample phase + max over cores of
//! Σ (executor cost + Σ controller costs)`. That must fit the deadline.
//! The plants then advance over the tick: `commands + Σ plant steps` of the
//! plants' executor must fit the period.

use std::fmt;
use std::time::Duration;

use crate::realtime::placement::{Placement, TaskRef};

/// A controller's share of a frame (leader or agent), ns.
pub const CONTROLLER_NS: f64 = 600.0;
/// A plant's sample (measure and write its slot), ns.
pub const SAMPLE_NS: f64 = 80.0;
/// A plant's step over the tick (RK4 in a real frame; assumed, see above), ns.
pub const PLANT_STEP_NS: f64 = 1_000.0;
/// An executor thread's own cost per frame (wake-up, frames out and in;
/// half the paper's measured two-executor frame), ns.
pub const THREAD_NS: f64 = 6_000.0;
/// The same for an executor that is a process of its own (a process switch
/// on a shared core costs more than a thread switch on this machine), ns.
pub const PROCESS_NS: f64 = 12_000.0;

/// One executor's estimated share.
#[derive(Debug, Clone, PartialEq)]
pub struct ExecutorEstimate {
    pub name: String,
    pub cpu: Option<usize>,
    pub controllers: usize,
    pub plants: usize,
    /// Its part before the deadline (its controllers, or its plants' samples), ns.
    pub before_deadline_ns: f64,
}

/// The estimate of a whole placement.
#[derive(Debug, Clone, PartialEq)]
pub struct Admission {
    pub executors: Vec<ExecutorEstimate>,
    /// When the last command reaches its plant, after the frame start, ns.
    pub commands_ns: f64,
    /// When the plants' executor has advanced its last arm, ns.
    pub plants_done_ns: f64,
    pub deadline_ns: f64,
    pub period_ns: f64,
}

impl Admission {
    /// Estimates `placement`, its executors threads or (`processes`) processes.
    pub fn estimate(
        placement: &Placement,
        processes: bool,
        deadline: Duration,
        period: Duration,
    ) -> Self {
        let per_executor = if processes { PROCESS_NS } else { THREAD_NS };
        let mut executors = Vec::new();
        let mut samples_ns: f64 = 0.0;
        let mut steps_ns: f64 = 0.0;
        for e in &placement.executors {
            let plants = e
                .tasks
                .iter()
                .filter(|t| matches!(t, TaskRef::Plant(_)))
                .count();
            let controllers = e.tasks.len() - plants;
            samples_ns = samples_ns.max(plants as f64 * SAMPLE_NS);
            steps_ns = steps_ns.max(plants as f64 * PLANT_STEP_NS);
            let before = if controllers > 0 {
                per_executor + controllers as f64 * CONTROLLER_NS
            } else {
                plants as f64 * SAMPLE_NS
            };
            executors.push(ExecutorEstimate {
                name: e.name.clone(),
                cpu: e.cpu,
                controllers,
                plants,
                before_deadline_ns: before,
            });
        }
        // Controllers of executors on one core run one after another; an
        // unpinned executor is counted as a core of its own.
        let mut cores: Vec<(Option<usize>, f64)> = Vec::new();
        for (i, e) in executors.iter().enumerate() {
            if e.controllers == 0 {
                continue;
            }
            let key = e.cpu.or(Some(usize::MAX - i));
            match cores.iter_mut().find(|(c, _)| *c == key) {
                Some((_, sum)) => *sum += e.before_deadline_ns,
                None => cores.push((key, e.before_deadline_ns)),
            }
        }
        let busiest = cores.iter().map(|(_, s)| *s).fold(0.0, f64::max);
        let commands_ns = samples_ns + busiest;
        Self {
            executors,
            commands_ns,
            plants_done_ns: commands_ns + steps_ns,
            deadline_ns: deadline.as_nanos() as f64,
            period_ns: period.as_nanos() as f64,
        }
    }

    /// Whether the estimate fits the deadline and the period.
    pub fn fits(&self) -> bool {
        self.commands_ns <= self.deadline_ns && self.plants_done_ns <= self.period_ns
    }

    /// Why it does not fit, if it does not.
    pub fn refusal(&self) -> Option<String> {
        if self.commands_ns > self.deadline_ns {
            Some(format!(
                "placement estimated to deliver its commands {:.0} µs after the frame start, \
                 past the {:.0} µs deadline ({:.0} %)",
                self.commands_ns / 1e3,
                self.deadline_ns / 1e3,
                100.0 * self.commands_ns / self.deadline_ns
            ))
        } else if self.plants_done_ns > self.period_ns {
            Some(format!(
                "placement estimated to finish its plants' steps {:.0} µs after the frame start, \
                 past the {:.0} µs period ({:.0} %)",
                self.plants_done_ns / 1e3,
                self.period_ns / 1e3,
                100.0 * self.plants_done_ns / self.period_ns
            ))
        } else {
            None
        }
    }
}

impl fmt::Display for Admission {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "admission (median costs of the reference machine):")?;
        for e in &self.executors {
            let cpu = e.cpu.map_or("any".to_string(), |c| c.to_string());
            writeln!(
                f,
                "  executor {:?} on CPU {cpu}: {} controllers, {} plants, {:.1} µs before the deadline",
                e.name,
                e.controllers,
                e.plants,
                e.before_deadline_ns / 1e3
            )?;
        }
        writeln!(
            f,
            "  commands at {:.1} µs of the {:.0} µs deadline (margin {:.1} µs, {:.0} %)",
            self.commands_ns / 1e3,
            self.deadline_ns / 1e3,
            (self.deadline_ns - self.commands_ns) / 1e3,
            100.0 * self.commands_ns / self.deadline_ns
        )?;
        writeln!(
            f,
            "  plants done at {:.1} µs of the {:.0} µs period (margin {:.1} µs)",
            self.plants_done_ns / 1e3,
            self.period_ns / 1e3,
            (self.period_ns - self.plants_done_ns) / 1e3
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::Scenario;

    fn chain(n: usize) -> Scenario {
        let text = include_str!("../scenarios/chain8.toml")
            .replace("agents = 8", &format!("agents = {n}"));
        Scenario::from_toml(&text).expect("chain")
    }

    const DEADLINE: Duration = Duration::from_micros(700);
    const PERIOD: Duration = Duration::from_millis(1);

    #[test]
    fn the_default_placement_of_256_agents_fits_and_per_agent_processes_of_64_do_not() {
        let s = chain(256);
        let threads = Admission::estimate(&Placement::default_for(&s), false, DEADLINE, PERIOD);
        assert!(threads.fits(), "{threads}");
        if threads.executors.len() == 2 {
            // 257 samples, then one executor of 257 controllers.
            let expected = 257.0 * SAMPLE_NS + THREAD_NS + 257.0 * CONTROLLER_NS;
            assert!((threads.commands_ns - expected).abs() < 1e-6, "{threads}");
        }
        let s = chain(64);
        let per_agent = Admission::estimate(&Placement::per_agent(&s), true, DEADLINE, PERIOD);
        if per_agent
            .executors
            .iter()
            .filter(|e| e.cpu == Some(1))
            .count()
            == 65
        {
            // 65 processes on CPU 1 × 12.6 µs: about 820 µs.
            assert!(!per_agent.fits(), "{per_agent}");
            assert!(per_agent.refusal().is_some_and(|r| r.contains("deadline")));
        }
    }

    #[test]
    fn executors_on_different_cores_overlap_and_on_one_core_add_up() {
        let s = chain(8);
        let mut p = Placement::per_agent(&s);
        let one_core = Admission::estimate(&p, false, DEADLINE, PERIOD);
        for e in p.executors.iter_mut().skip(1) {
            e.cpu = None;
        }
        let spread = Admission::estimate(&p, false, DEADLINE, PERIOD);
        assert!(
            spread.commands_ns < one_core.commands_ns,
            "{spread}\n{one_core}"
        );
    }
}
