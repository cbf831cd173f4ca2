//! The plant's safety layer, one implementation for `sim`, `run` and `hil`:
//! the command watchdog ([`Watchdog`]), the damped, gravity-compensated
//! safe stop ([`safe_stop_torque`]), the actuator's per-joint slew and
//! torque limits ([`Actuator`]), and the bound on how long a safe stop may
//! last ([`SafetySpec::max_safe_stop_ms`]). [`PlantGuard`] combines them:
//! every plant of every mode turns the command it holds into the torque it
//! applies through it, so a run that loses its commands stops its arms the
//! same way whether the arms are simulated in lockstep, in real time, or on
//! a hardware-in-the-loop plant host.
//!
//! Everything here is `Copy` and allocation-free per tick.

use armada_plant::ArmModel;
use armada_plant::math::{MAX_DOF, Vector};
use serde::Serialize;

use crate::scenario::ScenarioError;

/// What the watchdog does after a trip.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ResumePolicy {
    /// Stay in safe stop until the run ends (`resume = "latch"`).
    Latch,
    /// Resume after this many consecutive fresh commands (`resume = "fresh"`).
    Fresh(u32),
}

/// The validated `[safety]` scenario section (every field defaulted).
#[derive(Debug, Clone, PartialEq)]
pub struct SafetySpec {
    /// No fresh command for this long (ms, > 0) trips the safe stop.
    pub watchdog_ms: f64,
    /// Whether and when a tripped watchdog resumes.
    pub resume: ResumePolicy,
    /// Safe-stop viscous damping per joint, N·m·s/rad (> 0).
    pub safe_stop_damping: Vec<f64>,
    /// Actuator torque limit per joint, |τ_j| ≤ limit_j (N·m, > 0); `None` = unlimited.
    pub torque_limit: Option<Vec<f64>>,
    /// Torque slew-rate limit per joint, N·m/s (> 0); `None` = unlimited.
    pub slew_rate: Option<Vec<f64>>,
    /// A safe stop lasting longer than this (ms, > 0) ends the run with an error.
    pub max_safe_stop_ms: f64,
    /// An agent input older than this many ticks (>= 1) freezes adaptation.
    pub stale_input_ticks: u64,
    /// An agent input older than this (ms) withholds the agent's command, so
    /// that its plant's watchdog stops the arm; `None` = never.
    pub input_loss_ms: Option<f64>,
    /// Bounds of single input edges (`[[safety.edges]]`), overriding the
    /// two above for that input.
    pub edges: Vec<EdgeBounds>,
}

/// The staleness bounds of one input edge: agent `to`'s input from `from`
/// (0: the leader).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EdgeBounds {
    pub from: u32,
    pub to: u32,
    pub stale_input_ticks: u64,
    pub input_loss_ms: Option<f64>,
}

impl SafetySpec {
    /// Default `watchdog_ms`.
    pub const DEFAULT_WATCHDOG_MS: f64 = 20.0;
    /// Default `resume_after` (with the default `resume = "fresh"`).
    pub const DEFAULT_RESUME_AFTER: u32 = 10;
    /// Default `safe_stop_damping`, N·m·s/rad on every joint.
    pub const DEFAULT_SAFE_STOP_DAMPING: f64 = 5.0;
    /// Default `max_safe_stop_ms`.
    pub const DEFAULT_MAX_SAFE_STOP_MS: f64 = 1000.0;
    /// Default `stale_input_ticks`.
    pub const DEFAULT_STALE_INPUT_TICKS: u64 = 10;

    /// The section as if absent, for an arm with `dof` joints.
    pub fn defaults(dof: usize) -> Self {
        Self {
            watchdog_ms: Self::DEFAULT_WATCHDOG_MS,
            resume: ResumePolicy::Fresh(Self::DEFAULT_RESUME_AFTER),
            safe_stop_damping: vec![Self::DEFAULT_SAFE_STOP_DAMPING; dof],
            torque_limit: None,
            slew_rate: None,
            max_safe_stop_ms: Self::DEFAULT_MAX_SAFE_STOP_MS,
            stale_input_ticks: Self::DEFAULT_STALE_INPUT_TICKS,
            input_loss_ms: None,
            edges: Vec::new(),
        }
    }

    /// Watchdog length in ticks: ⌈watchdog_ms / T⌉ (at least 1) for period `period_s`.
    pub fn watchdog_ticks(&self, period_s: f64) -> u64 {
        ms_to_ticks(self.watchdog_ms, period_s)
    }

    /// Input age in ticks beyond which an agent withholds its command:
    /// ⌈input_loss_ms / T⌉ (at least 1); `u64::MAX` when not set.
    pub fn input_loss_ticks(&self, period_s: f64) -> u64 {
        self.input_loss_ms
            .map_or(u64::MAX, |ms| ms_to_ticks(ms, period_s))
    }

    /// The bounds of agent `to`'s input from `from` (0: the leader), in
    /// ticks: (age beyond which adaptation freezes, age beyond which the
    /// command is withheld, `u64::MAX` for never).
    pub fn edge_ticks(&self, from: u32, to: u32, period_s: f64) -> (u64, u64) {
        match self.edges.iter().find(|e| e.from == from && e.to == to) {
            Some(e) => (
                e.stale_input_ticks,
                e.input_loss_ms
                    .or(self.input_loss_ms)
                    .map_or(u64::MAX, |ms| ms_to_ticks(ms, period_s)),
            ),
            None => (self.stale_input_ticks, self.input_loss_ticks(period_s)),
        }
    }

    /// Longest allowed safe stop in ticks: ⌈max_safe_stop_ms / T⌉ (at least 1).
    pub fn max_safe_stop_ticks(&self, period_s: f64) -> u64 {
        ms_to_ticks(self.max_safe_stop_ms, period_s)
    }
}

/// Whether agent `to` of `graph` reads an input from `from` (0: the
/// leader): the field at fault (`"to"` or `"from"`) and why, if not.
pub fn check_edge(
    graph: &armada_agents::Graph,
    from: u32,
    to: u32,
) -> Result<(), (&'static str, String)> {
    let n = graph.agents() as u32;
    if to == 0 || to > n {
        return Err((
            "to",
            format!("agent {to} does not exist (agents are 1..={n})"),
        ));
    }
    let listens = if from == 0 {
        graph.pinning(to as usize - 1) > 0.0
    } else {
        graph
            .in_neighbours(to as usize - 1)
            .iter()
            .any(|&(j, _)| j as u32 + 1 == from)
    };
    if listens {
        return Ok(());
    }
    let source = if from == 0 {
        "the leader".to_owned()
    } else {
        format!("agent {from}")
    };
    Err(("from", format!("agent {to} does not listen to {source}")))
}

/// Whether an input-loss bound of `ms` can go with the staleness bound
/// `stale` ticks (named `stale_key`) at period `period_s`: it must be
/// finite and positive, cover more ticks than `stale` (adaptation freezes
/// before the command is withheld) and no more than an input age counts.
pub fn check_loss_bound(ms: f64, stale: u64, period_s: f64, stale_key: &str) -> Result<(), String> {
    if !(ms.is_finite() && ms > 0.0) {
        return Err(format!("must be finite and > 0, got {ms}"));
    }
    let ticks = ms_to_ticks(ms, period_s);
    if ticks <= stale {
        return Err(format!(
            "{ms} ms is {ticks} ticks, not more than {stale_key} ({stale}): adaptation \
             must freeze before the command is withheld"
        ));
    }
    if ticks > u64::from(crate::record::AGE_MAX) {
        return Err(format!(
            "{ms} ms is {ticks} ticks, more than the {} an input age can count",
            crate::record::AGE_MAX
        ));
    }
    Ok(())
}

/// ⌈ms / T⌉ (at least 1), where a ratio that is an integer up to rounding
/// error (0.3 ms / 0.1 ms) is that integer.
fn ms_to_ticks(ms: f64, period_s: f64) -> u64 {
    let ratio = ms / (period_s * 1e3);
    let nearest = ratio.round();
    let ticks = if (ratio - nearest).abs() <= 1e-9 * nearest.max(1.0) {
        nearest
    } else {
        ratio.ceil()
    };
    (ticks as u64).max(1)
}

fn joint_vector<const N: usize>(field: &str, v: &[f64]) -> Result<Vector<N>, ScenarioError> {
    if v.len() != N {
        return Err(ScenarioError::field(
            field,
            format!("has {} entries, built for dof = {N}", v.len()),
        ));
    }
    Ok(Vector::<N>::from_column_slice(v))
}

/// What the safety layer did to one tick's torque, as record flags: bit 0
/// safe stop, bit 1 + j joint j torque-saturated, bit 1 + MAX_DOF + j joint
/// j slew-limited, bits 16..30 how many ticks older than the tick the
/// command taken is (emulated hardware takes the previous tick's), bit 30
/// the tick's command came in time, bit 31 the command refused as not
/// finite.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PlantFlags(pub u32);

impl PlantFlags {
    const SAFE_STOP: u32 = 1;
    const LAG_SHIFT: u32 = 16;
    const LAG_MAX: u32 = (1 << 14) - 1;
    const FRESH: u32 = 1 << 30;
    const REFUSED: u32 = 1 << 31;

    /// The same flags, saying that the command taken is `lag` ticks older
    /// than the tick (at most 16 383).
    #[inline]
    pub fn with_command_lag(self, lag: u64) -> Self {
        let lag = lag.min(u64::from(Self::LAG_MAX)) as u32;
        Self((self.0 & !(Self::LAG_MAX << Self::LAG_SHIFT)) | (lag << Self::LAG_SHIFT))
    }

    /// How many ticks older than the tick the command taken is.
    pub fn command_lag(self) -> u64 {
        u64::from((self.0 >> Self::LAG_SHIFT) & Self::LAG_MAX)
    }

    /// The flags of a tick whose command came in time and passed untouched.
    pub fn fresh_command() -> Self {
        Self(Self::FRESH)
    }

    /// The flags of a tick without a command in time.
    pub fn no_command() -> Self {
        Self(0)
    }

    /// The tick's own command came in time (else the last one was held).
    pub fn fresh(self) -> bool {
        self.0 & Self::FRESH != 0
    }

    /// The arm was in safe stop over the tick.
    pub fn safe_stop(self) -> bool {
        self.0 & Self::SAFE_STOP != 0
    }

    /// Whether any flag the [`SafetyTally`] counts is set: safe stop,
    /// refused, saturated or slew-limited.
    #[inline]
    pub fn counted(self) -> bool {
        const JOINT_FLAGS: u32 = (1 << (1 + 2 * MAX_DOF)) - 1;
        self.0 & (JOINT_FLAGS | Self::REFUSED) != 0
    }

    /// The tick's command had a non-finite torque and was not applied.
    pub fn refused(self) -> bool {
        self.0 & Self::REFUSED != 0
    }

    /// Joint `j`'s torque was clamped to its limit.
    pub fn saturated(self, j: usize) -> bool {
        self.0 & (1 << Self::saturated_bit(j)) != 0
    }

    /// Joint `j`'s torque step was cut to its slew rate.
    pub fn slew_limited(self, j: usize) -> bool {
        self.0 & (1 << Self::slew_bit(j)) != 0
    }

    /// The bit of [`PlantFlags::saturated`] for joint `j`.
    const fn saturated_bit(j: usize) -> u32 {
        1 + j as u32
    }

    /// The bit of [`PlantFlags::slew_limited`] for joint `j`.
    const fn slew_bit(j: usize) -> u32 {
        (1 + MAX_DOF + j) as u32
    }
}

/// An actuator with per-joint limits: first the slew rate
/// |τ_k − τ_{k−1}| ≤ slew·T, then the torque |τ_k| ≤ limit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Actuator<const N: usize> {
    slew_rate: Option<Vector<N>>,
    torque_limit: Option<Vector<N>>,
    previous: Option<Vector<N>>,
}

impl<const N: usize> Actuator<N> {
    /// An actuator with slew-rate limits (N·m/s) and torque limits (N·m)
    /// per joint, or none (unlimited).
    pub fn new(slew_rate: Option<Vector<N>>, torque_limit: Option<Vector<N>>) -> Self {
        Self {
            slew_rate,
            torque_limit,
            previous: None,
        }
    }

    /// The actuator `spec` describes; fails unless its lists have `N` entries.
    pub fn from_spec(spec: &SafetySpec) -> Result<Self, ScenarioError> {
        let vector = |field: &str, v: &Option<Vec<f64>>| {
            v.as_deref().map(|v| joint_vector(field, v)).transpose()
        };
        Ok(Self::new(
            vector("safety.slew_rate", &spec.slew_rate)?,
            vector("safety.torque_limit", &spec.torque_limit)?,
        ))
    }

    /// The last torque output (finite components only are remembered), if any.
    pub fn previous(&self) -> Option<&Vector<N>> {
        self.previous.as_ref()
    }

    /// Forgets the previous torque: the next call is not slew-limited.
    pub fn reset(&mut self) {
        self.previous = None;
    }

    /// Limits `tau` (N·m) for a tick of `period_s` and says which joints it
    /// cut; the first call is not slew-limited, NaN components pass through
    /// unchanged, and a joint keeps its last finite torque.
    #[inline]
    pub fn limit(&mut self, tau: &Vector<N>, period_s: f64) -> (Vector<N>, PlantFlags) {
        let mut flags = PlantFlags::default();
        let mut out = *tau;
        // Branch-free per joint (max/min rather than clamp: never panics, a
        // NaN bound is ignored); a joint whose torque is NaN, or whose
        // previous torque is not finite, is not slew-limited.
        if let (Some(slew), Some(prev)) = (&self.slew_rate, &self.previous) {
            for j in 0..N {
                let (t, p) = (out[j], prev[j]);
                let d = slew[j] * period_s;
                let cut = t.max(p - d).min(p + d);
                let applies = !t.is_nan() && p.is_finite();
                flags.0 |= u32::from(applies && cut != t) << PlantFlags::slew_bit(j);
                out[j] = if applies { cut } else { t };
            }
        }
        if let Some(limit) = &self.torque_limit {
            for j in 0..N {
                let t = out[j];
                let cut = t.max(-limit[j]).min(limit[j]);
                flags.0 |= u32::from(cut != t && !t.is_nan()) << PlantFlags::saturated_bit(j);
                out[j] = cut;
            }
        }
        let next = match &self.previous {
            Some(prev) => out.zip_map(prev, |o, p| if o.is_finite() { o } else { p }),
            None => out,
        };
        self.previous = Some(next);
        (out, flags)
    }
}

/// A watchdog state change, with the tick it happened in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WatchdogEvent {
    /// `watchdog_ticks` consecutive ticks passed without a fresh command.
    Tripped {
        /// The tick that completed the silence.
        tick: u64,
    },
    /// Enough consecutive fresh commands arrived under [`ResumePolicy::Fresh`].
    Resumed {
        /// The tick of the last fresh command needed.
        tick: u64,
    },
}

/// The command watchdog: trips into safe stop after a silence, resumes per policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Watchdog {
    watchdog_ticks: u64,
    policy: ResumePolicy,
    silent: u64,
    fresh_run: u32,
    tripped: bool,
}

impl Watchdog {
    /// Trips after `watchdog_ticks` (0 acts as 1) ticks without a fresh command.
    pub fn new(watchdog_ticks: u64, policy: ResumePolicy) -> Self {
        Self {
            watchdog_ticks: watchdog_ticks.max(1),
            policy,
            silent: 0,
            fresh_run: 0,
            tripped: false,
        }
    }

    /// The silence, in ticks, that trips it.
    pub fn watchdog_ticks(&self) -> u64 {
        self.watchdog_ticks
    }

    /// The resume policy.
    pub fn policy(&self) -> ResumePolicy {
        self.policy
    }

    /// True while tripped: the plant applies [`safe_stop_torque`] in this tick.
    pub fn safe_stop(&self) -> bool {
        self.tripped
    }

    /// Records whether `tick` had a fresh command; returns a state change, if any.
    pub fn observe(&mut self, tick: u64, fresh: bool) -> Option<WatchdogEvent> {
        if !self.tripped {
            if fresh {
                self.silent = 0;
                return None;
            }
            self.silent = self.silent.saturating_add(1);
            if self.silent < self.watchdog_ticks {
                return None;
            }
            self.tripped = true;
            self.fresh_run = 0;
            return Some(WatchdogEvent::Tripped { tick });
        }
        let ResumePolicy::Fresh(needed) = self.policy else {
            return None;
        };
        if !fresh {
            self.fresh_run = 0;
            return None;
        }
        self.fresh_run = self.fresh_run.saturating_add(1);
        if self.fresh_run < needed {
            return None;
        }
        self.tripped = false;
        self.silent = 0;
        self.fresh_run = 0;
        Some(WatchdogEvent::Resumed { tick })
    }
}

/// Damped hold with gravity compensation: τ = G(q) − damping ⊙ q̇ (N·m).
pub fn safe_stop_torque<const N: usize>(
    model: &ArmModel<N>,
    q: &Vector<N>,
    dq: &Vector<N>,
    damping: &Vector<N>,
) -> Vector<N> {
    model.dynamics(q, dq).gravity - damping.component_mul(dq)
}

/// One tick's torque as the safety layer lets it through.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Guarded<const N: usize> {
    /// The torque to hold over the tick, N·m.
    pub tau: Vector<N>,
    pub flags: PlantFlags,
    /// A watchdog trip or resume in this tick.
    pub event: Option<WatchdogEvent>,
}

/// The safety layer of one plant: watchdog, safe stop, actuator limits and
/// the safe-stop bound, stepped once per tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantGuard<const N: usize> {
    watchdog: Watchdog,
    actuator: Actuator<N>,
    damping: Vector<N>,
    max_safe_stop_ticks: u64,
    /// Consecutive ticks in safe stop up to now.
    stopped_for: u64,
    /// The last command with every torque finite (zero before the first).
    last_good: Vector<N>,
    /// The last tick whose command was refused as not finite.
    last_refused: Option<u64>,
}

impl<const N: usize> PlantGuard<N> {
    /// The guard `spec` describes for period `period_s`.
    pub fn new(spec: &SafetySpec, period_s: f64) -> Result<Self, ScenarioError> {
        Ok(Self {
            watchdog: Watchdog::new(spec.watchdog_ticks(period_s), spec.resume),
            actuator: Actuator::from_spec(spec)?,
            damping: joint_vector("safety.safe_stop_damping", &spec.safe_stop_damping)?,
            max_safe_stop_ticks: spec.max_safe_stop_ticks(period_s),
            stopped_for: 0,
            last_good: Vector::<N>::zeros(),
            last_refused: None,
        })
    }

    /// The torque for tick `tick`: the held command `commanded` — or, while
    /// the watchdog (told whether this tick's command was `fresh`) is
    /// tripped, the safe stop at the arm's state (q, q̇) — through the
    /// actuator's limits. A command with a non-finite torque is refused:
    /// the last good one is held and the tick counts as without a command.
    pub fn apply(
        &mut self,
        tick: u64,
        fresh: bool,
        commanded: &Vector<N>,
        model: &ArmModel<N>,
        (q, dq): (&Vector<N>, &Vector<N>),
        period_s: f64,
    ) -> Guarded<N> {
        let finite = commanded.iter().all(|x| x.is_finite());
        if finite {
            self.last_good = *commanded;
        } else {
            self.last_refused = Some(tick);
        }
        let event = self.watchdog.observe(tick, fresh && finite);
        let stop = self.watchdog.safe_stop();
        let wanted = if stop {
            self.stopped_for += 1;
            safe_stop_torque(model, q, dq, &self.damping)
        } else {
            self.stopped_for = 0;
            self.last_good
        };
        let (tau, mut flags) = self.actuator.limit(&wanted, period_s);
        if stop {
            flags.0 |= PlantFlags::SAFE_STOP;
        }
        if !finite {
            flags.0 |= PlantFlags::REFUSED;
        }
        if fresh {
            flags.0 |= PlantFlags::FRESH;
        }
        Guarded { tau, flags, event }
    }

    /// The same guard started afresh in safe stop: a plant whose host died
    /// and started again. Its drive held the arm while the host was gone
    /// (the watchdog tripped, no previous torque, nothing refused), and it
    /// leaves the stop by its resume rule, as after any other silence.
    pub fn restarted(&self) -> Self {
        let mut watchdog = Watchdog::new(self.watchdog.watchdog_ticks, self.watchdog.policy);
        watchdog.tripped = true;
        let mut actuator = self.actuator;
        actuator.reset();
        Self {
            watchdog,
            actuator,
            damping: self.damping,
            max_safe_stop_ticks: self.max_safe_stop_ticks,
            stopped_for: 0,
            last_good: Vector::<N>::zeros(),
            last_refused: None,
        }
    }

    /// Whether the current safe stop has lasted longer than allowed; its
    /// length in ticks if so.
    pub fn safe_stop_exceeded(&self) -> Option<u64> {
        (self.stopped_for > self.max_safe_stop_ticks).then_some(self.stopped_for)
    }

    /// The last tick whose command was refused as not finite.
    pub fn last_refused(&self) -> Option<u64> {
        self.last_refused
    }

    /// The longest safe stop allowed, ticks.
    pub fn max_safe_stop_ticks(&self) -> u64 {
        self.max_safe_stop_ticks
    }

    pub fn watchdog(&self) -> &Watchdog {
        &self.watchdog
    }
}

/// One plant's safety figures over a run (`summary.json`).
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct PlantSafety {
    /// Arm index (0 = the leader's).
    pub arm: u32,
    pub safe_stop_ticks: u64,
    /// The longest continuous safe stop, ticks.
    pub longest_safe_stop_ticks: u64,
    /// Ticks each joint's torque was clamped to its limit.
    pub saturated_ticks: Vec<u64>,
    /// Ticks each joint's torque step was cut to its slew rate.
    pub slew_limited_ticks: Vec<u64>,
    /// Commands refused as not finite.
    pub refused_commands: u64,
}

/// One agent's adaptation figures over a run.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct AgentSafety {
    pub id: u32,
    /// Ticks adaptation was frozen on stale inputs.
    pub frozen_ticks: u64,
    /// Ticks its command was withheld on lost inputs.
    pub withheld_ticks: u64,
}

/// A change of safety state, for the run's timeline.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct SafetyEvent {
    pub tick: u64,
    /// `plant/<i>` or `agent/<i>`.
    pub task: String,
    pub event: &'static str,
}

/// The `safety` section of `summary.json`.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct SafetySummary {
    pub watchdog_ms: f64,
    pub max_safe_stop_ms: f64,
    pub torque_limit: Option<Vec<f64>>,
    pub slew_rate: Option<Vec<f64>>,
    pub stale_input_ticks: u64,
    /// `safety.input_loss_ms`, if set.
    pub input_loss_ms: Option<f64>,
    /// `[[safety.edges]]`: the edges bounded on their own.
    pub edges: Vec<EdgeBounds>,
    pub plants: Vec<PlantSafety>,
    pub agents: Vec<AgentSafety>,
    /// The first [`MAX_SAFETY_EVENTS`] changes, in tick order.
    pub events: Vec<SafetyEvent>,
    /// Changes past that many, counted only.
    pub events_dropped: u64,
}

/// Safety events kept in `summary.json`.
pub const MAX_SAFETY_EVENTS: usize = 1000;

/// Counts the safety flags of recorded rows (the recorder's thread, not a tick).
#[derive(Debug, Clone)]
pub struct SafetyTally {
    plants: Vec<PlantSafety>,
    agents: Vec<AgentSafety>,
    /// Current safe-stop run per plant, and frozen and withheld state per agent.
    stopped_for: Vec<u64>,
    frozen: Vec<bool>,
    withheld: Vec<bool>,
    events: Vec<SafetyEvent>,
    events_dropped: u64,
}

impl SafetyTally {
    pub fn new(s: &crate::scenario::Scenario) -> Self {
        let (agents, dof) = (s.agent_count(), s.dof);
        Self {
            plants: (0..=agents as u32)
                .map(|arm| PlantSafety {
                    arm,
                    saturated_ticks: vec![0; dof],
                    slew_limited_ticks: vec![0; dof],
                    ..Default::default()
                })
                .collect(),
            agents: (1..=agents as u32)
                .map(|id| AgentSafety {
                    id,
                    frozen_ticks: 0,
                    withheld_ticks: 0,
                })
                .collect(),
            stopped_for: vec![0; agents + 1],
            frozen: vec![false; agents],
            withheld: vec![false; agents],
            events: Vec::new(),
            events_dropped: 0,
        }
    }

    fn event(&mut self, tick: u64, task: String, event: &'static str) {
        if self.events.len() < MAX_SAFETY_EVENTS {
            self.events.push(SafetyEvent { tick, task, event });
        } else {
            self.events_dropped += 1;
        }
    }

    /// One row: each plant's flags, each agent's frozen and withheld state.
    pub fn add(&mut self, tick: u64, plants: &[PlantFlags], frozen: &[bool], withheld: &[bool]) {
        for (i, f) in plants.iter().enumerate().take(self.plants.len()) {
            // Nothing to count, no safe stop ending.
            if !f.counted() && self.stopped_for[i] == 0 {
                continue;
            }
            let p = &mut self.plants[i];
            for j in 0..p.saturated_ticks.len() {
                p.saturated_ticks[j] += u64::from(f.saturated(j));
                p.slew_limited_ticks[j] += u64::from(f.slew_limited(j));
            }
            p.refused_commands += u64::from(f.refused());
            let was = self.stopped_for[i];
            if f.safe_stop() {
                p.safe_stop_ticks += 1;
                self.stopped_for[i] += 1;
                p.longest_safe_stop_ticks = p.longest_safe_stop_ticks.max(self.stopped_for[i]);
                if was == 0 {
                    self.event(
                        tick,
                        format!("plant/{i}"),
                        "safe stop: commands stopped coming",
                    );
                }
            } else if was > 0 {
                self.stopped_for[i] = 0;
                self.event(
                    tick,
                    format!("plant/{i}"),
                    "safe stop ended: commands fresh again",
                );
            }
        }
        for (i, &f) in frozen.iter().enumerate().take(self.agents.len()) {
            self.agents[i].frozen_ticks += u64::from(f);
            if f != self.frozen[i] {
                self.frozen[i] = f;
                let what = if f {
                    "adaptation frozen: an input is older than safety.stale_input_ticks"
                } else {
                    "adaptation resumed, filters restarted"
                };
                self.event(tick, format!("agent/{}", i + 1), what);
            }
        }
        for (i, &w) in withheld.iter().enumerate().take(self.agents.len()) {
            self.agents[i].withheld_ticks += u64::from(w);
            if w != self.withheld[i] {
                self.withheld[i] = w;
                let what = if w {
                    "command withheld: an input is older than safety.input_loss_ms"
                } else {
                    "commanding again: every input within safety.input_loss_ms"
                };
                self.event(tick, format!("agent/{}", i + 1), what);
            }
        }
    }

    pub fn summary(&self, s: &crate::scenario::Scenario) -> SafetySummary {
        let spec = &s.safety;
        SafetySummary {
            watchdog_ms: spec.watchdog_ms,
            max_safe_stop_ms: spec.max_safe_stop_ms,
            torque_limit: spec.torque_limit.clone(),
            slew_rate: spec.slew_rate.clone(),
            stale_input_ticks: spec.stale_input_ticks,
            input_loss_ms: spec.input_loss_ms,
            edges: spec.edges.clone(),
            plants: self.plants.clone(),
            agents: self.agents.clone(),
            events: self.events.clone(),
            events_dropped: self.events_dropped,
        }
    }
}

#[cfg(test)]
mod tests {
    use armada_plant::{ArmState, Geometry, SimulatedArm};

    use super::*;
    use crate::scenario::{PAPER_TOML, Scenario};

    fn with_safety(table: &str) -> Result<Scenario, ScenarioError> {
        let paper = PAPER_TOML
            .split("[safety]")
            .next()
            .expect("split yields one part");
        Scenario::from_toml(&format!("{paper}\n[safety]\n{table}\n"))
    }

    fn spec(table: &str) -> SafetySpec {
        with_safety(table).unwrap().safety
    }

    #[test]
    fn absent_fields_take_their_defaults() {
        let d = spec("");
        assert_eq!(d, SafetySpec::defaults(2));
        assert_eq!(d.watchdog_ms, 20.0);
        assert_eq!(d.resume, ResumePolicy::Fresh(10));
        assert_eq!(d.safe_stop_damping, vec![5.0, 5.0]);
        assert_eq!((d.torque_limit.clone(), d.slew_rate.clone()), (None, None));
        assert_eq!(d.max_safe_stop_ms, 1000.0);
        assert_eq!(d.stale_input_ticks, 10);
        assert_eq!(d.watchdog_ticks(1e-3), 20);
        assert_eq!(d.max_safe_stop_ticks(1e-3), 1000);
    }

    #[test]
    fn the_embedded_paper_scenario_has_finite_limits() {
        let s = Scenario::paper().safety;
        let finite = |v: &Option<Vec<f64>>| {
            v.as_ref()
                .is_some_and(|v| v.len() == 2 && v.iter().all(|x| x.is_finite() && *x > 0.0))
        };
        assert!(finite(&s.torque_limit), "{:?}", s.torque_limit);
        assert!(finite(&s.slew_rate), "{:?}", s.slew_rate);
    }

    #[test]
    fn every_field_parses() {
        let s = spec(
            "watchdog_ms = 2.5\nresume = \"fresh\"\nresume_after = 3\n\
             safe_stop_damping = [4.0, 2.0]\ntorque_limit = [50.0, 20.0]\n\
             slew_rate = 500.0\nmax_safe_stop_ms = 250.0\nstale_input_ticks = 4",
        );
        assert_eq!(s.watchdog_ticks(1e-3), 3);
        assert_eq!(s.resume, ResumePolicy::Fresh(3));
        assert_eq!(s.safe_stop_damping, vec![4.0, 2.0]);
        assert_eq!(s.torque_limit, Some(vec![50.0, 20.0]));
        assert_eq!(s.slew_rate, Some(vec![500.0, 500.0]));
        assert_eq!(s.max_safe_stop_ticks(1e-3), 250);
        assert_eq!(s.stale_input_ticks, 4);
        assert_eq!(spec("resume = \"latch\"").resume, ResumePolicy::Latch);
        assert!(PlantGuard::<3>::new(&s, 1e-3).is_err());
    }

    #[test]
    fn bad_values_are_refused_naming_the_field() {
        let cases = [
            ("watchdog_ms = -1", "safety.watchdog_ms"),
            ("watchdog_ms = 0.0", "safety.watchdog_ms"),
            ("resume = \"sometimes\"", "safety.resume"),
            ("resume_after = 0", "safety.resume_after"),
            (
                "resume = \"latch\"\nresume_after = 3",
                "safety.resume_after",
            ),
            ("safe_stop_damping = [1.0]", "safety.safe_stop_damping"),
            (
                "safe_stop_damping = [1.0, -1.0]",
                "safety.safe_stop_damping[1]",
            ),
            ("torque_limit = [1.0, nan]", "safety.torque_limit[1]"),
            ("slew_rate = 0.0", "safety.slew_rate"),
            ("max_safe_stop_ms = inf", "safety.max_safe_stop_ms"),
            ("stale_input_ticks = 0", "safety.stale_input_ticks"),
        ];
        for (table, field) in cases {
            let e = with_safety(table).unwrap_err();
            assert_eq!(e.field_name(), field, "{table}: {e}");
            assert!(e.to_string().contains(&format!("`{field}`")), "{e}");
        }
    }

    #[test]
    fn an_edge_bound_overrides_the_table_for_that_input_only() {
        // The paper graph: agent 1 listens to agent 2, agent 2 to the leader.
        let s = with_safety(
            "stale_input_ticks = 10\ninput_loss_ms = 100.0\n\
             [[safety.edges]]\nfrom = 2\nto = 1\nstale_input_ticks = 3\ninput_loss_ms = 20.0",
        )
        .expect("valid");
        let spec = &s.safety;
        assert_eq!(spec.edge_ticks(2, 1, 1e-3), (3, 20));
        assert_eq!(spec.edge_ticks(0, 2, 1e-3), (10, 100));
        assert_eq!(
            crate::system::input_bounds(&s),
            vec![vec![(3, 20)], vec![(10, 100)]],
            "agent 1's one input is agent 2's, agent 2's the leader's"
        );
        // An edge that sets only its staleness keeps the table's loss bound.
        let s = with_safety(
            "input_loss_ms = 50.0\n[[safety.edges]]\nfrom = 0\nto = 2\nstale_input_ticks = 2",
        )
        .expect("valid");
        assert_eq!(s.safety.edge_ticks(0, 2, 1e-3), (2, 50));
    }

    #[test]
    fn bad_edge_bounds_are_refused_naming_the_entry() {
        let edge = |body: &str| with_safety(&format!("[[safety.edges]]\n{body}"));
        for (body, field, why) in [
            (
                "to = 1\nstale_input_ticks = 3",
                "safety.edges[0].from",
                "missing",
            ),
            (
                "from = 2\nstale_input_ticks = 3",
                "safety.edges[0].to",
                "missing",
            ),
            (
                "from = 2\nto = 3\nstale_input_ticks = 3",
                "safety.edges[0].to",
                "does not exist",
            ),
            (
                "from = 1\nto = 2\nstale_input_ticks = 3",
                "safety.edges[0].from",
                "agent 2 does not listen to agent 1",
            ),
            (
                "from = 0\nto = 1\nstale_input_ticks = 3",
                "safety.edges[0].from",
                "agent 1 does not listen to the leader",
            ),
            (
                "from = 2\nto = 1",
                "safety.edges[0].stale_input_ticks",
                "bounds nothing",
            ),
            (
                "from = 2\nto = 1\nstale_input_ticks = 0",
                "safety.edges[0].stale_input_ticks",
                ">= 1",
            ),
            (
                "from = 2\nto = 1\nstale_input_ticks = 30\ninput_loss_ms = 20.0",
                "safety.edges[0].input_loss_ms",
                "not more than safety.edges[0].stale_input_ticks (30)",
            ),
            (
                "from = 2\nto = 1\nstale_input_ticks = 3\n\
                 [[safety.edges]]\nfrom = 2\nto = 1\nstale_input_ticks = 4",
                "safety.edges[1].from",
                "bounded twice",
            ),
            ("from = 2\nto = 1\nwhen = 3", "", "unknown field `when`"),
        ] {
            let e = edge(body).unwrap_err();
            if !field.is_empty() {
                assert_eq!(e.field_name(), field, "{body}: {e}");
            }
            assert!(e.to_string().contains(why), "{body}: {e}");
        }
        // The table's loss bound must also exceed an edge's staleness.
        let e = with_safety(
            "input_loss_ms = 20.0\n[[safety.edges]]\nfrom = 2\nto = 1\nstale_input_ticks = 30",
        )
        .unwrap_err();
        assert_eq!(e.field_name(), "safety.input_loss_ms", "{e}");
        assert!(
            e.to_string()
                .contains("safety.edges[0].stale_input_ticks (30)"),
            "{e}"
        );
    }

    #[test]
    fn watchdog_ticks_round_up_but_not_on_rounding_error() {
        let mut s = SafetySpec::defaults(1);
        for (ms, period, want) in [
            (20.0, 1e-3, 20),
            (0.3, 1e-4, 3),
            (2.5, 1e-3, 3),
            (0.01, 1e-3, 1),
        ] {
            s.watchdog_ms = ms;
            assert_eq!(s.watchdog_ticks(period), want, "{ms} ms / {period} s");
        }
    }

    #[test]
    fn torque_limit_clamps_after_the_slew_and_flags_each_joint() {
        let mut a = Actuator::<2>::new(
            Some(Vector::<2>::new(1e3, 1e6)),
            Some(Vector::<2>::new(5.0, 2.0)),
        );
        let (out, f) = a.limit(&Vector::<2>::new(4.0, -9.0), 1e-3);
        assert_eq!(out, Vector::<2>::new(4.0, -2.0));
        assert!(!f.saturated(0) && f.saturated(1), "{f:?}");
        assert!(!f.slew_limited(0) && !f.slew_limited(1) && !f.safe_stop());
        // Slew from the clamped torque: joint 0 may move 1 N·m, joint 1 is clamped again.
        let (out, f) = a.limit(&Vector::<2>::new(9.0, 9.0), 1e-3);
        assert_eq!(out, Vector::<2>::new(5.0, 2.0));
        assert!(f.slew_limited(0) && !f.saturated(0), "{f:?}");
        assert!(!f.slew_limited(1) && f.saturated(1), "{f:?}");
        // A torque within both limits passes untouched and unflagged.
        let (out, f) = a.limit(&Vector::<2>::new(4.5, 1.5), 1e-3);
        assert_eq!(
            (out, f),
            (Vector::<2>::new(4.5, 1.5), PlantFlags::default())
        );
    }

    fn model() -> ArmModel<2> {
        let geo = Geometry::new([1.0, 1.0], [1.0, 1.0], [0.0, 0.0], 9.81).unwrap();
        ArmModel::new(geo, Vector::<2>::new(1.0, 1.35)).unwrap()
    }

    #[test]
    fn guard_trips_holds_resumes_and_bounds_the_safe_stop() {
        let mut s = SafetySpec::defaults(2);
        s.watchdog_ms = 3.0;
        s.resume = ResumePolicy::Fresh(2);
        s.max_safe_stop_ms = 5.0;
        let mut g = PlantGuard::<2>::new(&s, 1e-3).unwrap();
        let m = model();
        let (q, dq) = (Vector::<2>::new(0.3, 0.2), Vector::<2>::new(0.5, -1.0));
        let cmd = Vector::<2>::new(7.0, -7.0);
        let stop = safe_stop_torque(&m, &q, &dq, &Vector::<2>::from_element(5.0));
        let step = |g: &mut PlantGuard<2>, k: u64, fresh: bool| {
            g.apply(k, fresh, &cmd, &m, (&q, &dq), 1e-3)
        };
        assert_eq!(step(&mut g, 0, true).tau, cmd);
        // Three silent ticks: the third trips and already applies the safe stop.
        assert_eq!(step(&mut g, 1, false).tau, cmd);
        assert_eq!(step(&mut g, 2, false).tau, cmd);
        let tripped = step(&mut g, 3, false);
        assert_eq!(tripped.event, Some(WatchdogEvent::Tripped { tick: 3 }));
        assert!(tripped.flags.safe_stop());
        assert_eq!(tripped.tau, stop);
        // Two fresh commands resume; the second is applied again.
        assert!(step(&mut g, 4, true).flags.safe_stop());
        let resumed = step(&mut g, 5, true);
        assert_eq!(resumed.event, Some(WatchdogEvent::Resumed { tick: 5 }));
        assert_eq!((resumed.tau, resumed.flags.safe_stop()), (cmd, false));
        assert_eq!(g.safe_stop_exceeded(), None);
        // A safe stop of 5 ticks is allowed, the 6th exceeds it.
        for k in 6..8 {
            assert!(!step(&mut g, k, false).flags.safe_stop());
        }
        // Tripped again at tick 8: safe-stop ticks 8..=12 are allowed, the 6th exceeds.
        for k in 8..13 {
            assert!(step(&mut g, k, false).flags.safe_stop());
            assert_eq!(g.safe_stop_exceeded(), None, "tick {k}");
        }
        step(&mut g, 13, false);
        assert_eq!(g.safe_stop_exceeded(), Some(6));
    }

    #[test]
    fn slew_rate_limits_each_step() {
        let mut a = Actuator::<2>::new(Some(Vector::<2>::new(100.0, 10.0)), None);
        let t = 1e-3;
        // First call passes through.
        assert_eq!(
            a.limit(&Vector::<2>::new(5.0, -3.0), t).0,
            Vector::<2>::new(5.0, -3.0)
        );
        // Then at most 0.1 and 0.01 N·m per tick.
        let out = a.limit(&Vector::<2>::new(50.0, 50.0), t).0;
        assert!((out - Vector::<2>::new(5.1, -2.99)).amax() < 1e-12, "{out}");
        let out = a.limit(&Vector::<2>::new(-50.0, -2.995), t).0;
        assert!(
            (out - Vector::<2>::new(5.0, -2.995)).amax() < 1e-12,
            "{out}"
        );
        // Within the limit: unchanged.
        let out = a.limit(&Vector::<2>::new(5.05, -2.99), t).0;
        assert_eq!(out, Vector::<2>::new(5.05, -2.99));
        // NaN passes through; that joint keeps its last finite torque.
        let out = a.limit(&Vector::<2>::new(f64::NAN, 0.0), t).0;
        assert!(out[0].is_nan());
        assert!((out[1] - -2.98).abs() < 1e-12);
        let out = a.limit(&Vector::<2>::new(10.0, 0.0), t).0;
        assert!((out[0] - 5.15).abs() < 1e-12, "{out}");
        // A ramp never steps by more than slew·T.
        a.reset();
        let mut prev = a.limit(&Vector::zeros(), t).0;
        for k in 0..200 {
            let target = Vector::<2>::from_element(if k % 50 < 25 { 8.0 } else { -8.0 });
            let out = a.limit(&target, t).0;
            assert!((out[0] - prev[0]).abs() <= 0.1 + 1e-12);
            assert!((out[1] - prev[1]).abs() <= 0.01 + 1e-12);
            prev = out;
        }
        // Unlimited passes everything through.
        let mut free = Actuator::<2>::from_spec(&SafetySpec::defaults(2)).unwrap();
        free.limit(&Vector::zeros(), t);
        assert_eq!(
            free.limit(&Vector::<2>::new(1e3, -1e3), t).0,
            Vector::<2>::new(1e3, -1e3)
        );
    }

    #[test]
    fn watchdog_trips_after_exactly_the_silence() {
        for n in [1_u64, 2, 20] {
            let mut w = Watchdog::new(n, ResumePolicy::Fresh(3));
            assert_eq!(w.observe(0, true), None);
            for tick in 1..n {
                assert_eq!(w.observe(tick, false), None, "n = {n}, tick {tick}");
                assert!(!w.safe_stop());
            }
            assert_eq!(
                w.observe(n, false),
                Some(WatchdogEvent::Tripped { tick: n })
            );
            assert!(w.safe_stop());
        }
        // A fresh command resets the silence.
        let mut w = Watchdog::new(3, ResumePolicy::Latch);
        for (tick, fresh) in [false, false, true, false, false, true]
            .into_iter()
            .enumerate()
        {
            assert_eq!(w.observe(tick as u64, fresh), None);
        }
        assert_eq!(w.observe(6, false), None);
        assert_eq!(w.observe(7, false), None);
        assert_eq!(
            w.observe(8, false),
            Some(WatchdogEvent::Tripped { tick: 8 })
        );
    }

    #[test]
    fn fresh_policy_resumes_after_n_consecutive_fresh_ticks() {
        let mut w = Watchdog::new(2, ResumePolicy::Fresh(3));
        w.observe(0, false);
        assert_eq!(
            w.observe(1, false),
            Some(WatchdogEvent::Tripped { tick: 1 })
        );
        // Two fresh, a gap, then three fresh.
        assert_eq!(w.observe(2, true), None);
        assert_eq!(w.observe(3, true), None);
        assert_eq!(w.observe(4, false), None);
        assert!(w.safe_stop());
        assert_eq!(w.observe(5, true), None);
        assert_eq!(w.observe(6, true), None);
        assert!(w.safe_stop());
        assert_eq!(w.observe(7, true), Some(WatchdogEvent::Resumed { tick: 7 }));
        assert!(!w.safe_stop());
        // And can trip again.
        w.observe(8, false);
        assert_eq!(
            w.observe(9, false),
            Some(WatchdogEvent::Tripped { tick: 9 })
        );
    }

    #[test]
    fn latch_policy_never_resumes() {
        let mut w = Watchdog::new(1, ResumePolicy::Latch);
        assert_eq!(
            w.observe(0, false),
            Some(WatchdogEvent::Tripped { tick: 0 })
        );
        for tick in 1..10_000 {
            assert_eq!(w.observe(tick, true), None);
            assert!(w.safe_stop());
        }
    }

    fn paper_arm(dq: Vector<2>) -> SimulatedArm<2> {
        let geo = Geometry::new([1.0, 1.0], [1.0, 1.0], [0.0, 0.0], 9.81).unwrap();
        let model = ArmModel::new(geo, Vector::<2>::new(1.0, 1.35)).unwrap();
        SimulatedArm::new(
            model,
            ArmState {
                q: Vector::<2>::new(-0.5, 1.0),
                dq,
            },
        )
    }

    fn run_safe_stop(arm: &mut SimulatedArm<2>, damping: &Vector<2>, ticks: u32) {
        let model = *arm.model();
        for _ in 0..ticks {
            let s = *arm.state();
            let tau = safe_stop_torque(&model, &s.q, &s.dq, damping);
            arm.step(&tau, 1e-3);
        }
    }

    #[test]
    fn safe_stop_holds_an_arm_at_rest() {
        let mut arm = paper_arm(Vector::zeros());
        let damping = Vector::<2>::from_element(SafetySpec::DEFAULT_SAFE_STOP_DAMPING);
        let q0 = arm.state().q;
        run_safe_stop(&mut arm, &damping, 1000);
        let moved = (arm.state().q - q0).amax();
        assert!(moved < 1e-6, "drifted {moved} rad");
        // Without gravity compensation the arm would fall.
        let mut falling = paper_arm(Vector::zeros());
        for _ in 0..1000 {
            falling.step(&Vector::zeros(), 1e-3);
        }
        assert!((falling.state().q - q0).amax() > 0.1);
    }

    #[test]
    fn safe_stop_damps_a_moving_arm() {
        // With gravity compensated, d(½q̇ᵀMq̇)/dt = −q̇ᵀ D q̇: kinetic energy only falls.
        // The slowest mode decays at d / λ_max(M) (λ_max ≈ 6 kg·m² here), so
        // 20 N·m·s/rad stops it within 1 s and the default 5 within 3 s.
        for (d, seconds) in [(20.0, 1), (SafetySpec::DEFAULT_SAFE_STOP_DAMPING, 3)] {
            let damping = Vector::<2>::from_element(d);
            let mut arm = paper_arm(Vector::<2>::new(2.0, -2.0));
            let model = *arm.model();
            let mut energy = model.kinetic_energy(&arm.state().q, &arm.state().dq);
            for _ in 0..1000 * seconds {
                run_safe_stop(&mut arm, &damping, 1);
                let now = model.kinetic_energy(&arm.state().q, &arm.state().dq);
                assert!(now <= energy + 1e-12, "d = {d}: kinetic energy rose");
                energy = now;
            }
            let speed = arm.state().dq.norm();
            assert!(
                speed < 0.1,
                "d = {d}: |dq| = {speed} rad/s after {seconds} s"
            );
        }
    }
}
