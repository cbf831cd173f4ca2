//! Wire types exchanged between tasks, in-process and over iceoryx2 shared
//! memory: plain `#[repr(C)]` data of fixed size with a `dof` field, each
//! stamped with its tick and sender. Conversions to nalgebra types happen at
//! the edge ([`Joints`]).

use armada_plant::math::{MAX_DOF, Real, Vector};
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
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("armada::Measurement")]
pub struct Measurement {
    pub tick: u64,
    pub sender: u32,
    pub dof: u32,
    pub q: Joints,
    pub dq: Joints,
    pub tau_applied: Joints,
}

/// Agent i → plant i: τ to hold over [t_k, t_{k+1}) (N·m).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("armada::Command")]
pub struct Command {
    pub tick: u64,
    pub sender: u32,
    pub dof: u32,
    pub tau: Joints,
}

/// Agent j → its out-neighbours: its state at t_k and τ_cj of tick k.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("armada::NeighbourState")]
pub struct NeighbourState {
    pub tick: u64,
    pub sender: u32,
    pub dof: u32,
    pub q: Joints,
    pub dq: Joints,
    pub tau_c: Joints,
}

/// Leader → pinned agents: q_0, q̇_0 at t_k.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("armada::LeaderState")]
pub struct LeaderState {
    pub tick: u64,
    pub sender: u32,
    pub dof: u32,
    pub q: Joints,
    pub dq: Joints,
}

/// Why a received message was rejected. Names the peer or the field.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum MessageError {
    #[error("message from sender {got}, expected sender {expected}")]
    WrongSender { expected: u32, got: u32 },
    #[error("sender {sender}: dof {got}, expected {expected}")]
    WrongDof {
        sender: u32,
        expected: u32,
        got: u32,
    },
    #[error("sender {sender}: tick {got}, expected tick {expected}")]
    WrongTick {
        sender: u32,
        expected: u64,
        got: u64,
    },
    #[error("sender {sender}: field `{field}` joint {joint} is not finite")]
    NonFinite {
        sender: u32,
        field: &'static str,
        joint: usize,
    },
}

/// Common checks of every message kind.
pub trait Stamped {
    fn tick(&self) -> u64;
    fn sender(&self) -> u32;
    fn dof(&self) -> u32;
    /// The joint-space fields, named, for the finiteness check.
    fn fields(&self) -> [(&'static str, &Joints); 3];

    /// Validates sender, dof, tick and finiteness of the first `dof` entries.
    fn check(&self, sender: u32, dof: u32, tick: u64) -> Result<(), MessageError> {
        if self.sender() != sender {
            return Err(MessageError::WrongSender {
                expected: sender,
                got: self.sender(),
            });
        }
        if self.dof() != dof {
            return Err(MessageError::WrongDof {
                sender,
                expected: dof,
                got: self.dof(),
            });
        }
        if self.tick() != tick {
            return Err(MessageError::WrongTick {
                sender,
                expected: tick,
                got: self.tick(),
            });
        }
        for (field, values) in self.fields() {
            if let Some(joint) = values[..dof as usize].iter().position(|v| !v.is_finite()) {
                return Err(MessageError::NonFinite {
                    sender,
                    field,
                    joint: joint + 1,
                });
            }
        }
        Ok(())
    }
}

macro_rules! stamped {
    ($t:ty, $a:ident, $b:ident, $c:ident) => {
        impl Stamped for $t {
            fn tick(&self) -> u64 {
                self.tick
            }
            fn sender(&self) -> u32 {
                self.sender
            }
            fn dof(&self) -> u32 {
                self.dof
            }
            fn fields(&self) -> [(&'static str, &Joints); 3] {
                [
                    (stringify!($a), &self.$a),
                    (stringify!($b), &self.$b),
                    (stringify!($c), &self.$c),
                ]
            }
        }
    };
}

stamped!(Measurement, q, dq, tau_applied);
stamped!(Command, tau, tau, tau);
stamped!(NeighbourState, q, dq, tau_c);
stamped!(LeaderState, q, dq, dq);

#[cfg(test)]
mod tests {
    use super::*;

    fn state() -> NeighbourState {
        NeighbourState {
            tick: 7,
            sender: 2,
            dof: 2,
            q: [0.0; MAX_DOF],
            dq: [0.0; MAX_DOF],
            tau_c: [0.0; MAX_DOF],
        }
    }

    #[test]
    fn check_names_the_peer_and_field() {
        assert_eq!(state().check(2, 2, 7), Ok(()));
        assert_eq!(
            state().check(3, 2, 7),
            Err(MessageError::WrongSender {
                expected: 3,
                got: 2
            })
        );
        assert!(matches!(
            state().check(2, 3, 7),
            Err(MessageError::WrongDof { .. })
        ));
        assert!(matches!(
            state().check(2, 2, 8),
            Err(MessageError::WrongTick { .. })
        ));
        let mut m = state();
        m.tau_c[1] = f64::NAN;
        let e = m.check(2, 2, 7).unwrap_err();
        assert_eq!(
            e,
            MessageError::NonFinite {
                sender: 2,
                field: "tau_c",
                joint: 2
            }
        );
        // Entries past dof are not looked at.
        let mut m = state();
        m.q[5] = f64::INFINITY;
        assert_eq!(m.check(2, 2, 7), Ok(()));
    }
}
