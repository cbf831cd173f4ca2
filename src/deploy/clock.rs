//! Keeping a host's ticks on the leader's host's ticks for the whole run.
//!
//! The start gives every host its tick 0 once ([`super::host`]); after
//! that each host counts periods on its own clock, and two clocks drift
//! apart by their rates' difference (tens of ppm between real machines:
//! 1 ms in 50 s at 20 ppm). So the leader's host says where its schedule
//! is every [`CLOCK_EVERY`] on `armada/<deployment>/ctl/clock`: its tick k
//! and how far into that tick it is (`clock <k> <ns>`). Every other host
//! turns each message into an estimate of how much later its own tick k
//! would start, unsteered, than the leader's: its own start of tick k
//! minus (arrival − ns into the tick). Each estimate is low by that
//! message's latency, so every [`WINDOW`] messages it keeps the highest
//! (the least delayed), each first moved to the window's first tick by the
//! drift measured between the previous windows: the offset less the
//! link's smallest latency, the same bias the start had. It then sets its
//! schedule's offset ([`armada_runtime::Steering`], reached at most
//! [`SLEW_NS`] a tick) to minus that estimate as it will be in the middle
//! of the next window, so its ticks stay where the start put them, within
//! half a window's drift (10 µs at 20 ppm) plus the latency's spread.
//!
//! `steer_clock = false` in the deployment keeps the estimates and leaves
//! the schedule alone (to see the drift). A host's `clock_skew_ppm` (fault
//! plan) makes its executor's period that much longer or shorter, as a
//! host whose oscillator is off.

use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use armada_runtime::Steering;
use armada_runtime::clock::monotonic_now_abs;
use serde_json::{Value, json};
use zenoh::Wait;

/// How often the leader's host says where its schedule is.
pub const CLOCK_EVERY: Duration = Duration::from_millis(100);

/// Messages per offset estimate (one estimate a second).
pub const WINDOW: usize = 10;

/// Most a host's schedule moves in one tick, ns: 1 µs a 1 ms tick is a
/// rate change of 1000 ppm, far more than clocks drift.
pub const SLEW_NS: i64 = 1_000;

enum Role {
    Leads {
        publisher: zenoh::pubsub::Publisher<'static>,
        sent: Option<Instant>,
    },
    Follows {
        /// Kept for its declaration; its callback stamps each message.
        _sub: zenoh::pubsub::Subscriber<()>,
        /// (arrival, payload) of each message, stamped on arrival.
        got: crossbeam::channel::Receiver<(u64, Vec<u8>)>,
        /// (leader tick, offset the message gives less the schedule's
        /// offset then): how much later this host's tick would start
        /// unsteered, low by the message's latency.
        window: Vec<(u64, i64)>,
        /// The last window's estimate of that, at its first tick.
        last: Option<(u64, f64)>,
        /// How much it grows a tick, ns (the clocks' drift).
        slope: f64,
    },
}

/// The leader's host's side (says where its schedule is) or another
/// host's (follows it).
pub struct TickClock<'a> {
    role: Role,
    /// This host's tick 0, CLOCK_MONOTONIC ns, and its executor's period.
    t0: u64,
    period_ns: u64,
    steering: &'a Steering,
    steer: bool,
    skew_ppm: i64,
    messages: u64,
    unreadable: u64,
    /// One a window: `{tick, offset_us, applied_us}`.
    estimates: Vec<Value>,
}

impl std::fmt::Debug for TickClock<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TickClock")
            .field("t0", &self.t0)
            .field("period_ns", &self.period_ns)
            .field("steer", &self.steer)
            .field("skew_ppm", &self.skew_ppm)
            .field("messages", &self.messages)
            .finish_non_exhaustive()
    }
}

/// The key of the clock messages of deployment `name`.
pub fn clock_key(name: &str) -> String {
    format!("armada/{name}/ctl/clock")
}

impl<'a> TickClock<'a> {
    /// The leader's host's side; `period_ns` is its executor's period.
    pub fn leads(
        session: &zenoh::Session,
        deployment: &str,
        steering: &'a Steering,
        skew_ppm: i64,
    ) -> Result<Self, String> {
        let key = clock_key(deployment);
        let publisher = session
            .declare_publisher(key.clone())
            .express(true)
            .congestion_control(zenoh::qos::CongestionControl::Drop)
            .wait()
            .map_err(|e| format!("zenoh publisher {key}: {e}"))?;
        Ok(Self::new(
            Role::Leads {
                publisher,
                sent: None,
            },
            steering,
            false,
            skew_ppm,
        ))
    }

    /// Another host's side: subscribes before the start, so the first
    /// message is not missed.
    pub fn follows(
        session: &zenoh::Session,
        deployment: &str,
        steering: &'a Steering,
        steer: bool,
        skew_ppm: i64,
    ) -> Result<Self, String> {
        let key = clock_key(deployment);
        // Stamped in Zenoh's own thread as it comes: read later from the
        // supervising loop (every 10 ms), a message would look up to 10 ms
        // late, in step with the loops of both hosts.
        let (tx, got) = crossbeam::channel::bounded(64);
        let _sub = session
            .declare_subscriber(key.clone())
            .callback(move |sample| {
                let arrival = monotonic_now_abs();
                let _ = tx.try_send((arrival, sample.payload().to_bytes().into_owned()));
            })
            .wait()
            .map_err(|e| format!("zenoh subscriber {key}: {e}"))?;
        Ok(Self::new(
            Role::Follows {
                _sub,
                got,
                window: Vec::with_capacity(WINDOW),
                last: None,
                slope: 0.0,
            },
            steering,
            steer,
            skew_ppm,
        ))
    }

    fn new(role: Role, steering: &'a Steering, steer: bool, skew_ppm: i64) -> Self {
        Self {
            role,
            t0: 0,
            period_ns: 1,
            steering,
            steer,
            skew_ppm,
            messages: 0,
            unreadable: 0,
            estimates: Vec::new(),
        }
    }

    /// Once the start is known: this host's tick 0 and executor period.
    pub fn started(&mut self, t0: u64, period_ns: u64) {
        self.t0 = t0;
        self.period_ns = period_ns.max(1);
    }

    /// Sends (leader) or reads (others) what is due; off the real-time
    /// threads, from the host's supervising loop.
    pub fn tend(&mut self) {
        let now = monotonic_now_abs();
        if self.t0 == 0 || now < self.t0 {
            return;
        }
        let applied = self.steering.applied_ns.load(Ordering::Relaxed);
        let (t0, period) = (self.t0, self.period_ns);
        match &mut self.role {
            Role::Leads { publisher, sent } => {
                if sent.is_some_and(|s| s.elapsed() < CLOCK_EVERY) {
                    return;
                }
                *sent = Some(Instant::now());
                let since = (now as i64 - t0 as i64 - applied).max(0) as u64;
                let k = since / period;
                let into = since - k * period;
                if publisher.put(format!("clock {k} {into}")).wait().is_ok() {
                    self.messages += 1;
                }
            }
            Role::Follows {
                got,
                window,
                last,
                slope,
                ..
            } => {
                let mut came = Vec::new();
                while let Ok((arrival, payload)) = got.try_recv() {
                    match parse(&String::from_utf8_lossy(&payload)) {
                        Some((k, into)) => came.push((k, arrival as i64 - into as i64)),
                        None => self.unreadable += 1,
                    }
                }
                for (k, leader_start) in came {
                    self.messages += 1;
                    // Where this host's tick k starts unsteered, less where
                    // the leader's did (plus that message's latency).
                    window.push((k, (t0 + k * period) as i64 - leader_start));
                    if window.len() < WINDOW {
                        continue;
                    }
                    // The least delayed message, each moved back to the
                    // window's first tick by the drift measured so far
                    // (else, with the clocks drifting, the window's first
                    // or last message would stand for it, whichever the
                    // drift favours).
                    let (first, end) = (window[0].0, k);
                    let at_first = window
                        .iter()
                        .map(|&(ki, u)| u as f64 - *slope * (ki - first) as f64)
                        .fold(f64::MIN, f64::max);
                    window.clear();
                    if let Some((k_prev, u_prev)) = *last
                        && first > k_prev
                    {
                        *slope = (at_first - u_prev) / (first - k_prev) as f64;
                    }
                    *last = Some((first, at_first));
                    let unsteered = at_first + *slope * (end - first) as f64;
                    let applied = self.steering.applied_ns.load(Ordering::Relaxed);
                    if self.steer {
                        // Aim at the middle of the next window: the offset
                        // then stays within half a window's drift of 0.
                        let ahead = *slope * (end - first) as f64 / 2.0;
                        self.steering
                            .target_ns
                            .store(-(unsteered + ahead).round() as i64, Ordering::Relaxed);
                    }
                    self.estimates.push(json!({
                        "tick": end,
                        "offset_us": (unsteered + applied as f64) / 1e3,
                        "applied_us": applied as f64 / 1e3,
                        "drift_ppm": *slope * 1e6 / period as f64,
                    }));
                }
            }
        }
    }

    /// For `summary.json`.
    pub fn to_json(&self) -> Value {
        let role = match self.role {
            Role::Leads { .. } => "says where its schedule is",
            Role::Follows { .. } => "follows the leader's host",
        };
        json!({
            "role": role,
            "steer": self.steer,
            "skew_ppm": self.skew_ppm,
            "messages": self.messages,
            "unreadable": self.unreadable,
            "estimates": self.estimates,
            "applied_us": self.steering.applied_ns.load(Ordering::Relaxed) as f64 / 1e3,
        })
    }
}

/// `clock <k> <ns>` → (k, ns).
fn parse(text: &str) -> Option<(u64, u64)> {
    let mut w = text.strip_prefix("clock ")?.split(' ');
    let k = w.next()?.parse().ok()?;
    let into = w.next()?.parse().ok()?;
    w.next().is_none().then_some((k, into))
}

#[cfg(test)]
mod tests {
    use super::parse;

    #[test]
    fn a_clock_message_reads_back_and_anything_else_is_refused() {
        assert_eq!(parse("clock 1500 23000"), Some((1500, 23000)));
        for bad in [
            "clock 1500",
            "clock 1500 x",
            "clock 1 2 3",
            "start 10",
            "",
            "clock -1 0",
        ] {
            assert_eq!(parse(bad), None, "{bad:?}");
        }
    }
}
