//! Wire types exchanged between tasks, in-process and over iceoryx2 shared
//! memory: plain `#[repr(C)]` data of fixed size with a `dof` field, each
//! stamped with its tick and sender. Conversions to nalgebra types happen at
//! the edge ([`Joints`]).

use armada_agents::estimator::EstimatorState;
use armada_plant::math::{MAX_DOF, Matrix, Real, Vector};
use armada_runtime::bus::{Expect, Validate, Violation};
use iceoryx2::prelude::ZeroCopySend;

/// Joint-space values as carried on the wire (first `dof` entries used).
pub type Joints = [Real; MAX_DOF];

/// Packs the first N entries.
pub fn pack<const N: usize>(v: &Vector<N>) -> Joints {
    let mut out = [0.0; MAX_DOF];
    out[..N].copy_from_slice(v.as_slice());
    out
}

/// [`pack`] into `dst` in place.
#[inline(always)]
pub fn pack_into<const N: usize>(dst: &mut Joints, v: &Vector<N>) {
    *dst = [0.0; MAX_DOF];
    dst[..N].copy_from_slice(v.as_slice());
}

/// Unpacks the first N entries.
pub fn unpack<const N: usize>(j: &Joints) -> Vector<N> {
    Vector::<N>::from_fn(|i, _| j[i])
}

/// Plant i → agent i: the sample at t_k and the torque applied over
/// [t_{k−1}, t_k) (rad, rad/s, N·m).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("armada::Measurement")]
pub struct Measurement {
    pub tick: u64,
    pub sender: u32,
    pub dof: u32,
    /// When it was published (CLOCK_MONOTONIC ns; 0 in lockstep `sim`),
    /// so a receiver can tell a late message from its own late look.
    pub sent_ns: u64,
    pub q: Joints,
    pub dq: Joints,
    pub tau_applied: Joints,
}

/// Agent i → plant i: τ to hold over [t_k, t_{k+1}) (N·m).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("armada::Command")]
pub struct Command {
    pub tick: u64,
    pub sender: u32,
    pub dof: u32,
    /// When it was published (CLOCK_MONOTONIC ns; 0 in lockstep `sim`),
    /// so a receiver can tell a late message from its own late look.
    pub sent_ns: u64,
    pub tau: Joints,
}

/// Agent j → its out-neighbours: its state at t_k and τ_cj of tick k.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("armada::NeighbourState")]
pub struct NeighbourState {
    pub tick: u64,
    pub sender: u32,
    pub dof: u32,
    /// When it was published (CLOCK_MONOTONIC ns; 0 in lockstep `sim`),
    /// so a receiver can tell a late message from its own late look.
    pub sent_ns: u64,
    pub q: Joints,
    pub dq: Joints,
    pub tau_c: Joints,
}

/// Leader → pinned agents: q_0, q̇_0 at t_k.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("armada::LeaderState")]
pub struct LeaderState {
    pub tick: u64,
    pub sender: u32,
    pub dof: u32,
    /// When it was published (CLOCK_MONOTONIC ns; 0 in lockstep `sim`),
    /// so a receiver can tell a late message from its own late look.
    pub sent_ns: u64,
    pub q: Joints,
    pub dq: Joints,
}

/// Agent i → its supervisor: the estimator's full state after tick k
/// ([`EstimatorState`]), so a restarted agent resumes from it instead of
/// Θ̂(0). Matrices are row-major in the first `dof`×`dof` entries. It
/// travels in the agent's control frame ([`EstimatorSnapshot::write_slots`])
/// and to a restarted agent as a file ([`EstimatorSnapshot::to_bytes`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EstimatorSnapshot {
    pub tick: u64,
    pub sender: u32,
    pub dof: u32,
    pub sent_ns: u64,
    /// 1 once the tick-0 initialisation happened.
    pub started: u64,
    /// Θ̂, τ_f, N, previous φ_fᵀτ_f.
    pub vectors: [Joints; 4],
    /// φ_m1f, φ_hf, W, previous φ_m1, previous φ_h, previous φ_fᵀφ_f.
    pub matrices: [[Real; MAX_DOF * MAX_DOF]; 6],
}

impl Default for EstimatorSnapshot {
    fn default() -> Self {
        Self {
            tick: 0,
            sender: 0,
            dof: 0,
            sent_ns: 0,
            started: 0,
            vectors: [[0.0; MAX_DOF]; 4],
            matrices: [[0.0; MAX_DOF * MAX_DOF]; 6],
        }
    }
}

/// An estimator state's vectors and matrices in a snapshot's order:
/// Θ̂, τ_f, N, previous φ_fᵀτ_f; φ_m1f, φ_hf, W, previous φ_m1, previous
/// φ_h, previous φ_fᵀφ_f.
#[allow(clippy::type_complexity)]
fn state_parts<const N: usize>(s: &EstimatorState<N>) -> ([&Vector<N>; 4], [&Matrix<N>; 6]) {
    (
        [&s.theta, &s.tau_f, &s.n, &s.prev_wn],
        [
            &s.phi_m1f,
            &s.phi_hf,
            &s.w,
            &s.prev_phi_m1,
            &s.prev_phi_h,
            &s.prev_ww,
        ],
    )
}

impl EstimatorSnapshot {
    /// Agent `sender`'s estimator state after tick `tick`.
    pub fn capture<const N: usize>(tick: u64, sender: u32, s: &EstimatorState<N>) -> Self {
        let mut out = Self {
            tick,
            sender,
            dof: N as u32,
            started: u64::from(s.started),
            ..Self::default()
        };
        let (vectors, matrices) = state_parts(s);
        for (slot, v) in out.vectors.iter_mut().zip(vectors) {
            *slot = pack(v);
        }
        for (slot, m) in out.matrices.iter_mut().zip(matrices) {
            for i in 0..N {
                for j in 0..N {
                    slot[i * N + j] = m[(i, j)];
                }
            }
        }
        out
    }

    /// The state it carries (call only with `N == self.dof`, as validated).
    pub fn state<const N: usize>(&self) -> EstimatorState<N> {
        let v = |k: usize| unpack::<N>(&self.vectors[k]);
        let m = |k: usize| Matrix::<N>::from_fn(|i, j| self.matrices[k][i * N + j]);
        EstimatorState {
            theta: v(0),
            tau_f: v(1),
            n: v(2),
            prev_wn: v(3),
            phi_m1f: m(0),
            phi_hf: m(1),
            w: m(2),
            prev_phi_m1: m(3),
            prev_phi_h: m(4),
            prev_ww: m(5),
            started: self.started != 0,
        }
    }

    /// The raw bytes (a restarted agent reads them from its supervisor).
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(size_of::<Self>());
        for v in [
            self.tick,
            u64::from(self.sender),
            u64::from(self.dof),
            self.started,
        ] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        for x in self
            .vectors
            .iter()
            .flatten()
            .chain(self.matrices.iter().flatten())
        {
            out.extend_from_slice(&x.to_le_bytes());
        }
        out
    }

    /// Parses [`EstimatorSnapshot::to_bytes`]; `None` if the length is wrong.
    pub fn from_bytes(b: &[u8]) -> Option<Self> {
        let floats = 4 * MAX_DOF + 6 * MAX_DOF * MAX_DOF;
        if b.len() != 32 + 8 * floats {
            return None;
        }
        let word = |i: usize| u64::from_le_bytes(b[i * 8..i * 8 + 8].try_into().unwrap_or([0; 8]));
        let mut s = Self {
            tick: word(0),
            sender: u32::try_from(word(1)).ok()?,
            dof: u32::try_from(word(2)).ok()?,
            started: word(3),
            ..Self::default()
        };
        for (k, x) in s
            .vectors
            .iter_mut()
            .flatten()
            .chain(s.matrices.iter_mut().flatten())
            .enumerate()
        {
            *x = f64::from_bits(word(k + 4));
        }
        Some(s)
    }
}

/// Reals a slot carries (`q`, `dq`, `x`, `tau`).
const SLOT_REALS: usize = 4 * MAX_DOF;

/// Reals of an `dof`-joint estimator snapshot in a frame: `started` (0 or
/// 1), the four vectors, then the six matrices row-major.
const fn snapshot_reals(dof: usize) -> usize {
    1 + 4 * dof + 6 * dof * dof
}

/// An estimator state's reals in a snapshot's order: `started` (0 or 1),
/// the four vectors, then the six matrices row-major
/// ([`EstimatorSnapshot::from_values`] reads them back).
pub fn snapshot_values<const N: usize>(s: &EstimatorState<N>) -> impl Iterator<Item = Real> + '_ {
    let (vectors, matrices) = state_parts(s);
    [if s.started { 1.0 } else { 0.0 }]
        .into_iter()
        .chain(vectors.into_iter().flat_map(|v| v.iter().copied()))
        .chain(
            matrices
                .into_iter()
                .flat_map(|m| (0..N).flat_map(move |i| (0..N).map(move |j| m[(i, j)]))),
        )
}

/// Reals of an `dof`-joint estimator snapshot ([`snapshot_values`]).
pub const fn snapshot_len(dof: usize) -> usize {
    snapshot_reals(dof)
}

/// The reals of `slots` in order: each slot's `q`, `dq`, `x`, `tau`.
fn slot_reals_mut(slots: &mut [Slot]) -> impl Iterator<Item = &mut Real> {
    slots.iter_mut().flat_map(|s| {
        s.q.iter_mut()
            .chain(s.dq.iter_mut())
            .chain(s.x.iter_mut())
            .chain(s.tau.iter_mut())
    })
}

impl EstimatorSnapshot {
    /// Frame slots that carry one `dof`-joint snapshot: an agent's
    /// estimator travels in its executor's control frame, after the
    /// controllers' slots, when the run asks for snapshots
    /// ([`crate::topology::Topology::with_estimator_snapshots`]).
    pub const fn frame_slots(dof: usize) -> usize {
        snapshot_reals(dof).div_ceil(SLOT_REALS)
    }

    /// Writes agent `sender`'s estimator state after tick `tick` into its
    /// [`EstimatorSnapshot::frame_slots`] slots, in place (no copy of the
    /// state in between; nothing allocated). Every slot is stamped with
    /// the tick, the agent's task code and the dof.
    pub fn write_slots<const N: usize>(
        tick: u64,
        sender: u32,
        s: &EstimatorState<N>,
        slots: &mut [Slot],
    ) {
        let task = crate::realtime::placement::TaskRef::Agent(sender).code();
        for slot in slots.iter_mut() {
            *slot = Slot {
                tick,
                task,
                dof: N as u32,
                frame: tick,
                ..Slot::default()
            };
        }
        let values = snapshot_values(s);
        for (dst, v) in slot_reals_mut(slots).zip(values) {
            *dst = v;
        }
    }

    /// Reads agent `sender`'s snapshot back from its frame slots, checked:
    /// each slot must be the agent's (task code), of `dof` joints and of
    /// one tick, `started` 0 or 1, and every value finite.
    pub fn from_slots(sender: u32, dof: u32, slots: &[Slot]) -> Result<Self, Violation> {
        let n = dof as usize;
        if n == 0 || n > MAX_DOF {
            return Err(Violation::Other("snapshot dof outside 1..=MAX_DOF"));
        }
        if slots.len() != Self::frame_slots(n) {
            return Err(Violation::Other("snapshot slots: wrong count"));
        }
        let task = crate::realtime::placement::TaskRef::Agent(sender).code();
        let tick = slots[0].tick;
        for s in slots {
            if s.task != task {
                return Err(Violation::WrongSender {
                    expected: task,
                    got: s.task,
                });
            }
            if s.dof != dof {
                return Err(Violation::WrongDof {
                    expected: dof,
                    got: s.dof,
                });
            }
            if s.tick != tick {
                return Err(Violation::Other("snapshot slots of different ticks"));
            }
        }
        let values = slots.iter().flat_map(|s| {
            s.q.iter()
                .chain(s.dq.iter())
                .chain(s.x.iter())
                .chain(s.tau.iter())
                .copied()
        });
        Self::from_values(tick, sender, dof, slots[0].sent_ns, values)
    }

    /// Agent `sender`'s snapshot of tick `tick` from its reals in
    /// [`snapshot_values`]' order, checked: `started` 0 or 1, every value
    /// finite, `dof` in 1..=MAX_DOF (missing values count as not finite).
    pub fn from_values(
        tick: u64,
        sender: u32,
        dof: u32,
        sent_ns: u64,
        values: impl IntoIterator<Item = Real>,
    ) -> Result<Self, Violation> {
        let n = dof as usize;
        if n == 0 || n > MAX_DOF {
            return Err(Violation::Other("snapshot dof outside 1..=MAX_DOF"));
        }
        let mut values = values.into_iter();
        let mut next = || values.next().unwrap_or(f64::NAN);
        let started = match next() {
            0.0 => 0,
            1.0 => 1,
            _ => return Err(Violation::Other("snapshot `started` is neither 0 nor 1")),
        };
        let mut out = Self {
            tick,
            sender,
            dof,
            sent_ns,
            started,
            ..Self::default()
        };
        for v in &mut out.vectors {
            for x in &mut v[..n] {
                *x = next();
            }
        }
        for m in &mut out.matrices {
            for x in &mut m[..n * n] {
                *x = next();
            }
        }
        out.validate(&Expect::new(sender, tick).with_dof(dof))?;
        Ok(out)
    }
}

impl Validate for EstimatorSnapshot {
    fn validate(&self, expect: &Expect) -> Result<(), Violation> {
        let expected = expect.dof.unwrap_or(self.dof);
        if self.dof != expected || self.dof == 0 || self.dof as usize > MAX_DOF {
            return Err(Violation::WrongDof {
                expected,
                got: self.dof,
            });
        }
        let n = self.dof as usize;
        if self
            .vectors
            .iter()
            .any(|v| v[..n].iter().any(|x| !x.is_finite()))
        {
            return Err(Violation::NonFinite { field: "vectors" });
        }
        if self
            .matrices
            .iter()
            .any(|m| m[..n * n].iter().any(|x| !x.is_finite()))
        {
            return Err(Violation::NonFinite { field: "matrices" });
        }
        Ok(())
    }
    fn tick(&self) -> u64 {
        self.tick
    }
    fn sender(&self) -> u32 {
        self.sender
    }
}

/// Content checks of every message kind (the runtime's `Checked` receiver
/// checks sender and tick): dof within 1..=MAX_DOF and equal to the expected
/// one, every joint-space value of the first `dof` entries finite.
macro_rules! validate {
    ($t:ty, $($field:ident),+) => {
        impl Validate for $t {
            fn validate(&self, expect: &Expect) -> Result<(), Violation> {
                let expected = expect.dof.unwrap_or(self.dof);
                if self.dof != expected || self.dof == 0 || self.dof as usize > MAX_DOF {
                    return Err(Violation::WrongDof { expected, got: self.dof });
                }
                let n = self.dof as usize;
                $(
                    if self.$field[..n].iter().any(|v| !v.is_finite()) {
                        return Err(Violation::NonFinite { field: stringify!($field) });
                    }
                )+
                Ok(())
            }
            fn tick(&self) -> u64 {
                self.tick
            }
            fn sender(&self) -> u32 {
                self.sender
            }
        }

        impl $t {
            /// A copy stamped with the publish time.
            pub fn sent_now(mut self) -> Self {
                self.sent_ns = armada_runtime::clock::monotonic_now_abs();
                self
            }
        }
    };
}

validate!(Measurement, q, dq, tau_applied);
validate!(Command, tau);
validate!(NeighbourState, q, dq, tau_c);
validate!(LeaderState, q, dq);

/// One task's output of one tick inside an executor frame: a plant's
/// sample (q, q̇ and the torque applied over the previous tick in `x`), or
/// a controller's state and command (q, q̇ of its arm, τ_c in `x`, the
/// command τ in `tau`; the leader's `x` is zero). An executor publishes
/// one frame of slots per tick; see [`crate::topology`].
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("armada::Slot")]
pub struct Slot {
    pub tick: u64,
    /// The writing task ([`crate::realtime::TaskRef::code`]).
    pub task: u32,
    pub dof: u32,
    /// When its frame was sent (CLOCK_MONOTONIC ns; 0 in lockstep `sim`).
    pub sent_ns: u64,
    /// The tick of the frame that carries it; `tick` is older when the
    /// task computed nothing in that frame.
    pub frame: u64,
    pub q: Joints,
    pub dq: Joints,
    pub x: Joints,
    pub tau: Joints,
}

impl Slot {
    /// A plant's sample.
    pub fn sample(task: u32, m: &Measurement) -> Self {
        Self {
            tick: m.tick,
            task,
            dof: m.dof,
            sent_ns: 0,
            frame: m.tick,
            q: m.q,
            dq: m.dq,
            x: m.tau_applied,
            tau: [0.0; MAX_DOF],
        }
    }

    /// Writes a controller's state (`q`, `dq`, τ_c) and command in place.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    pub fn set_control(
        &mut self,
        task: u32,
        tick: u64,
        dof: u32,
        q: &Joints,
        dq: &Joints,
        tau_c: &Joints,
        tau: &Joints,
    ) {
        self.tick = tick;
        self.task = task;
        self.dof = dof;
        self.sent_ns = 0;
        self.frame = tick;
        self.q = *q;
        self.dq = *dq;
        self.x = *tau_c;
        self.tau = *tau;
    }

    /// The sample as plant `arm`'s measurement.
    pub fn measurement(&self, arm: u32) -> Measurement {
        Measurement {
            tick: self.tick,
            sender: arm,
            dof: self.dof,
            sent_ns: self.sent_ns,
            q: self.q,
            dq: self.dq,
            tau_applied: self.x,
        }
    }

    /// The state as agent `agent`'s neighbour message.
    pub fn neighbour_state(&self, agent: u32) -> NeighbourState {
        NeighbourState {
            tick: self.tick,
            sender: agent,
            dof: self.dof,
            sent_ns: self.sent_ns,
            q: self.q,
            dq: self.dq,
            tau_c: self.x,
        }
    }

    /// The state as the leader's message.
    pub fn leader_state(&self) -> LeaderState {
        LeaderState {
            tick: self.tick,
            sender: 0,
            dof: self.dof,
            sent_ns: self.sent_ns,
            q: self.q,
            dq: self.dq,
        }
    }

    /// The command for the controller's plant.
    pub fn command(&self, sender: u32) -> Command {
        Command {
            tick: self.tick,
            sender,
            dof: self.dof,
            sent_ns: self.sent_ns,
            tau: self.tau,
        }
    }

    /// Content checks: dof as expected, every used entry finite.
    pub fn check(&self, expect_task: u32, dof: u32) -> Result<(), Violation> {
        if self.task != expect_task {
            return Err(Violation::WrongSender {
                expected: expect_task,
                got: self.task,
            });
        }
        if self.dof != dof || self.dof == 0 || self.dof as usize > MAX_DOF {
            return Err(Violation::WrongDof {
                expected: dof,
                got: self.dof,
            });
        }
        let n = self.dof as usize;
        for (field, v) in [
            ("q", &self.q),
            ("dq", &self.dq),
            ("x", &self.x),
            ("tau", &self.tau),
        ] {
            if v[..n].iter().any(|x| !x.is_finite()) {
                return Err(Violation::NonFinite { field });
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn estimator_snapshot_round_trips_bit_exactly() {
        let mut st = EstimatorState::<3> {
            theta: Vector::<3>::new(1.0, 2.0, 3.0),
            phi_m1f: Matrix::<3>::from_fn(|i, j| (i * 3 + j) as f64 + 0.5),
            phi_hf: Matrix::<3>::from_fn(|i, j| -((i + j) as f64)),
            tau_f: Vector::<3>::new(0.1, 0.2, 0.3),
            w: Matrix::<3>::identity() * 7.0,
            n: Vector::<3>::new(-1.0, 0.0, 1.0),
            prev_phi_m1: Matrix::<3>::from_fn(|i, j| (i as f64) - (j as f64)),
            prev_phi_h: Matrix::<3>::from_fn(|i, _| i as f64),
            prev_ww: Matrix::<3>::from_fn(|_, j| j as f64),
            prev_wn: Vector::<3>::new(9.0, 8.0, 7.0),
            started: true,
        };
        st.w[(0, 2)] = 1e-300;
        let snap = EstimatorSnapshot::capture(42, 3, &st);
        assert_eq!(snap.state::<3>(), st);
        let back = EstimatorSnapshot::from_bytes(&snap.to_bytes()).expect("length");
        assert_eq!(back, snap);
        assert!(back.validate(&Expect::new(3, 42).with_dof(3)).is_ok());
        let mut bad = snap;
        bad.matrices[2][4] = f64::NAN;
        assert_eq!(
            bad.validate(&Expect::new(3, 42).with_dof(3)),
            Err(Violation::NonFinite { field: "matrices" })
        );
        assert!(EstimatorSnapshot::from_bytes(&[0u8; 10]).is_none());
    }

    fn estimator_state_3() -> EstimatorState<3> {
        EstimatorState::<3> {
            theta: Vector::<3>::new(1.0, 2.0, 3.0),
            phi_m1f: Matrix::<3>::from_fn(|i, j| (i * 3 + j) as f64 + 0.5),
            phi_hf: Matrix::<3>::from_fn(|i, j| -((i + j) as f64)),
            tau_f: Vector::<3>::new(0.1, 0.2, 0.3),
            w: Matrix::<3>::from_fn(|i, j| 7.0 * (i as f64) - j as f64 + 1e-300),
            n: Vector::<3>::new(-1.0, -0.0, 1.0),
            prev_phi_m1: Matrix::<3>::from_fn(|i, j| (i as f64) - (j as f64)),
            prev_phi_h: Matrix::<3>::from_fn(|i, _| i as f64 + 0.25),
            prev_ww: Matrix::<3>::from_fn(|_, j| j as f64 - 0.125),
            prev_wn: Vector::<3>::new(9.0, 8.0, 7.0),
            started: true,
        }
    }

    #[test]
    fn an_estimator_snapshot_in_frame_slots_reads_back_bit_exactly_and_checked() {
        let st = estimator_state_3();
        // 1 + 4·3 + 6·9 = 67 reals, 28 a slot.
        assert_eq!(EstimatorSnapshot::frame_slots(3), 3);
        assert_eq!(EstimatorSnapshot::frame_slots(2), 2);
        assert_eq!(EstimatorSnapshot::frame_slots(MAX_DOF), 12);
        let mut slots = [Slot::default(); 3];
        EstimatorSnapshot::write_slots(42, 5, &st, &mut slots);
        let back = EstimatorSnapshot::from_slots(5, 3, &slots).expect("valid");
        assert_eq!(back, EstimatorSnapshot::capture(42, 5, &st));
        assert_eq!(back.state::<3>(), st);
        assert_eq!(back.vectors[2][1].to_bits(), (-0.0f64).to_bits());

        let not_started = EstimatorState {
            started: false,
            ..st
        };
        EstimatorSnapshot::write_slots(7, 5, &not_started, &mut slots);
        let back = EstimatorSnapshot::from_slots(5, 3, &slots).expect("valid");
        assert_eq!((back.tick, back.started), (7, 0));

        let refused = |f: &dyn Fn(&mut [Slot; 3])| {
            let mut bad = slots;
            f(&mut bad);
            EstimatorSnapshot::from_slots(5, 3, &bad).expect_err("refused")
        };
        let agent_5 = crate::realtime::placement::TaskRef::Agent(5).code();
        let agent_4 = crate::realtime::placement::TaskRef::Agent(4).code();
        assert_eq!(
            refused(&|b| b[1].task = agent_4),
            Violation::WrongSender {
                expected: agent_5,
                got: agent_4
            }
        );
        assert_eq!(
            refused(&|b| b[2].dof = 2),
            Violation::WrongDof {
                expected: 3,
                got: 2
            }
        );
        assert_eq!(
            refused(&|b| b[2].tick = 6),
            Violation::Other("snapshot slots of different ticks")
        );
        // The 40th real: a matrix entry, in the second slot's `dq`.
        assert_eq!(
            refused(&|b| b[1].dq[4] = f64::INFINITY),
            Violation::NonFinite { field: "matrices" }
        );
        assert_eq!(
            refused(&|b| b[0].q[1] = f64::NAN),
            Violation::NonFinite { field: "vectors" }
        );
        assert_eq!(
            refused(&|b| b[0].q[0] = 0.5),
            Violation::Other("snapshot `started` is neither 0 nor 1")
        );
        assert!(EstimatorSnapshot::from_slots(5, 3, &slots[..2]).is_err());
        assert!(EstimatorSnapshot::from_slots(5, 0, &slots).is_err());
    }

    fn state() -> NeighbourState {
        NeighbourState {
            tick: 7,
            sender: 2,
            dof: 2,
            ..Default::default()
        }
    }

    #[test]
    fn validate_names_the_field_and_ignores_entries_past_dof() {
        let expect = Expect::new(2, 7).with_dof(2);
        assert_eq!(state().validate(&expect), Ok(()));
        assert_eq!(
            state().validate(&Expect::new(2, 7).with_dof(3)),
            Err(Violation::WrongDof {
                expected: 3,
                got: 2
            })
        );
        let mut m = state();
        m.tau_c[1] = f64::NAN;
        assert_eq!(
            m.validate(&expect),
            Err(Violation::NonFinite { field: "tau_c" })
        );
        let mut m = state();
        m.q[5] = f64::INFINITY;
        assert_eq!(m.validate(&expect), Ok(()));
        let mut m = state();
        m.dof = 200;
        assert!(matches!(
            m.validate(&Expect::new(2, 7)),
            Err(Violation::WrongDof { .. })
        ));
    }
}
