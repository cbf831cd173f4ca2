//! What `armada hil` adds to the frame engine.
//!
//! On the plant host ([`Hardware`]): each plant publishes what its
//! encoders read (quantised, noisy, NaN during a planned burst) instead of
//! its true state, and takes its command the way an actuator behind a
//! fieldbus does: at the start of its tick, the newest command that has
//! come, without waiting. The command answering the previous sample is on
//! time; an older one is late (counted by age); none is missing.
//!
//! On a controller ([`Faults`]): the fault plan's drops, delays and leader
//! loss act on the receiving side, slot by slot, before validation.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use armada_plant::math::MAX_DOF;
use serde::Serialize;

use crate::hil::fault::FaultPlan;
use crate::hil::hardware::Sensor;
use crate::messages::{Measurement, Slot, pack};
use crate::safety::WatchdogEvent;

/// Commands of one arm, by how they arrived.
#[derive(Debug, Default, Clone, Serialize)]
pub struct CommandStats {
    /// Answering the previous sample (on time).
    pub on_time: u64,
    /// Answering an older sample: really late.
    pub late: u64,
    /// No new command this tick.
    pub missing: u64,
    /// Late commands by age in ticks past on time (64: that or older).
    pub late_by_age: std::collections::BTreeMap<u64, u64>,
    /// Commands rejected by validation (NaN, wrong dof, sender, stale tick).
    pub rejected: u64,
    /// Ticks spent in the watchdog's safe stop.
    pub safe_stop_ticks: u64,
}

/// A plant host event for the run's timeline.
#[derive(Debug, Clone, Serialize)]
pub struct PlantEvent {
    pub tick: u64,
    pub plant: u32,
    pub event: &'static str,
}

/// Ages of late commands told apart, in ticks.
const LATE_AGES: usize = 64;

/// Timeline events kept (allocated before the first tick).
const MAX_EVENTS: usize = 4096;

/// Live counters of the plant host, read once per second by a non-real-time
/// thread: late commands, missing commands, safe-stop ticks, worst wake-up (ns).
pub type Live = Arc<[AtomicU64; 4]>;

/// One plant's hardware: its sensor and what its actuator saw.
#[derive(Debug)]
struct Arm<const N: usize> {
    sensor: Sensor<N>,
    /// The tick of the last command taken.
    last_cmd: Option<u64>,
    stats: CommandStats,
    /// Late commands by age 1..=LATE_AGES (the last bucket: that or older).
    late_ages: [u64; LATE_AGES],
}

/// The plant host's hardware emulation, by plant of the executor.
#[derive(Debug)]
pub struct Hardware<const N: usize> {
    plan: FaultPlan,
    arms: Vec<Arm<N>>,
    events: Vec<PlantEvent>,
    nan_published: u64,
    live: Live,
}

/// What the plant host's hardware saw over the run.
#[derive(Debug, Default, Clone, Serialize)]
pub struct HardwareReport {
    /// Per plant of the executor, in frame order.
    pub commands: Vec<CommandStats>,
    pub events: Vec<PlantEvent>,
    /// Measurements published as NaN by a fault.
    pub nan_published: u64,
}

/// How the command a plant took in a tick arrived.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Taken {
    /// A command newer than the last one, of this tick.
    Fresh(u64),
    /// Nothing new.
    Missing,
}

impl<const N: usize> Hardware<N> {
    /// The hardware of the executor's plants: one sensor each, in frame order.
    pub fn new(plan: FaultPlan, sensors: Vec<Sensor<N>>, live: Live) -> Self {
        let arms = sensors
            .into_iter()
            .map(|sensor| Arm {
                sensor,
                last_cmd: None,
                stats: CommandStats::default(),
                late_ages: [0; LATE_AGES],
            })
            .collect();
        Self {
            plan,
            arms,
            events: Vec::with_capacity(MAX_EVENTS),
            nan_published: 0,
            live,
        }
    }

    /// What plant `p` (frame order, arm `arm`) publishes at tick `k`: its
    /// encoders' reading of the true state `m`.
    pub(super) fn read(&mut self, p: usize, arm: u32, k: u64, m: &Measurement) -> Measurement {
        let mut out = *m;
        let q = crate::messages::unpack::<N>(&m.q);
        let dq = crate::messages::unpack::<N>(&m.dq);
        let (q, dq) = self.arms[p].sensor.read(k, &q, &dq);
        out.q = pack(&q);
        out.dq = pack(&dq);
        if self.plan.nan(arm, k) {
            out.q = [f64::NAN; MAX_DOF];
            self.nan_published += 1;
        }
        out
    }

    /// The newest command tick plant `p` may take at tick `k`: any after
    /// the last one taken.
    pub(super) fn wants_after(&self, p: usize) -> Option<u64> {
        self.arms[p].last_cmd
    }

    /// Counts how plant `p`'s command of tick `k` arrived.
    pub(super) fn took(&mut self, p: usize, k: u64, taken: Taken) {
        let a = &mut self.arms[p];
        match taken {
            Taken::Fresh(tick) => {
                let age = k.saturating_sub(1).saturating_sub(tick);
                if age == 0 || k == 0 {
                    a.stats.on_time += 1;
                } else {
                    a.stats.late += 1;
                    self.live[0].fetch_add(1, Ordering::Relaxed);
                    a.late_ages[(age as usize).min(LATE_AGES) - 1] += 1;
                }
                a.last_cmd = Some(tick);
            }
            Taken::Missing => {
                a.stats.missing += 1;
                self.live[1].fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    /// Counts what plant `p` (arm `arm`) did with its command at tick `k`.
    pub(super) fn applied(
        &mut self,
        p: usize,
        arm: u32,
        k: u64,
        safe_stop: bool,
        event: Option<WatchdogEvent>,
    ) {
        if let Some(ev) = event
            && self.events.len() < MAX_EVENTS
        {
            let event = match ev {
                WatchdogEvent::Tripped { .. } => "watchdog tripped: safe stop",
                WatchdogEvent::Resumed { .. } => "watchdog resumed: commands fresh again",
            };
            // Within the capacity reserved in `new`: no allocation.
            self.events.push(PlantEvent {
                tick: k,
                plant: arm,
                event,
            });
        }
        if safe_stop {
            self.arms[p].stats.safe_stop_ticks += 1;
            self.live[2].fetch_add(1, Ordering::Relaxed);
        }
    }

    /// The live counters.
    pub fn live(&self) -> &Live {
        &self.live
    }

    /// The report of the run; `rejected[p]`: plant p's rejected commands.
    pub fn report(self, rejected: &[u64]) -> HardwareReport {
        let commands = self
            .arms
            .into_iter()
            .zip(rejected.iter().copied().chain(std::iter::repeat(0)))
            .map(|(a, rejected)| {
                let mut c = a.stats;
                c.rejected = rejected;
                for (i, &n) in a.late_ages.iter().enumerate().filter(|(_, n)| **n > 0) {
                    c.late_by_age.insert(i as u64 + 1, n);
                }
                c
            })
            .collect();
        HardwareReport {
            commands,
            events: self.events,
            nan_published: self.nan_published,
        }
    }
}

/// Slots held back by a planned delay, per held entry.
const DELAYED: usize = 16;

/// The fault plan on the receiving side of one executor (one controller).
#[derive(Debug)]
pub(super) struct Faults {
    plan: FaultPlan,
    /// The receiving agent (0: the leader, which has no faulty inputs).
    to: u32,
    /// Per held entry: the sending agent (0: the leader), or `None` for a
    /// plant's sample (never faulty).
    from: Vec<Option<u32>>,
    /// Per held entry: slots held back, with the tick they are due.
    delayed: Vec<[Option<(u64, Slot)>; DELAYED]>,
    /// Per held entry: slots the plan dropped.
    pub(super) dropped: Vec<u64>,
}

/// What the plan does with one arriving slot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Fate {
    Deliver,
    Dropped,
    Delayed,
}

impl Faults {
    pub(super) fn new(plan: FaultPlan, to: u32, from: Vec<Option<u32>>) -> Self {
        let n = from.len();
        Self {
            plan,
            to,
            from,
            delayed: vec![[None; DELAYED]; n],
            dropped: vec![0; n],
        }
    }

    /// Decides the fate of slot `s` arriving for held entry `entry`.
    pub(super) fn arrive(&mut self, entry: usize, s: &Slot) -> Fate {
        let Some(from) = self.from[entry] else {
            return Fate::Deliver;
        };
        let t = s.tick;
        if self.plan.drops(from, self.to, t) || (from == 0 && self.plan.leader_lost(t)) {
            self.dropped[entry] += 1;
            return Fate::Dropped;
        }
        let by = self.plan.delay(from, self.to, t);
        if by == 0 {
            return Fate::Deliver;
        }
        let held = &mut self.delayed[entry];
        // The oldest held slot makes room if full.
        let at = held.iter().position(Option::is_none).unwrap_or_else(|| {
            held.iter()
                .enumerate()
                .min_by_key(|(_, d)| d.map_or(0, |(_, s)| s.tick))
                .map_or(0, |(i, _)| i)
        });
        held[at] = Some((t + by, *s));
        Fate::Delayed
    }

    /// The oldest held-back slot of `entry` due by receiver tick `now`.
    pub(super) fn due(&mut self, entry: usize, now: u64) -> Option<Slot> {
        let held = self.delayed.get_mut(entry)?;
        let (i, _) = held
            .iter()
            .enumerate()
            .filter_map(|(i, d)| d.map(|(due, s)| (i, (due, s))))
            .filter(|(_, (due, _))| *due <= now)
            .min_by_key(|(_, (_, s))| s.tick)?;
        held[i].take().map(|(_, s)| s)
    }
}
