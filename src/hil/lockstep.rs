//! A HIL rehearsal on the simulated clock (`armada hil --lockstep`): the
//! fault plan's data flow on a host that never stalls, run by the frame
//! engine exactly as [`crate::replay`] runs a recorded one. Deterministic:
//! the same scenario, plan and length give the same trajectory on any host.
//!
//! The data flow is the one the real rehearsal has when every process runs
//! on time:
//! - each plant takes, at tick k, its controller's command of tick k − 1
//!   (none at tick 0 or when the controller did not compute k − 1);
//! - a controller computes every tick whose sample is valid, except while
//!   the plan stalls it (a stall of d ms at tick t: ticks t … t + d − 1) or
//!   while it is dead (a kill at tick t: ticks t … t + [`RESTART_TICKS`] − 1,
//!   after which it starts again from its estimator snapshot of tick t − 1,
//!   having received nothing yet);
//! - an input is the newest message of the tick needed or older that its
//!   sender computed, that the plan did not drop (nor withhold: leader
//!   loss) and whose planned delay has passed.

use crate::dataflow::{ControlTick, DataFlow};
use crate::engine::Hardware;
use crate::hil::fault::FaultPlan;
use crate::hil::hardware::Sensor;
use crate::record::{AGE_MAX, AGE_NEVER, Recorder, Role, TaskName, held_for};
use crate::replay::{Feed, ReplayError, Resume};
use crate::safety::PlantFlags;
use crate::scenario::Scenario;
use crate::sim::SimError;
use crate::system::System;

/// Ticks a killed agent stays dead before its restart, in the lockstep
/// rehearsal (a real restart takes about as long: a process start and its
/// ports).
pub const RESTART_TICKS: u64 = 50;

fn agent(id: u32) -> TaskName {
    TaskName {
        role: Role::Agent,
        id,
    }
}

/// The planned data flow of `ticks` ticks, and the agents' restarts.
pub fn planned_flow(s: &Scenario, plan: &FaultPlan, ticks: u64) -> (DataFlow, Vec<Resume>) {
    let n = s.agent_count() as u32;
    // computed[c][k]: controller c (0 = leader, i = agent i) computed tick k.
    let mut computed = vec![vec![true; ticks as usize]; n as usize + 1];
    // restarts[c]: the ticks controller c's process started again at (it
    // receives nothing sent before).
    let mut restarts: Vec<Vec<u64>> = vec![Vec::new(); n as usize + 1];
    for (c, row) in computed.iter_mut().enumerate() {
        for (k, done) in row.iter_mut().enumerate() {
            if plan.nan(c as u32, k as u64) {
                *done = false;
            }
        }
    }
    for i in 1..=n {
        let row = &mut computed[i as usize];
        let mut k = 0;
        while k < ticks {
            if let Some(d) = plan.stall_starting(i, k) {
                let end = (k + d.as_millis() as u64).min(ticks);
                row[k as usize..end as usize].fill(false);
                k = end.max(k + 1);
                continue;
            }
            k += 1;
        }
        for (a, at) in plan.kills() {
            if a == i && at < ticks {
                let end = (at + RESTART_TICKS).min(ticks);
                row[at as usize..end as usize].fill(false);
                restarts[i as usize].push(end);
            }
        }
    }
    let mut flow = DataFlow {
        ticks,
        ..Default::default()
    };
    let mut resumes = Vec::new();
    for i in 1..=n {
        for &r in &restarts[i as usize] {
            if r < ticks {
                resumes.push(Resume {
                    agent: i,
                    tick: r,
                    snapshot: None,
                    capture: r.checked_sub(RESTART_TICKS + 1),
                });
            }
        }
    }
    // sent[c][k]: controller c computed tick k and sent its output (an
    // agent whose inputs were lost for longer than safety.input_loss_ms
    // computes nothing: the engine decides that from the same ages).
    let mut sent = computed.clone();
    let bounds = crate::system::input_bounds(s);
    let order: Vec<u32> = s.graph.topological_order().map(|i| i as u32 + 1).collect();
    for k in 0..ticks {
        for arm in 0..=n {
            let came = k > 0 && sent[arm as usize][k as usize - 1];
            let flags = if came {
                PlantFlags::fresh_command().with_command_lag(1)
            } else {
                PlantFlags::no_command()
            };
            flow.plants.insert((k, arm), flags);
        }
        if computed[0][k as usize] {
            flow.controls.insert(
                (
                    k,
                    TaskName {
                        role: Role::Leader,
                        id: 0,
                    },
                ),
                ControlTick {
                    computed: true,
                    ages: Vec::new(),
                },
            );
        }
        for &i in &order {
            if !computed[i as usize][k as usize] {
                continue;
            }
            let idx = i as usize - 1;
            let mut from = Vec::new();
            if s.graph.pinning(idx) > 0.0 {
                from.push(0u32);
            }
            from.extend(
                s.graph
                    .in_neighbours(idx)
                    .iter()
                    .map(|&(j, _)| j as u32 + 1),
            );
            let since = restarts[i as usize]
                .iter()
                .copied()
                .filter(|&r| r <= k)
                .max()
                .unwrap_or(0);
            let needed = armada_agents::NeighbourSample::<1>::needed_tick(s.exchange, k);
            let ages: Vec<u16> = match needed {
                None => Vec::new(),
                Some(nt) => from
                    .iter()
                    .map(|&j| {
                        let delivered = (since..=nt).rev().find(|&t| {
                            sent[j as usize][t as usize]
                                && !plan.drops(j, i, t)
                                && !(j == 0 && plan.leader_lost(t))
                                && t + plan.delay(j, i, t) <= k
                        });
                        delivered.map_or(AGE_NEVER, |t| (nt - t).min(u64::from(AGE_MAX)) as u16)
                    })
                    .collect(),
            };
            if let Some(nt) = needed
                && ages
                    .iter()
                    .zip(&bounds[idx])
                    .any(|(&a, &(_, loss))| held_for(a, nt) > loss)
            {
                sent[i as usize][k as usize] = false;
            }
            flow.controls.insert(
                (k, agent(i)),
                ControlTick {
                    computed: true,
                    ages,
                },
            );
        }
    }
    (flow, resumes)
}

/// Runs the lockstep rehearsal of `plan` for `ticks` ticks; records go to
/// `recorder`.
pub fn rehearse<const N: usize>(
    s: &Scenario,
    plan: &FaultPlan,
    ticks: u64,
    recorder: &mut Recorder,
) -> Result<(), ReplayError> {
    let mut system = System::<N>::new(s)?;
    let (flow, resumes) = planned_flow(s, plan, ticks);
    let sensors = (0..=s.agent_count() as u32)
        .map(|i| Sensor::new(&s.hil, i))
        .collect();
    let hardware = Hardware::new(plan.clone(), sensors, Default::default());
    let feed = Feed::hil(flow, s.agent_count() + 1, resumes);
    Ok(system.replay_hil(feed, hardware, recorder)?)
}

/// What a lockstep rehearsal writes and how it ended.
#[derive(Debug)]
pub struct Rehearsed {
    pub summary: crate::summary::Summary,
    /// The plant error it ended with, as a real rehearsal would (a safe
    /// stop that lasted too long, a diverged arm).
    pub ended_with: Option<crate::system::PlantError>,
}

struct Visit<'a> {
    plan: &'a FaultPlan,
    out: &'a std::path::Path,
}

impl crate::system::DofVisitor for Visit<'_> {
    type Output = Result<Rehearsed, ReplayError>;

    fn visit<const N: usize>(self, s: &Scenario) -> Self::Output {
        let csv = crate::output::trajectory_writer(self.out)?;
        let mut recorder = Recorder::new(s, Some(csv))?;
        let ran = rehearse::<N>(s, self.plan, s.ticks(), &mut recorder);
        // The rows rehearsed so far are kept, whatever stopped it.
        let summary = recorder.finish(s)?;
        crate::output::write_summary(self.out, &summary)?;
        let ended_with = match ran {
            Ok(()) => None,
            Err(ReplayError::Sim(SimError::Plant(e))) => Some(e),
            Err(e) => return Err(e),
        };
        Ok(Rehearsed {
            summary,
            ended_with,
        })
    }
}

/// Runs the lockstep rehearsal of `plan` over the scenario's duration into
/// run directory `out`: `trajectory.csv`, `summary.json`, `scenario.toml`
/// (`scenario_toml`) and `faults.toml`.
pub fn rehearse_dir(
    s: &Scenario,
    scenario_toml: &str,
    plan: &FaultPlan,
    out: &std::path::Path,
) -> Result<Rehearsed, ReplayError> {
    crate::output::create_dir(out)?;
    crate::output::write_scenario(out, scenario_toml)?;
    plan.write(out)?;
    crate::system::with_dof(s, Visit { plan, out })
}
