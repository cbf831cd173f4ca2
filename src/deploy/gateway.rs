//! The gateway of one host: carries the executor frames that cross hosts
//! between the host's iceoryx2 services and Zenoh.
//!
//! It is one thread at normal priority, never a real-time one, and shares
//! nothing with the real-time threads but iceoryx2 services: an executor
//! publishes and polls its frames exactly as it does when every executor
//! is on one host. For every frame of a local executor that an executor of
//! another host reads, the gateway subscribes to its local service and puts
//! each frame on the Zenoh key `armada/<deployment>/frame/<executor>/<port>`;
//! for every frame of a remote executor that a local one reads, it
//! subscribes to that key and publishes each frame into the local service
//! of the same name, as if the remote executor were local. The engine then
//! validates the slots (writer, dof, finite values, newer tick), holds the
//! last good value and ages it as it does for any other executor.
//!
//! A frame is encoded slot by slot, little-endian ([`encode`]); a payload
//! that does not decode, or carries another number of slots than the
//! topology gives the frame, is counted and dropped. The gateway stamps
//! the frame with the moment it was published on this host (`sent_ns`,
//! this host's CLOCK_MONOTONIC): that is when it became available here,
//! which is what the executors' evidence of a late input needs; the
//! sender's stamp is kept only to measure the latency, which is meaningful
//! where both ends read one clock (hosts rehearsed on one machine).
//!
//! A deployment's `[link_faults]` (seed, `delay_ms`, `loss`) are injected
//! here, on the receiving side, before a frame is published: a frame the
//! seeded plan drops (a function of the seed, the frame and its tick) is
//! counted and not published; every other frame is held for `delay_ms`
//! first. The frames of a link stall (`stall_at_s`, `stall_ms`, by their
//! tick) are held until the first frame after the stall comes, then
//! released in order, ahead of it. What the engine then saw is in the
//! run's data flow, so `armada replay` reproduces it.
//!
//! Zenoh's subscriber queue is a ring of [`ZENOH_QUEUE`] frames: when the
//! gateway falls behind, the oldest frames are dropped and Zenoh's own
//! threads are never blocked. Zenoh publishers are `express` (not batched)
//! and drop rather than block under congestion.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use armada_plant::math::MAX_DOF;
use armada_runtime::bus::ipc::{FramePublisher, FrameSubscriber, IpcBus};
use armada_runtime::clock::monotonic_now_abs;
use armada_runtime::histogram::new_histogram;
use hdrhistogram::Histogram;
use zenoh::Wait;
use zenoh::handlers::RingChannel;

use crate::engine::frame_qos;
use crate::messages::Slot;
use crate::topology::{FrameId, Topology};

/// Frames Zenoh keeps per inbound subscription for the gateway.
pub const ZENOH_QUEUE: usize = 16;

/// How long the gateway sleeps when there was nothing to carry.
pub const POLL: Duration = Duration::from_micros(20);

/// Bytes of one encoded slot.
pub const SLOT_BYTES: usize = 8 + 4 + 4 + 8 + 8 + 4 * MAX_DOF * 8;

/// The Zenoh key of frame `f` of deployment `deployment`.
pub fn frame_key(deployment: &str, f: FrameId) -> String {
    format!("armada/{deployment}/{}", f.service())
}

/// Encodes `slots` into `out` (cleared first): a u32 slot count, then each
/// slot's fields little-endian.
pub fn encode(slots: &[Slot], out: &mut Vec<u8>) {
    out.clear();
    out.extend_from_slice(&(slots.len() as u32).to_le_bytes());
    for s in slots {
        out.extend_from_slice(&s.tick.to_le_bytes());
        out.extend_from_slice(&s.task.to_le_bytes());
        out.extend_from_slice(&s.dof.to_le_bytes());
        out.extend_from_slice(&s.sent_ns.to_le_bytes());
        out.extend_from_slice(&s.frame.to_le_bytes());
        for v in [&s.q, &s.dq, &s.x, &s.tau] {
            for x in v.iter() {
                out.extend_from_slice(&x.to_le_bytes());
            }
        }
    }
}

/// Decodes [`encode`]'s bytes into `out` (cleared first).
pub fn decode(b: &[u8], out: &mut Vec<Slot>) -> Result<(), &'static str> {
    out.clear();
    let n = b
        .get(..4)
        .map(|h| u32::from_le_bytes([h[0], h[1], h[2], h[3]]) as usize)
        .ok_or("shorter than its header")?;
    if b.len() != 4 + n * SLOT_BYTES {
        return Err("length does not match its slot count");
    }
    let mut at = 4;
    let mut take = |len: usize| {
        let s = &b[at..at + len];
        at += len;
        s
    };
    let u64_of = |s: &[u8]| u64::from_le_bytes(s.try_into().unwrap_or([0; 8]));
    let u32_of = |s: &[u8]| u32::from_le_bytes(s.try_into().unwrap_or([0; 4]));
    for _ in 0..n {
        let mut s = Slot {
            tick: u64_of(take(8)),
            task: u32_of(take(4)),
            dof: u32_of(take(4)),
            sent_ns: u64_of(take(8)),
            frame: u64_of(take(8)),
            ..Slot::default()
        };
        for v in [&mut s.q, &mut s.dq, &mut s.x, &mut s.tau] {
            for x in v.iter_mut() {
                *x = f64::from_bits(u64_of(take(8)));
            }
        }
        out.push(s);
    }
    Ok(())
}

/// What the gateway carried on one frame.
#[derive(Debug, Clone)]
pub struct FrameStats {
    /// `frame/<executor>/<port>`.
    pub frame: String,
    /// `out` (local → Zenoh) or `in` (Zenoh → local).
    pub direction: &'static str,
    pub frames: u64,
    /// Payloads that did not decode or had the wrong slot count.
    pub bad: u64,
    /// Frames Zenoh or iceoryx2 refused to take.
    pub send_errors: u64,
    /// Inbound: sender's stamp → published here, ns (one clock only).
    pub latency: Histogram<u64>,
    /// Inbound: frames the link-fault plan dropped.
    pub dropped: u64,
    /// Inbound: frames the link-fault plan held back before publishing.
    pub delayed: u64,
    /// Inbound: frames held by the plan's link stall.
    pub stalled: u64,
    /// Outbound: frames given up on because the host's records did not
    /// reach them while [`MAX_UNRECORDED`] newer ones waited (output
    /// commit; a records writer that stopped).
    pub unrecorded: u64,
}

impl FrameStats {
    fn new(f: FrameId, direction: &'static str) -> Self {
        Self {
            frame: f.service(),
            direction,
            frames: 0,
            bad: 0,
            send_errors: 0,
            latency: new_histogram(),
            dropped: 0,
            delayed: 0,
            stalled: 0,
            unrecorded: 0,
        }
    }

    /// Adds what a later run of the gateway carried on the same frame.
    pub fn absorb(&mut self, later: &FrameStats) {
        self.frames += later.frames;
        self.bad += later.bad;
        self.send_errors += later.send_errors;
        self.dropped += later.dropped;
        self.delayed += later.delayed;
        self.stalled += later.stalled;
        self.unrecorded += later.unrecorded;
        // Both histograms have the same bounds (`new_histogram`).
        let _ = self.latency.add(&later.latency);
    }

    /// As JSON for `summary.json`.
    pub fn to_json(&self) -> serde_json::Value {
        let h = &self.latency;
        let us = |q: f64| h.value_at_quantile(q) as f64 / 1e3;
        let mut v = serde_json::json!({
            "frame": self.frame,
            "direction": self.direction,
            "frames": self.frames,
            "bad": self.bad,
            "send_errors": self.send_errors,
        });
        if self.direction == "out" {
            v["unrecorded"] = serde_json::json!(self.unrecorded);
        }
        if self.direction == "in" {
            v["fault_dropped"] = serde_json::json!(self.dropped);
            v["fault_delayed"] = serde_json::json!(self.delayed);
            v["fault_stalled"] = serde_json::json!(self.stalled);
        }
        if self.direction == "in" && !h.is_empty() {
            v["latency_us"] = serde_json::json!({
                "p50": us(0.5), "p99": us(0.99), "p999": us(0.999), "max": h.max() as f64 / 1e3,
                "samples": h.len(),
            });
        }
        v
    }
}

/// What the gateway must carry.
#[derive(Debug, Clone)]
pub struct Plan {
    pub deployment: String,
    /// The local iceoryx2 run id.
    pub run_id: String,
    /// Local frames read on other hosts.
    pub outbound: Vec<FrameId>,
    /// Remote frames read on this host.
    pub inbound: Vec<FrameId>,
    /// Faults injected on inbound frames (`[link_faults]`).
    pub faults: Option<super::LinkFaults>,
    /// Output commit: a local frame of tick k leaves the host only once
    /// this is above k, i.e. once the host's records up to that frame are
    /// written ([`Written`]). None: frames leave as they come.
    pub written: Option<Written>,
}

/// How far a host's records are written: one more than the last tick whose
/// frames may leave the host. The records writer raises it; a gateway
/// forwards a frame of tick k once it is above k. So whatever another host
/// received from this one is in this host's records, even if it is killed
/// the next moment: a host that starts again, and a replay of the whole
/// deployment, see every output its peers used.
#[derive(Debug, Clone, Default)]
pub struct Written(pub Arc<std::sync::atomic::AtomicU64>);

impl Written {
    /// Frames of ticks up to `tick` may leave.
    pub fn through(&self, tick: u64) {
        self.0.fetch_max(tick + 1, Ordering::Release);
    }

    /// Whether the frame of tick `tick` may leave.
    pub fn allows(&self, tick: u64) -> bool {
        self.0.load(Ordering::Acquire) > tick
    }
}

impl Plan {
    /// The frames host executor `me` exchanges with the other executors
    /// (every other executor is on another host).
    pub fn for_executor(
        topo: &Topology,
        me: crate::topology::ExecutorId,
        deployment: &str,
        run_id: &str,
    ) -> Self {
        let outbound = topo
            .frames_of(me)
            .filter(|f| topo.consumers(*f).iter().any(|c| *c != me))
            .collect();
        let inbound = topo.upstream(me).to_vec();
        Self {
            deployment: deployment.to_owned(),
            run_id: run_id.to_owned(),
            outbound,
            inbound,
            faults: None,
            written: None,
        }
    }
}

/// A running gateway thread.
#[derive(Debug)]
pub struct Gateway {
    stop: Arc<AtomicBool>,
    handle: std::thread::JoinHandle<Result<Vec<FrameStats>, String>>,
}

impl Gateway {
    /// Starts the gateway thread; returns once its ports exist (or why they
    /// could not be made).
    pub fn start(session: zenoh::Session, topo: Topology, plan: Plan) -> Result<Self, String> {
        let stop = Arc::new(AtomicBool::new(false));
        let (tx, rx) = std::sync::mpsc::channel::<Result<(), String>>();
        let stop2 = stop.clone();
        let handle = std::thread::Builder::new()
            .name("armada-gateway".into())
            .spawn(move || run(&session, &topo, &plan, &stop2, &tx))
            .map_err(|e| format!("gateway thread: {e}"))?;
        match rx.recv_timeout(Duration::from_secs(30)) {
            Ok(Ok(())) => Ok(Self { stop, handle }),
            Ok(Err(e)) => {
                let _ = handle.join();
                Err(e)
            }
            Err(_) => {
                stop.store(true, Ordering::SeqCst);
                Err("gateway did not set up its ports within 30 s".into())
            }
        }
    }

    /// Whether the gateway thread has ended (stopped, failed or panicked).
    pub fn is_finished(&self) -> bool {
        self.handle.is_finished()
    }

    /// Stops the gateway; what it carried.
    pub fn stop(self) -> Result<Vec<FrameStats>, String> {
        self.stop.store(true, Ordering::SeqCst);
        self.handle
            .join()
            .map_err(|_| "gateway thread panicked".to_string())?
    }
}

type ZSub = zenoh::pubsub::Subscriber<zenoh::handlers::RingChannelHandler<zenoh::sample::Sample>>;

struct Out {
    sub: FrameSubscriber<Slot>,
    publisher: zenoh::pubsub::Publisher<'static>,
    stats: FrameStats,
    /// Frames read whose records are not written yet: (tick, encoded).
    waiting: std::collections::VecDeque<(u64, Vec<u8>)>,
    /// Buffers of frames sent, for the next ones.
    spare: Vec<Vec<u8>>,
}

/// Most frames a gateway keeps waiting for the host's records (output
/// commit); beyond, the oldest is given up on and counted.
pub const MAX_UNRECORDED: usize = 1024;

impl Out {
    /// Sends the frames waiting that `written` lets leave, oldest first.
    fn send_due(&mut self, written: Option<&Written>) -> bool {
        while self.waiting.len() > MAX_UNRECORDED {
            if let Some((_, frame)) = self.waiting.pop_front() {
                self.stats.unrecorded += 1;
                self.spare.push(frame);
            }
        }
        let mut sent = false;
        while let Some((tick, _)) = self.waiting.front() {
            if written.is_some_and(|w| !w.allows(*tick)) {
                break;
            }
            let Some((_, frame)) = self.waiting.pop_front() else {
                break;
            };
            sent = true;
            self.stats.frames += 1;
            if self.publisher.put(frame.as_slice()).wait().is_err() {
                self.stats.send_errors += 1;
            }
            self.spare.push(frame);
        }
        sent
    }
}

/// The due time of a frame held by a link stall until the stall ends.
const STALLED: u64 = u64::MAX;

struct In {
    sub: ZSub,
    publisher: FramePublisher<Slot>,
    slots: usize,
    stats: FrameStats,
    name: String,
    /// Frames the fault plan holds back: (due, slots), oldest first.
    held: std::collections::VecDeque<(u64, Vec<Slot>)>,
}

impl In {
    /// Publishes `slots` into the local service, stamped `now`.
    fn publish(&mut self, slots: &[Slot], now: u64) {
        let sent = slots.first().map_or(0, |s| s.sent_ns);
        let restamped = |k: usize| Slot {
            sent_ns: now,
            ..slots[k]
        };
        if self.publisher.send_from_fn(restamped).is_err() {
            self.stats.send_errors += 1;
            return;
        }
        if sent > 0 && now >= sent {
            self.stats.latency.saturating_record(now - sent);
        }
    }
}

/// Makes timed sleeps of this (normal-priority) thread end close to when
/// asked: the default timer slack of 50 µs would add that much latency to
/// every frame that comes while the gateway sleeps.
pub fn tight_timer_slack() {
    // SAFETY: PR_SET_TIMERSLACK takes a value in ns and affects only the
    // calling thread.
    unsafe {
        libc::prctl(libc::PR_SET_TIMERSLACK, 1_000 as libc::c_ulong, 0, 0, 0);
    }
}

fn run(
    session: &zenoh::Session,
    topo: &Topology,
    plan: &Plan,
    stop: &AtomicBool,
    ready: &std::sync::mpsc::Sender<Result<(), String>>,
) -> Result<Vec<FrameStats>, String> {
    let setup = || -> Result<(IpcBus, Vec<Out>, Vec<In>), String> {
        let bus = IpcBus::new(&plan.run_id).map_err(|e| format!("gateway: {e}"))?;
        let mut outs = Vec::new();
        for &f in &plan.outbound {
            let key = frame_key(&plan.deployment, f);
            // The gateway's own subscriber buffers the most the service
            // allows: starved for a while, it forwards the backlog.
            let mut qos = frame_qos(topo, f);
            qos.buffer = qos.max_buffer;
            let sub = bus
                .frame_subscriber::<Slot>(&f.service(), &qos)
                .map_err(|e| format!("gateway: {e}"))?;
            let publisher = session
                .declare_publisher(key.clone())
                .express(true)
                .congestion_control(zenoh::qos::CongestionControl::Drop)
                .wait()
                .map_err(|e| format!("gateway: zenoh publisher {key}: {e}"))?;
            outs.push(Out {
                sub,
                publisher,
                stats: FrameStats::new(f, "out"),
                waiting: std::collections::VecDeque::new(),
                spare: Vec::new(),
            });
        }
        let mut ins = Vec::new();
        for &f in &plan.inbound {
            let key = frame_key(&plan.deployment, f);
            let sub = session
                .declare_subscriber(key.clone())
                .with(RingChannel::new(ZENOH_QUEUE))
                .wait()
                .map_err(|e| format!("gateway: zenoh subscriber {key}: {e}"))?;
            let slots = topo.slots(f);
            let publisher = bus
                .frame_publisher::<Slot>(&f.service(), &frame_qos(topo, f), slots)
                .map_err(|e| format!("gateway: {e}"))?;
            ins.push(In {
                sub,
                publisher,
                slots,
                stats: FrameStats::new(f, "in"),
                name: f.service(),
                held: std::collections::VecDeque::new(),
            });
        }
        Ok((bus, outs, ins))
    };
    let (_bus, mut outs, mut ins) = match setup() {
        Ok(v) => {
            let _ = ready.send(Ok(()));
            v
        }
        Err(e) => {
            let _ = ready.send(Err(e.clone()));
            return Err(e);
        }
    };
    tight_timer_slack();
    let mut slots: Vec<Slot> = Vec::with_capacity(64);
    while !stop.load(Ordering::Relaxed) {
        let mut busy = false;
        for o in &mut outs {
            loop {
                let mut frame = o.spare.pop().unwrap_or_default();
                let got = o.sub.receive_with(|s| {
                    encode(s, &mut frame);
                    s.first().map_or(0, |s| s.frame)
                });
                match got {
                    Ok(Some(tick)) => {
                        busy = true;
                        o.waiting.push_back((tick, frame));
                    }
                    Ok(None) => {
                        o.spare.push(frame);
                        break;
                    }
                    Err(_) => {
                        o.stats.send_errors += 1;
                        break;
                    }
                }
            }
            busy |= o.send_due(plan.written.as_ref());
        }
        for i in &mut ins {
            while let Ok(Some(sample)) = i.sub.try_recv() {
                busy = true;
                i.stats.frames += 1;
                let bytes = sample.payload().to_bytes();
                if decode(&bytes, &mut slots).is_err() || slots.len() != i.slots {
                    i.stats.bad += 1;
                    continue;
                }
                let now = monotonic_now_abs();
                let tick = slots.first().map_or(0, |s| s.frame);
                match &plan.faults {
                    Some(f) if f.drops(&i.name, tick) => i.stats.dropped += 1,
                    Some(f) if f.stalls(tick) => {
                        i.stats.stalled += 1;
                        i.held.push_back((STALLED, slots.clone()));
                    }
                    Some(f) => {
                        // The first frame after a stall releases its
                        // backlog, in order, ahead of itself.
                        let due = now + f.delay_ns;
                        for h in i.held.iter_mut().filter(|h| h.0 == STALLED) {
                            h.0 = due;
                        }
                        if f.delay_ns > 0 {
                            i.stats.delayed += 1;
                        }
                        if i.held.is_empty() && f.delay_ns == 0 {
                            i.publish(&slots, now);
                        } else {
                            i.held.push_back((due, slots.clone()));
                        }
                    }
                    None => i.publish(&slots, now),
                }
            }
            let now = monotonic_now_abs();
            while i.held.front().is_some_and(|(due, _)| *due <= now) {
                if let Some((_, s)) = i.held.pop_front() {
                    i.publish(&s, now);
                }
            }
        }
        if !busy {
            std::thread::sleep(POLL);
        }
    }
    Ok(outs
        .into_iter()
        .map(|o| o.stats)
        .chain(ins.into_iter().map(|i| i.stats))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_frame_encodes_and_decodes_bit_for_bit() {
        let mut a = Slot {
            tick: 41,
            task: (3 << 24) | 2,
            dof: 2,
            sent_ns: 123_456_789,
            frame: 42,
            ..Slot::default()
        };
        a.q[0] = -0.5;
        a.dq[1] = f64::MIN_POSITIVE;
        a.x[0] = 1e300;
        a.tau[6] = f64::NAN;
        let b = Slot {
            tick: 7,
            ..Slot::default()
        };
        let mut buf = Vec::new();
        encode(&[a, b], &mut buf);
        assert_eq!(buf.len(), 4 + 2 * SLOT_BYTES);
        let mut out = Vec::new();
        decode(&buf, &mut out).expect("decodes");
        assert_eq!(out.len(), 2);
        assert_eq!(out[1], b);
        assert_eq!(out[0].tick, 41);
        assert_eq!(out[0].task, a.task);
        assert_eq!(out[0].sent_ns, a.sent_ns);
        assert_eq!(out[0].frame, 42);
        assert_eq!(out[0].q[0], -0.5);
        assert_eq!(out[0].dq[1], f64::MIN_POSITIVE);
        assert_eq!(out[0].x[0], 1e300);
        assert!(
            out[0].tau[6].is_nan(),
            "a NaN crosses as it is: the engine rejects it"
        );
    }

    #[test]
    fn a_truncated_or_padded_payload_is_refused() {
        let mut buf = Vec::new();
        encode(&[Slot::default()], &mut buf);
        let mut out = Vec::new();
        assert!(decode(&buf[..buf.len() - 1], &mut out).is_err());
        let mut longer = buf.clone();
        longer.push(0);
        assert!(decode(&longer, &mut out).is_err());
        assert!(decode(&[1, 0], &mut out).is_err());
    }
}
