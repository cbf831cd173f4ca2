//! What an agent uses of its neighbours' messages at tick k.
//!
//! `same-tick`: neighbour j's state and τ_cj of tick k (the back-substitution
//! wave of eq. 42 inside one frame). `previous-tick`: neighbour j's state and
//! τ_cj of tick k−1 *together*, the position extrapolated by T·q̇_j — for links
//! too slow for a same-tick wave. Mixing a same-tick τ_c with stale state
//! diverges in long chains, so the two are never mixed.

use crate::math::{Real, Vector};

/// The exchange policy of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExchangePolicy {
    SameTick,
    PreviousTick,
}

/// A neighbour's state and switched term as published (rad, rad/s, N·m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NeighbourSample<const N: usize> {
    pub q: Vector<N>,
    pub dq: Vector<N>,
    pub tau_c: Vector<N>,
}

impl<const N: usize> NeighbourSample<N> {
    /// The message tick a consumer at tick `k` needs under `policy`
    /// (`None`: k = 0 under previous-tick, see [`NeighbourSample::before_start`]).
    pub fn needed_tick(policy: ExchangePolicy, k: u64) -> Option<u64> {
        match policy {
            ExchangePolicy::SameTick => Some(k),
            ExchangePolicy::PreviousTick => k.checked_sub(1),
        }
    }

    /// What the consumer uses of this sample under `policy`, T = `period` s.
    pub fn as_used(&self, policy: ExchangePolicy, period: Real) -> Self {
        match policy {
            ExchangePolicy::SameTick => *self,
            ExchangePolicy::PreviousTick => Self {
                q: self.q + self.dq * period,
                ..*self
            },
        }
    }

    /// The virtual tick −1 message of a neighbour starting at (q0, q̇0):
    /// τ_c = 0 and a position that extrapolates to q0 exactly at tick 0.
    pub fn before_start(q0: &Vector<N>, dq0: &Vector<N>, period: Real) -> Self {
        Self {
            q: q0 - dq0 * period,
            dq: *dq0,
            tau_c: Vector::<N>::zeros(),
        }
    }
}
