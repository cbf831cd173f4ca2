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
//! drift measured so far (across up to [`BASELINE`] windows, so one
//! window whose messages all came late moves it little): the offset less
//! the link's smallest latency, the same bias the start had. It then sets its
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

/// Windows the drift is measured across: the slope from the oldest of the
/// last this many windows' estimates to the newest. Each estimate is off by
/// its window's least latency, so over n windows the drift is off by at
/// most the latency's spread over n seconds (from 1 s after the start on),
/// and a rate that changes shows within half a minute.
pub const BASELINE: usize = 30;

/// Most a host's schedule moves in one tick, ns: 1 µs a 1 ms tick is a
/// rate change of 1000 ppm, far more than clocks drift.
pub const SLEW_NS: i64 = 1_000;

enum Role {
    Leads,
    Follows {
        /// Kept for its declaration; its callback stamps each message.
        _sub: zenoh::pubsub::Subscriber<()>,
        /// (arrival, payload) of each message, stamped on arrival.
        got: crossbeam::channel::Receiver<(u64, Vec<u8>)>,
        /// (leader tick, offset the message gives less the schedule's
        /// offset then): how much later this host's tick would start
        /// unsteered, low by the message's latency.
        window: Vec<(u64, i64)>,
        /// The last [`BASELINE`] windows' estimates of that, each at its
        /// window's first tick, oldest first.
        history: std::collections::VecDeque<(u64, f64)>,
        /// How much it grows a tick, ns (the clocks' drift).
        slope: f64,
    },
}

/// The leader's host's side (says where its schedule is) or another
/// host's (follows it).
pub struct TickClock<'a> {
    role: Role,
    /// Every host says where its schedule is, so that a host that starts
    /// again while the others run can join them ([`join`]).
    publisher: zenoh::pubsub::Publisher<'static>,
    sent: Option<Instant>,
    /// This host's tick 0, CLOCK_MONOTONIC ns, and its executor's period,
    /// ns, once the start is known.
    start: Option<(u64, u64)>,
    steering: &'a Steering,
    steer: bool,
    skew_ppm: i64,
    messages: u64,
    unreadable: u64,
    /// One a window: `{tick, offset_us, applied_us, drift_ppm, message}`.
    estimates: Vec<Value>,
}

impl std::fmt::Debug for TickClock<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TickClock")
            .field("start", &self.start)
            .field("steer", &self.steer)
            .field("skew_ppm", &self.skew_ppm)
            .field("messages", &self.messages)
            .finish_non_exhaustive()
    }
}

/// The key of host `host`'s clock messages in deployment `name`.
pub fn clock_key(name: &str, host: &str) -> String {
    format!("armada/{name}/ctl/clock/{host}")
}

fn clock_publisher(
    session: &zenoh::Session,
    deployment: &str,
    host: &str,
) -> Result<zenoh::pubsub::Publisher<'static>, String> {
    let key = clock_key(deployment, host);
    session
        .declare_publisher(key.clone())
        .express(true)
        .congestion_control(zenoh::qos::CongestionControl::Drop)
        .wait()
        .map_err(|e| format!("zenoh publisher {key}: {e}"))
}

/// A subscriber, and the messages its callback stamped.
type Stamped = (
    zenoh::pubsub::Subscriber<()>,
    crossbeam::channel::Receiver<(u64, Vec<u8>)>,
);

/// A subscriber to `key` whose callback stamps each message as it comes
/// (CLOCK_MONOTONIC ns): read later from a supervising loop (every 10 ms),
/// a message would look up to 10 ms late.
fn stamped(session: &zenoh::Session, key: String) -> Result<Stamped, String> {
    let (tx, got) = crossbeam::channel::bounded(64);
    let sub = session
        .declare_subscriber(key.clone())
        .callback(move |sample| {
            let arrival = monotonic_now_abs();
            let _ = tx.try_send((arrival, sample.payload().to_bytes().into_owned()));
        })
        .wait()
        .map_err(|e| format!("zenoh subscriber {key}: {e}"))?;
    Ok((sub, got))
}

impl<'a> TickClock<'a> {
    /// The leader's host's side.
    pub fn leads(
        session: &zenoh::Session,
        deployment: &str,
        host: &str,
        steering: &'a Steering,
        skew_ppm: i64,
    ) -> Result<Self, String> {
        let publisher = clock_publisher(session, deployment, host)?;
        Ok(Self::new(Role::Leads, publisher, steering, false, skew_ppm))
    }

    /// Another host's side (`host`, following `leader_host`): subscribes
    /// before the start, so the first message is not missed.
    pub fn follows(
        session: &zenoh::Session,
        deployment: &str,
        (host, leader_host): (&str, &str),
        steering: &'a Steering,
        steer: bool,
        skew_ppm: i64,
    ) -> Result<Self, String> {
        let publisher = clock_publisher(session, deployment, host)?;
        let (_sub, got) = stamped(session, clock_key(deployment, leader_host))?;
        Ok(Self::new(
            Role::Follows {
                _sub,
                got,
                window: Vec::with_capacity(WINDOW),
                history: std::collections::VecDeque::with_capacity(BASELINE + 1),
                slope: 0.0,
            },
            publisher,
            steering,
            steer,
            skew_ppm,
        ))
    }

    fn new(
        role: Role,
        publisher: zenoh::pubsub::Publisher<'static>,
        steering: &'a Steering,
        steer: bool,
        skew_ppm: i64,
    ) -> Self {
        Self {
            role,
            publisher,
            sent: None,
            start: None,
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
        self.start = Some((t0, period_ns.max(1)));
    }

    /// Says where this host's schedule is when due and, on a host that
    /// follows, reads the leader's host's messages; off the real-time
    /// threads, from the host's supervising loop.
    pub fn tend(&mut self) {
        let now = monotonic_now_abs();
        let Some((t0, period)) = self.start.filter(|&(t0, _)| now >= t0) else {
            return;
        };
        let applied = self.steering.applied_ns.load(Ordering::Relaxed);
        if self.sent.is_none_or(|s| s.elapsed() >= CLOCK_EVERY) {
            self.sent = Some(Instant::now());
            let since = (now as i64 - t0 as i64 - applied).max(0) as u64;
            let k = since / period;
            let into = since - k * period;
            let _ = self.publisher.put(format!("clock {k} {into}")).wait();
        }
        match &mut self.role {
            Role::Leads => {}
            Role::Follows {
                got,
                window,
                history,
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
                    let (at_first, chosen) = window
                        .iter()
                        .map(|&(ki, u)| (u as f64 - *slope * (ki - first) as f64, (ki, u)))
                        .fold((f64::MIN, (first, 0)), |a, b| if b.0 > a.0 { b } else { a });
                    window.clear();
                    history.push_back((first, at_first));
                    if history.len() > BASELINE {
                        history.pop_front();
                    }
                    if let (Some(&(k_old, u_old)), Some(&(k_new, u_new))) =
                        (history.front(), history.back())
                        && k_new > k_old
                    {
                        *slope = (u_new - u_old) / (k_new - k_old) as f64;
                    }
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
                        // The message it rests on, as it came and unsteered
                        // (`applied_us` not added): low by that message's
                        // latency alone, nothing moved by the drift.
                        "message": {
                            "tick": chosen.0,
                            "offset_us": chosen.1 as f64 / 1e3,
                        },
                    }));
                }
            }
        }
    }

    /// For `summary.json`.
    pub fn to_json(&self) -> Value {
        let role = match self.role {
            Role::Leads => "says where its schedule is",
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

/// How long a host that starts again listens to the other hosts' clock
/// messages once the first has come ([`join`]).
pub const JOIN_LISTEN: Duration = Duration::from_millis(350);

/// The tick 0 of a host that starts while the others run (it died and
/// starts again), CLOCK_MONOTONIC ns, from the clock messages of the hosts
/// `others`. A message `clock <k> <ns>` says its sender's tick k began ns
/// before it was sent, so this host's tick 0 (of period `period_ns`) is k
/// periods before (arrival − ns), late by the message's latency; of the
/// estimates heard for [`JOIN_LISTEN`] after the first, the earliest is
/// kept (the least delayed: the same bias as the start's). Gives up after
/// `timeout`, or when `stop` is set. Also returns a note for
/// `summary.json`.
pub fn join(
    session: &zenoh::Session,
    deployment: &str,
    others: &[&str],
    period_ns: u64,
    timeout: Duration,
    stop: &std::sync::atomic::AtomicBool,
) -> Result<(u64, Value), String> {
    let subs = others
        .iter()
        .map(|h| stamped(session, clock_key(deployment, h)))
        .collect::<Result<Vec<_>, _>>()?;
    let began = Instant::now();
    let mut first: Option<Instant> = None;
    let mut estimates: Vec<u64> = Vec::new();
    let mut unreadable = 0u64;
    loop {
        for (_, got) in &subs {
            while let Ok((arrival, payload)) = got.try_recv() {
                let Some((k, into)) = parse(&String::from_utf8_lossy(&payload)) else {
                    unreadable += 1;
                    continue;
                };
                let before = k.saturating_mul(period_ns).saturating_add(into);
                if let Some(t0) = arrival.checked_sub(before) {
                    estimates.push(t0);
                    first.get_or_insert_with(Instant::now);
                }
            }
        }
        if first.is_some_and(|f| f.elapsed() >= JOIN_LISTEN) {
            break;
        }
        if began.elapsed() >= timeout {
            return Err(format!(
                "no clock message from another host ({}) within {} s",
                others.join(", "),
                timeout.as_secs()
            ));
        }
        if stop.load(Ordering::SeqCst) {
            return Err("stopped while joining the other hosts' clock".into());
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let t0 = estimates.iter().copied().min().unwrap_or(0);
    let latest = estimates.iter().copied().max().unwrap_or(0);
    Ok((
        t0,
        json!({
            "joined": others,
            "messages": estimates.len(),
            "unreadable": unreadable,
            "spread_us": (latest - t0) as f64 / 1e3,
        }),
    ))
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
