//! Wire types exchanged between tasks, in-process and over iceoryx2 shared
//! memory: plain `#[repr(C)]` data of fixed size with a `dof` field, each
//! stamped with its tick and sender. Conversions to nalgebra types happen at
//! the edge ([`Joints`]).

use armada_plant::math::{MAX_DOF, Real, Vector};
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

#[cfg(test)]
mod tests {
    use super::*;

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
