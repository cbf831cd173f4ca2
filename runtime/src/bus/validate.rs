//! Validation of received messages: a [`Checked`] receiver holds the last
//! good value and counts what it rejected.

use std::fmt;

use super::{BusError, Message, Subscribe};
use crate::clock::{Clock, Nanos};

/// What a receiver expects of the next message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Expect {
    /// Sender id the stream belongs to.
    pub sender: u32,
    /// Lowest acceptable tick (e.g. the current tick k).
    pub min_tick: u64,
    /// Degrees of freedom, if the message carries a `dof` to check.
    pub dof: Option<u32>,
}

impl Expect {
    /// Expect `sender` at tick `min_tick` or later, no dof check.
    pub fn new(sender: u32, min_tick: u64) -> Self {
        Self {
            sender,
            min_tick,
            dof: None,
        }
    }

    /// Also expect `dof` degrees of freedom.
    pub fn with_dof(self, dof: u32) -> Self {
        Self {
            dof: Some(dof),
            ..self
        }
    }
}

/// Why a message was rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Violation {
    /// The sender id is not the stream's peer.
    WrongSender {
        /// Expected sender id.
        expected: u32,
        /// Sender id in the message.
        got: u32,
    },
    /// The tick is older than expected.
    StaleTick {
        /// Lowest acceptable tick.
        expected_at_least: u64,
        /// Tick in the message.
        got: u64,
    },
    /// The same tick as the last accepted message.
    RepeatedTick(u64),
    /// A field holds NaN or ±∞.
    NonFinite {
        /// The field's name.
        field: &'static str,
    },
    /// The `dof` field does not match.
    WrongDof {
        /// Expected dof.
        expected: u32,
        /// Dof in the message.
        got: u32,
    },
    /// Any other message-specific check.
    Other(&'static str),
}

impl fmt::Display for Violation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::WrongSender { expected, got } => {
                write!(f, "message from sender {got}, expected peer {expected}")
            }
            Self::StaleTick {
                expected_at_least,
                got,
            } => write!(f, "stale tick {got}, expected at least {expected_at_least}"),
            Self::RepeatedTick(t) => write!(f, "tick {t} received twice"),
            Self::NonFinite { field } => write!(f, "field `{field}` is not finite"),
            Self::WrongDof { expected, got } => write!(f, "dof {got}, expected {expected}"),
            Self::Other(why) => f.write_str(why),
        }
    }
}

/// A message that can be checked. Implementors check the *content*
/// (finite values, dof, ranges) in [`Validate::validate`]; [`Checked`] checks
/// the header (sender, tick) through [`Validate::sender`] and [`Validate::tick`].
pub trait Validate {
    /// Content checks; `expect.dof` may be used for a dof check.
    fn validate(&self, expect: &Expect) -> Result<(), Violation>;
    /// Tick the message belongs to.
    fn tick(&self) -> u64;
    /// Id of the sending task.
    fn sender(&self) -> u32;
}

/// Rejections counted by kind.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ViolationCounts {
    /// [`Violation::WrongSender`].
    pub wrong_sender: u64,
    /// [`Violation::StaleTick`].
    pub stale_tick: u64,
    /// [`Violation::RepeatedTick`].
    pub repeated_tick: u64,
    /// [`Violation::NonFinite`].
    pub non_finite: u64,
    /// [`Violation::WrongDof`].
    pub wrong_dof: u64,
    /// [`Violation::Other`].
    pub other: u64,
    /// Nothing arrived in time ([`Checked::wait`] timed out).
    pub missing: u64,
}

impl ViolationCounts {
    /// Counts one rejection.
    pub fn count(&mut self, v: &Violation) {
        let c = match v {
            Violation::WrongSender { .. } => &mut self.wrong_sender,
            Violation::StaleTick { .. } => &mut self.stale_tick,
            Violation::RepeatedTick(_) => &mut self.repeated_tick,
            Violation::NonFinite { .. } => &mut self.non_finite,
            Violation::WrongDof { .. } => &mut self.wrong_dof,
            Violation::Other(_) => &mut self.other,
        };
        *c += 1;
    }

    /// All rejected messages (not counting `missing`).
    pub fn rejected(&self) -> u64 {
        self.wrong_sender
            + self.stale_tick
            + self.repeated_tick
            + self.non_finite
            + self.wrong_dof
            + self.other
    }
}

/// A value handed out by [`Checked`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Received<T> {
    /// The new value if `fresh`, else the last good one (held).
    pub value: T,
    /// Whether `value` arrived and passed validation in this call.
    pub fresh: bool,
}

/// A validating receiver over any [`Subscribe`]: rejected messages are counted
/// and the last good value is held. Allocation-free.
#[derive(Debug)]
pub struct Checked<T, S> {
    inner: S,
    /// A valid message newer than the tick asked for, kept for its own tick.
    ahead: Option<T>,
    last_good: Option<T>,
    counts: ViolationCounts,
    last_violation: Option<Violation>,
}

impl<T: Message + Validate, S: Subscribe<T>> Checked<T, S> {
    /// Wraps a subscriber.
    pub fn new(inner: S) -> Self {
        Self {
            inner,
            ahead: None,
            last_good: None,
            counts: ViolationCounts::default(),
            last_violation: None,
        }
    }

    /// Header and content checks of one message against `expect`.
    pub fn check(&self, m: &T, expect: &Expect) -> Result<(), Violation> {
        if m.sender() != expect.sender {
            return Err(Violation::WrongSender {
                expected: expect.sender,
                got: m.sender(),
            });
        }
        if let Some(last) = &self.last_good
            && last.tick() == m.tick()
        {
            return Err(Violation::RepeatedTick(m.tick()));
        }
        if m.tick() < expect.min_tick {
            return Err(Violation::StaleTick {
                expected_at_least: expect.min_tick,
                got: m.tick(),
            });
        }
        m.validate(expect)
    }

    fn judge(&mut self, m: Option<T>, expect: &Expect) -> Option<Received<T>> {
        if let Some(m) = m {
            match self.check(&m, expect) {
                Ok(()) => {
                    self.last_good = Some(m);
                    return Some(Received {
                        value: m,
                        fresh: true,
                    });
                }
                Err(v) => {
                    self.counts.count(&v);
                    self.last_violation = Some(v);
                }
            }
        }
        self.last_good.map(|value| Received {
            value,
            fresh: false,
        })
    }

    /// Takes the newest message and validates it. `None` only if nothing good
    /// was ever received.
    pub fn recv(&mut self, expect: &Expect) -> Result<Option<Received<T>>, BusError> {
        let m = self.inner.take_newest()?;
        Ok(self.judge(m, expect))
    }

    /// Waits (bounded by `until`) for a message of tick ≥ `expect.min_tick`
    /// from the expected sender, validates it and returns it; on timeout
    /// counts `missing` and returns the held value.
    pub fn wait<C: Clock>(
        &mut self,
        expect: &Expect,
        until: Nanos,
        clock: &C,
    ) -> Result<Option<Received<T>>, BusError> {
        let min_tick = expect.min_tick;
        let m = self
            .inner
            .wait_for(|m| m.tick() >= min_tick, until, clock)?;
        if m.is_none() {
            self.counts.missing += 1;
        }
        Ok(self.judge(m, expect))
    }

    /// Waits (bounded by `until`) for the message of exactly tick
    /// `expect.min_tick`: older ones are dropped, and a newer one (the
    /// sender ran ahead while this receiver was late) ends the wait and is
    /// kept for its own tick instead of being lost. `Some` only for a fresh,
    /// valid message of that tick; otherwise the tick is counted `missing`.
    pub fn wait_exact<C: Clock>(
        &mut self,
        expect: &Expect,
        until: Nanos,
        clock: &C,
    ) -> Result<Option<T>, BusError> {
        let tick = expect.min_tick;
        if let Some(a) = self.ahead {
            if a.tick() > tick {
                self.counts.missing += 1;
                return Ok(None);
            }
            self.ahead = None;
            if a.tick() == tick {
                return Ok(Some(a));
            }
        }
        loop {
            let Some(m) = self.inner.wait_for(|_| true, until, clock)? else {
                self.counts.missing += 1;
                return Ok(None);
            };
            if m.tick() < tick {
                // Too old for this tick, but if valid and newer than what is
                // held it becomes the held value (a late message is still
                // the freshest news of its sender).
                self.hold_if_newer(m, expect);
                continue;
            }
            return match self.judge(Some(m), expect) {
                Some(r) if r.fresh && r.value.tick() == tick => Ok(Some(r.value)),
                Some(r) if r.fresh && r.value.tick() > tick => {
                    self.ahead = Some(r.value);
                    self.counts.missing += 1;
                    Ok(None)
                }
                _ => Ok(None),
            };
        }
    }

    /// Validates an older message and holds it if it is newer than the
    /// held one; invalid ones are counted.
    fn hold_if_newer(&mut self, m: T, expect: &Expect) {
        if self.last_good.is_some_and(|l| l.tick() >= m.tick()) {
            return;
        }
        let old = Expect {
            min_tick: 0,
            ..*expect
        };
        let _ = self.judge(Some(m), &old);
    }

    /// Non-blocking [`Checked::wait_exact`]: the message of exactly tick
    /// `expect.min_tick` if it is here now. Does not count a miss.
    pub fn try_exact(&mut self, expect: &Expect) -> Result<Option<T>, BusError> {
        let tick = expect.min_tick;
        if let Some(a) = self.ahead {
            if a.tick() > tick {
                return Ok(None);
            }
            self.ahead = None;
            if a.tick() == tick {
                return Ok(Some(a));
            }
        }
        while let Some(m) = self.inner.try_recv()? {
            if m.tick() < tick {
                self.hold_if_newer(m, expect);
                continue;
            }
            match self.judge(Some(m), expect) {
                Some(r) if r.fresh && r.value.tick() == tick => return Ok(Some(r.value)),
                Some(r) if r.fresh && r.value.tick() > tick => {
                    self.ahead = Some(r.value);
                    return Ok(None);
                }
                _ => {}
            }
        }
        Ok(None)
    }

    /// Counts a tick whose message never came (after [`Checked::try_exact`] polling).
    pub fn count_missing(&mut self) {
        self.counts.missing += 1;
    }

    /// The last good value.
    pub fn last_good(&self) -> Option<&T> {
        self.last_good.as_ref()
    }
    /// Rejections so far, by kind.
    pub fn counts(&self) -> &ViolationCounts {
        &self.counts
    }
    /// The most recent rejection.
    pub fn last_violation(&self) -> Option<Violation> {
        self.last_violation
    }
    /// The wrapped subscriber.
    pub fn inner(&self) -> &S {
        &self.inner
    }

    /// The wrapped subscriber, mutably.
    pub fn inner_mut(&mut self) -> &mut S {
        &mut self.inner
    }
}
