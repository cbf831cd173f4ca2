//! A HIL controller process (`armada hil-child --role leader|agent/<i>`): it
//! follows the plant host's samples instead of a frame clock of its own.
//! It sleeps until just before the next sample is due, takes the newest
//! valid one, waits (bounded) for its neighbours' messages of that tick,
//! computes, and publishes its command, its state and (agents) its
//! estimator snapshot, all stamped with the sample's tick. Faults of the
//! plan are applied here: edge drops and delays on the receiving side, agent
//! stalls, leader loss.

use std::time::Duration;

use armada_agents::NeighbourSample;
use armada_runtime::Clock as _;
use armada_runtime::MonotonicClock;
use armada_runtime::bus::ipc::{IpcBus, IpcSubscriber};
use armada_runtime::bus::{BusError, Checked, Expect, Publish, Subscribe, Validate};
use serde::Serialize;

use super::child::{ChildRecord, EdgeAge, Link, MISSING_AGE, Writer};
use super::fault::FaultPlan;
use crate::messages::{EstimatorSnapshot, LeaderState, Measurement, NeighbourState, pack};
use crate::record::Record;
use crate::scenario::Scenario;
use crate::system::System;

/// How long after its sample a controller waits for its neighbours' messages.
pub const INPUT_BUDGET: Duration = Duration::from_micros(600);

/// A subscriber with the fault plan's drops and delays of edge `from → to`
/// applied on the receiving side; `now` is the receiver's current tick.
#[derive(Debug)]
pub struct Faulty<'p, T, S> {
    inner: S,
    plan: &'p FaultPlan,
    from: u32,
    to: u32,
    /// The receiver's tick (set before each wait).
    pub now: u64,
    delayed: [Option<T>; 16],
    /// Messages the plan dropped.
    pub dropped: u64,
}

impl<'p, T: Copy + Validate, S> Faulty<'p, T, S> {
    pub fn new(inner: S, plan: &'p FaultPlan, from: u32, to: u32) -> Self {
        Self {
            inner,
            plan,
            from,
            to,
            now: 0,
            delayed: [None; 16],
            dropped: 0,
        }
    }
}

impl<T, S> Subscribe<T> for Faulty<'_, T, S>
where
    T: armada_runtime::bus::Message + Validate,
    S: Subscribe<T>,
{
    fn try_recv(&mut self) -> Result<Option<T>, BusError> {
        // A delayed message whose time has come goes first (oldest tick first).
        let due = self
            .delayed
            .iter()
            .enumerate()
            .filter_map(|(i, m)| m.map(|m| (i, m)))
            .filter(|(_, m)| m.tick() + self.plan.delay(self.from, self.to, m.tick()) <= self.now)
            .min_by_key(|(_, m)| m.tick());
        if let Some((i, m)) = due {
            self.delayed[i] = None;
            return Ok(Some(m));
        }
        while let Some(m) = self.inner.try_recv()? {
            let tick = m.tick();
            if self.plan.drops(self.from, self.to, tick) {
                self.dropped += 1;
                continue;
            }
            if self.plan.delay(self.from, self.to, tick) == 0 {
                return Ok(Some(m));
            }
            // Held back; the oldest held message makes room if full.
            let slot = match self.delayed.iter().position(Option::is_none) {
                Some(i) => i,
                None => self
                    .delayed
                    .iter()
                    .enumerate()
                    .min_by_key(|(_, m)| m.map_or(0, |m| m.tick()))
                    .map_or(0, |(i, _)| i),
            };
            self.delayed[slot] = Some(m);
        }
        Ok(None)
    }
}

type In<'p, T> = Checked<T, Faulty<'p, T, IpcSubscriber<T>>>;

/// Per-stream rejections and drops, for the supervisor.
#[derive(Debug, Default, Clone, Serialize)]
pub struct StreamStats {
    pub stream: String,
    pub non_finite: u64,
    pub wrong_dof: u64,
    pub wrong_sender: u64,
    pub stale_tick: u64,
    pub repeated_tick: u64,
    pub missing: u64,
    /// Dropped by the fault plan.
    pub dropped: u64,
}

fn stats<T, S>(stream: String, c: &Checked<T, Faulty<'_, T, S>>) -> StreamStats
where
    T: armada_runtime::bus::Message + Validate,
    S: Subscribe<T>,
{
    let inner = c.inner();
    let v = c.counts();
    StreamStats {
        stream,
        non_finite: v.non_finite,
        wrong_dof: v.wrong_dof,
        wrong_sender: v.wrong_sender,
        stale_tick: v.stale_tick,
        repeated_tick: v.repeated_tick,
        missing: v.missing,
        dropped: inner.dropped,
    }
}

/// What a controller process hands its supervisor (`hil/<role>.<gen>.json`).
#[derive(Debug, Default, Clone, Serialize)]
pub struct ControllerOutcome {
    pub role: String,
    pub generation: u32,
    /// Ticks computed.
    pub computed: u64,
    /// Samples that never came, or came after the next one.
    pub samples_skipped: u64,
    /// Ticks not computed because the plan stalled this agent.
    pub stalled_ticks: u64,
    /// Ticks whose leader state was withheld by the plan (leader only).
    pub leader_withheld: u64,
    /// Resumed from an estimator snapshot of this tick.
    pub restored_from: Option<u64>,
    pub streams: Vec<StreamStats>,
}

/// Waits for the next valid sample after `last` (sleeping until shortly
/// before it is due); `None` when the run is over.
struct Follower<'a> {
    clock: MonotonicClock,
    period: u64,
    offset: u64,
    link: &'a Link,
    ticks: u64,
    last: Option<u64>,
    last_arrival: Option<u64>,
    skipped: u64,
}

impl<'a> Follower<'a> {
    /// Follows the samples of a run whose tick 0 is at `t0` (CLOCK_MONOTONIC
    /// ns); the plant host's ticks are due `offset` + j·`period` after it.
    fn new(t0: u64, period: u64, offset: u64, link: &'a Link, ticks: u64) -> Self {
        Self {
            clock: MonotonicClock::with_epoch(t0, Duration::from_micros(20)),
            period,
            offset,
            link,
            ticks,
            last: None,
            last_arrival: None,
            skipped: 0,
        }
    }

    /// The plant host's tick due now by the run's clock.
    fn clock_tick(&self) -> u64 {
        self.clock.now().saturating_sub(self.offset) / self.period.max(1)
    }

    fn next(
        &mut self,
        meas: &mut Checked<Measurement, IpcSubscriber<Measurement>>,
        me: u32,
        dof: u32,
    ) -> Result<Option<Measurement>, BusError> {
        loop {
            let want = self.last.map_or(0, |t| t + 1);
            if want >= self.ticks || self.link.stopped(want) {
                return Ok(None);
            }
            let due = self
                .last_arrival
                .map_or(self.offset + want * self.period, |a| a + self.period);
            self.clock.sleep_until(due.saturating_sub(100_000));
            let until = due + self.period;
            let got = meas.wait(&Expect::new(me, want).with_dof(dof), until, &self.clock)?;
            let Some(r) = got.filter(|r| r.fresh) else {
                // Nothing valid in a period (or a rejected sample): look again,
                // from the plant's schedule rather than a stale arrival.
                self.last_arrival = None;
                if let Some(r) = meas.last_good()
                    && r.tick >= want
                {
                    self.last = Some(r.tick);
                }
                // Without samples (the plant host may be gone) the run's
                // clock says when a STOP applies.
                if self.link.stopped(self.clock_tick()) {
                    return Ok(None);
                }
                continue;
            };
            let mut m = r.value;
            // After a stall several samples may wait: the newest counts.
            while let Some(n) = meas.recv(&Expect::new(me, m.tick + 1).with_dof(dof))? {
                if !n.fresh {
                    break;
                }
                m = n.value;
            }
            if m.tick > want {
                self.skipped += m.tick - want;
            }
            self.last = Some(m.tick);
            self.last_arrival = Some(self.clock.now());
            return Ok(Some(m));
        }
    }
}

/// Runs the leader or agent `role` until the run ends.
#[allow(clippy::too_many_arguments)]
pub fn run<const N: usize>(
    s: &Scenario,
    plan: &FaultPlan,
    role: &str,
    generation: u32,
    restore: Option<&EstimatorSnapshot>,
    bus: &IpcBus,
    link: &Link,
    writer: &Writer,
    ticks: u64,
) -> Result<ControllerOutcome, String> {
    let system = System::<N>::new(s).map_err(|e| e.to_string())?;
    let dof = N as u32;
    let e = |e: BusError| e.to_string();
    let mut out = ControllerOutcome {
        role: role.to_owned(),
        generation,
        ..Default::default()
    };
    let period = (s.period * 1e9).round() as u64;
    let offset = (s.hil.clock_offset_ms * 1e6).round() as u64;
    if role == "leader" || role == "leader/0" {
        let mut meas = Checked::new(
            bus.subscriber::<Measurement>("plant/0/measurement")
                .map_err(e)?,
        );
        let mut state = bus.publisher::<LeaderState>("leader/0/state").map_err(e)?;
        let mut cmd = bus.publisher("leader/0/command").map_err(e)?;
        let t0 = link.ready().ok_or("no START from the supervisor")?;
        let mut f = Follower::new(t0, period, offset, link, ticks);
        while let Some(m) = f.next(&mut meas, 0, dof).map_err(e)? {
            let (st, c) = system.leader.step(&m);
            cmd.publish(&c.sent_now()).map_err(e)?;
            if plan.leader_lost(m.tick) {
                out.leader_withheld += 1;
            } else {
                state.publish(&st.sent_now()).map_err(e)?;
            }
            out.computed += 1;
        }
        out.samples_skipped = f.skipped;
        let c = meas.counts();
        out.streams.push(StreamStats {
            stream: "leader/0 <- plant/0".into(),
            non_finite: c.non_finite,
            wrong_dof: c.wrong_dof,
            missing: c.missing,
            ..Default::default()
        });
        return Ok(out);
    }
    let me: u32 = role
        .strip_prefix("agent/")
        .and_then(|i| i.parse().ok())
        .filter(|i| (1..=system.agents.len() as u32).contains(i))
        .ok_or_else(|| format!("unknown role {role:?}"))?;
    let mut task = system.agents[me as usize - 1].clone();
    if let Some(snap) = restore {
        snap.validate(&Expect::new(me, 0).with_dof(dof))
            .map_err(|v| format!("estimator snapshot for agent {me}: {v}"))?;
        if snap.sender != me {
            return Err(format!(
                "estimator snapshot is agent {}'s, not {me}'s",
                snap.sender
            ));
        }
        task.resume_from(snap.tick, snap.state::<N>());
        out.restored_from = Some(snap.tick);
    }
    let mut meas = Checked::new(
        bus.subscriber::<Measurement>(&format!("plant/{me}/measurement"))
            .map_err(e)?,
    );
    let mut leader: Option<In<'_, LeaderState>> = if task.pinned() {
        Some(Checked::new(Faulty::new(
            bus.subscriber("leader/0/state").map_err(e)?,
            plan,
            0,
            me,
        )))
    } else {
        None
    };
    let mut neighbours: Vec<(u32, In<'_, NeighbourState>)> = Vec::new();
    for &j in task.neighbours() {
        neighbours.push((
            j,
            Checked::new(Faulty::new(
                bus.subscriber(&format!("agent/{j}/state")).map_err(e)?,
                plan,
                j,
                me,
            )),
        ));
    }
    let mut inputs = vec![NeighbourState::default(); neighbours.len()];
    let mut cmd = bus.publisher(&format!("agent/{me}/command")).map_err(e)?;
    let mut state = bus.publisher(&format!("agent/{me}/state")).map_err(e)?;
    let mut snapshot = bus
        .publisher::<EstimatorSnapshot>(&format!("agent/{me}/estimator"))
        .map_err(e)?;
    let t0 = link.ready().ok_or("no START from the supervisor")?;
    let mut f = Follower::new(t0, period, offset, link, ticks);
    let budget = INPUT_BUDGET.as_nanos() as u64;
    let mut seen = None;
    while let Some(m) = f.next(&mut meas, me, dof).map_err(e)? {
        let k = m.tick;
        // A stall due at a sample this agent skipped (the host stalled it)
        // starts at the next sample it takes.
        let from = seen.map_or(k, |t: u64| t + 1);
        seen = Some(k);
        if let Some(d) = (from..=k).find_map(|t| plan.stall_starting(me, t)) {
            // The agent really does not run: its samples pile up and pass.
            out.stalled_ticks += d.as_millis() as u64;
            std::thread::sleep(d);
            continue;
        }
        let until = f.clock.now() + budget;
        let need = NeighbourSample::<N>::needed_tick(task.exchange(), k);
        let age = |used: Option<u64>| match (used, need) {
            (Some(t), Some(n)) => u32::try_from(n.saturating_sub(t)).unwrap_or(MISSING_AGE - 1),
            (None, Some(_)) => MISSING_AGE,
            (_, None) => 0,
        };
        // An input older than the bound (or never received) freezes adaptation.
        let mut stale = false;
        let mut lead = None;
        if let Some(sub) = leader.as_mut() {
            let mut used = None;
            if let Some(t) = need {
                sub.inner_mut().now = k;
                let r = sub
                    .wait_exact(&Expect::new(0, t).with_dof(dof), until, &f.clock)
                    .map_err(e)?;
                lead = r.or(sub.last_good().copied());
                used = lead.map(|l| l.tick);
            }
            let age = age(used);
            stale |= u64::from(age) > system.stale_input_ticks;
            writer.tx.try_send(ChildRecord::Edge(EdgeAge {
                tick: k,
                from: 0,
                to: me,
                age,
            }));
        }
        for ((j, sub), slot) in neighbours.iter_mut().zip(inputs.iter_mut()) {
            let mut used = None;
            if let Some(t) = need {
                sub.inner_mut().now = k;
                let r = sub
                    .wait_exact(&Expect::new(*j, t).with_dof(dof), until, &f.clock)
                    .map_err(e)?;
                if let Some(v) = r.or(sub.last_good().copied()) {
                    *slot = v;
                    used = Some(v.tick);
                }
            }
            let age = age(used);
            stale |= u64::from(age) > system.stale_input_ticks;
            writer.tx.try_send(ChildRecord::Edge(EdgeAge {
                tick: k,
                from: *j,
                to: me,
                age,
            }));
        }
        let (c, st, o) = task.step(&m, lead.as_ref(), &inputs, !stale);
        cmd.publish(&c.sent_now()).map_err(e)?;
        state.publish(&st.sent_now()).map_err(e)?;
        let snap = EstimatorSnapshot::capture(k, me, task.controller().estimator().state());
        snapshot.publish(&snap.sent_now()).map_err(e)?;
        writer.tx.try_send(ChildRecord::Row(Record::Agent {
            tick: k,
            agent: me,
            tau_c: pack(&o.tau_c),
            theta: pack(&o.theta),
            e_a: pack(&o.e_a),
            frozen: stale,
        }));
        out.computed += 1;
    }
    out.samples_skipped = f.skipped;
    let c = meas.counts();
    out.streams.push(StreamStats {
        stream: format!("agent/{me} <- plant/{me}"),
        non_finite: c.non_finite,
        wrong_dof: c.wrong_dof,
        wrong_sender: c.wrong_sender,
        stale_tick: c.stale_tick,
        repeated_tick: c.repeated_tick,
        missing: c.missing,
        dropped: 0,
    });
    if let Some(l) = &leader {
        out.streams
            .push(stats(format!("agent/{me} <- leader/0"), l));
    }
    for (j, sub) in &neighbours {
        out.streams
            .push(stats(format!("agent/{me} <- agent/{j}"), sub));
    }
    Ok(out)
}
