//! Edge latency at 1 kHz: a Zenoh edge between two hosts next to a local
//! iceoryx2 edge on the sending host, in the same run
//! (`armada net-bench`, driven by `tools/net-bench.sh`).
//!
//! The sender, a real-time thread when the host grants it, wakes every
//! millisecond on CLOCK_MONOTONIC, stamps a one-slot frame with the time,
//! publishes it into a local iceoryx2 service and puts it on Zenoh,
//! encoded as the gateway encodes frames. A local reader thread polls the
//! iceoryx2 service, and the receiver on the other host polls its Zenoh
//! subscription, both exactly as the gateway polls (sleeping
//! [`super::gateway::POLL`] when idle). Each records receive time minus
//! the stamp: one clock only, so both ends must run on one machine (network
//! namespaces). The histograms cover the same ticks.
//!
//! With `via_tunnel` the receiver instead polls the same iceoryx2 service
//! in an iceoryx2 domain of its own, into which iceoryx2's Zenoh link
//! tunnel (`iox2 link tunnel zenoh`, one process per side, configured by
//! `tools/tunnel-bench.sh`) carries the sender's frames.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use armada_runtime::bus::ipc::IpcQos;
use armada_runtime::bus::ipc::{FrameSubscriber, IpcBus, set_domain};
use armada_runtime::clock::{monotonic_now_abs, sleep_until_abs};
use armada_runtime::histogram::new_histogram;
use armada_runtime::rt::{RtMode, RtRequest, apply_to_current_thread};
use hdrhistogram::Histogram;
use serde_json::{Value, json};
use zenoh::Wait;
use zenoh::handlers::RingChannel;

use super::gateway::{POLL, decode, encode};
use super::zconf;
use crate::messages::Slot;

/// One side of the bench.
#[derive(Debug, Clone)]
pub struct BenchConfig {
    /// `send` or `receive`.
    pub send: bool,
    pub key: String,
    pub listen: Vec<String>,
    pub connect: Vec<String>,
    pub ticks: u64,
    pub rt: RtMode,
    /// Receive through iceoryx2's Zenoh link tunnel (see the module docs).
    pub via_tunnel: bool,
}

/// The bench's frame service and its settings (both sides, and both ends
/// of a tunnel, open it alike). A tunnel bridges both ways: it opens a
/// publisher and a subscriber of its own on each side.
const BENCH_SERVICE: &str = "bench/local";
const BENCH_QOS: IpcQos = IpcQos {
    max_publishers: 2,
    max_subscribers: 3,
    buffer: 4,
    max_buffer: 4,
    history: 1,
    max_nodes: 6,
};

/// The iceoryx2 domains of the sending and (through a tunnel) receiving
/// side of bench `key`: (prefix, root).
pub fn bench_domains(key: &str) -> [(String, String); 2] {
    [
        super::host::ipc_domain("bench", key),
        super::host::ipc_domain("bench", &format!("{key}-rx")),
    ]
}

/// CPU time of this process so far (every thread, Zenoh's included), ms.
fn process_cpu_ms() -> f64 {
    // SAFETY: getrusage writes into the zeroed struct it is given.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: RUSAGE_SELF with a valid pointer.
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) };
    let ms = |t: libc::timeval| t.tv_sec as f64 * 1e3 + t.tv_usec as f64 / 1e3;
    ms(u.ru_utime) + ms(u.ru_stime)
}

/// The tick of the last frame: it tells the receiver to stop.
const LAST: u64 = u64::MAX;

fn percentiles(h: &Histogram<u64>) -> Value {
    let us = |q: f64| h.value_at_quantile(q) as f64 / 1e3;
    json!({
        "samples": h.len(),
        "p50_us": us(0.5), "p99_us": us(0.99), "p999_us": us(0.999),
        "max_us": h.max() as f64 / 1e3,
    })
}

/// What a receiver saw arrive: how many frames, and its longest silence
/// (ticks missing between two frames, the tick before it, how long it
/// lasted), which shows how a path behaves when a peer on it dies.
#[derive(Debug, Default)]
struct Arrivals {
    frames: u64,
    last: Option<(u64, u64)>,
    gap: (u64, u64, u64),
}

impl Arrivals {
    /// The frame of `tick` arrived at `now` (CLOCK_MONOTONIC ns).
    fn arrived(&mut self, tick: u64, now: u64) {
        self.frames += 1;
        if let Some((t, at)) = self.last {
            let missing = tick.saturating_sub(t + 1);
            if missing > self.gap.0 {
                self.gap = (missing, t, now.saturating_sub(at));
            }
        }
        self.last = Some((tick, now));
    }

    fn json(&self) -> Value {
        json!({
            "frames": self.frames,
            "longest_gap": { "ticks": self.gap.0, "after_tick": self.gap.1,
                             "ms": self.gap.2 as f64 / 1e6 },
        })
    }
}

/// The bus run id of bench `key` (names its service on both sides).
fn bench_run_id(key: &str) -> String {
    format!("bench-{key}")
}

/// The receiving side through a tunnel: polls the bench service in its own
/// iceoryx2 domain, where the tunnel publishes what it carried, as the
/// gateway polls; says ready over Zenoh once the service is open.
fn receive_via_tunnel(
    cfg: &BenchConfig,
    local: LocalPort<FrameSubscriber<Slot>>,
    session: &zenoh::Session,
    ready: &str,
    limit: Instant,
) -> Result<Value, String> {
    let LocalPort {
        bus,
        port: mut sub,
        prefix,
        root,
    } = local;
    let hello = session
        .declare_publisher(ready)
        .wait()
        .map_err(|e| e.to_string())?;
    // SAFETY: PR_SET_TIMERSLACK affects only this thread.
    unsafe {
        libc::prctl(libc::PR_SET_TIMERSLACK, 1_000 as libc::c_ulong, 0, 0, 0);
    }
    let mut h = new_histogram();
    let mut arrivals = Arrivals::default();
    let mut said = Instant::now() - Duration::from_secs(1);
    let mut first = true;
    let result = loop {
        if Instant::now() >= limit {
            break Err("receiver: no end of the run within its time limit".to_string());
        }
        if first && said.elapsed() >= Duration::from_millis(50) {
            said = Instant::now();
            let _ = hello.put("ready").wait();
        }
        let mut busy = false;
        let mut ended = false;
        while let Ok(Some((tick, sent))) =
            sub.receive_with(|s| s.first().map_or((LAST, 0), |x| (x.tick, x.sent_ns)))
        {
            busy = true;
            first = false;
            if tick == LAST {
                ended = true;
                break;
            }
            let now = monotonic_now_abs();
            h.saturating_record(now.saturating_sub(sent));
            arrivals.arrived(tick, now);
        }
        if ended {
            break Ok(json!({
                "tunnel": percentiles(&h),
                "arrivals": arrivals.json(),
                "key": cfg.key,
                "process_cpu_ms": process_cpu_ms(),
                "poller_cpu_ms": armada_runtime::clock::thread_cpu_time() as f64 / 1e6,
            }));
        }
        if !busy {
            std::thread::sleep(POLL);
        }
    };
    drop(sub);
    drop(bus);
    armada_runtime::bus::ipc::remove_domain(&prefix, &root);
    result
}

/// A port of the bench service in one side's iceoryx2 domain, with its node.
struct LocalPort<P> {
    bus: IpcBus,
    port: P,
    prefix: String,
    root: String,
}

/// Opens the bench service in side `rx`'s domain (the receiver's through a
/// tunnel, else the sender's) and a port of it with `open`. Done before
/// the Zenoh session, so the service exists with the bench's settings
/// before a tunnel, which creates a service it learns of with settings of
/// its own, can make it.
fn open_local<P>(
    cfg: &BenchConfig,
    rx: bool,
    open: impl FnOnce(&IpcBus) -> Result<P, armada_runtime::bus::BusError>,
) -> Result<LocalPort<P>, String> {
    let [tx_domain, rx_domain] = bench_domains(&cfg.key);
    let (prefix, root) = if rx { rx_domain } else { tx_domain };
    set_domain(&prefix, &root).map_err(|e| e.to_string())?;
    let bus = IpcBus::new(&bench_run_id(&cfg.key)).map_err(|e| e.to_string())?;
    let port = open(&bus).map_err(|e| e.to_string())?;
    Ok(LocalPort {
        bus,
        port,
        prefix,
        root,
    })
}

/// Runs one side; its measurements as JSON.
pub fn run(cfg: &BenchConfig) -> Result<Value, String> {
    let tunnel_rx = (!cfg.send && cfg.via_tunnel)
        .then(|| {
            open_local(cfg, true, |b| {
                b.frame_subscriber::<Slot>(BENCH_SERVICE, &BENCH_QOS)
            })
        })
        .transpose()?;
    let sender = cfg
        .send
        .then(|| {
            open_local(cfg, false, |b| {
                b.frame_publisher::<Slot>(BENCH_SERVICE, &BENCH_QOS, 1)
            })
        })
        .transpose()?;
    let zc = zconf::build(&zconf::Endpoints {
        listen: cfg.listen.clone(),
        connect: cfg.connect.clone(),
    })
    .map_err(|e| e.to_string())?;
    let session = zenoh::open(zc)
        .wait()
        .map_err(|e| format!("zenoh session: {e}"))?;
    let data = format!("armada/bench/{}/frame", cfg.key);
    let ready = format!("armada/bench/{}/ready", cfg.key);
    let limit = Instant::now() + Duration::from_secs(60) + Duration::from_millis(cfg.ticks);
    if let Some(local) = tunnel_rx {
        return receive_via_tunnel(cfg, local, &session, &ready, limit);
    }
    if !cfg.send {
        let sub = session
            .declare_subscriber(&data)
            .with(RingChannel::new(super::gateway::ZENOH_QUEUE))
            .wait()
            .map_err(|e| e.to_string())?;
        let hello = session
            .declare_publisher(&ready)
            .wait()
            .map_err(|e| e.to_string())?;
        let mut h = new_histogram();
        let mut arrivals = Arrivals::default();
        let mut slots = Vec::new();
        let mut said = Instant::now() - Duration::from_secs(1);
        let mut first = true;
        loop {
            if Instant::now() >= limit {
                return Err("receiver: no end of the run within its time limit".into());
            }
            if first && said.elapsed() >= Duration::from_millis(50) {
                said = Instant::now();
                let _ = hello.put("ready").wait();
            }
            let mut busy = false;
            while let Ok(Some(s)) = sub.try_recv() {
                busy = true;
                first = false;
                let now = monotonic_now_abs();
                if decode(&s.payload().to_bytes(), &mut slots).is_err() {
                    continue;
                }
                let Some(slot) = slots.first() else { continue };
                if slot.tick == LAST {
                    return Ok(json!({
                        "zenoh": percentiles(&h),
                        "arrivals": arrivals.json(),
                        "key": cfg.key,
                        "process_cpu_ms": process_cpu_ms(),
                        "poller_cpu_ms": armada_runtime::clock::thread_cpu_time() as f64 / 1e6,
                    }));
                }
                h.saturating_record(now.saturating_sub(slot.sent_ns));
                arrivals.arrived(slot.tick, now);
            }
            if !busy {
                std::thread::sleep(POLL);
            }
        }
    }
    // Sender: wait for the receiver, then 1 kHz.
    let hello = session
        .declare_subscriber(&ready)
        .wait()
        .map_err(|e| e.to_string())?;
    let publisher = session
        .declare_publisher(&data)
        .express(true)
        .congestion_control(zenoh::qos::CongestionControl::Drop)
        .wait()
        .map_err(|e| e.to_string())?;
    let Some(LocalPort {
        bus,
        port: mut local,
        prefix,
        root,
    }) = sender
    else {
        return Err("net-bench: neither sending nor receiving".into());
    };
    let run_id = bench_run_id(&cfg.key);
    let qos = BENCH_QOS;
    let stop = Arc::new(AtomicBool::new(false));
    let (stop2, run_id2) = (stop.clone(), run_id.clone());
    let reader = std::thread::spawn(move || -> Result<(Histogram<u64>, u64), String> {
        let bus = IpcBus::new(&run_id2).map_err(|e| e.to_string())?;
        let mut sub = bus
            .frame_subscriber::<Slot>(BENCH_SERVICE, &qos)
            .map_err(|e| e.to_string())?;
        // SAFETY: PR_SET_TIMERSLACK affects only this thread.
        unsafe {
            libc::prctl(libc::PR_SET_TIMERSLACK, 1_000 as libc::c_ulong, 0, 0, 0);
        }
        let mut h = new_histogram();
        while !stop2.load(Ordering::Relaxed) {
            let mut busy = false;
            while let Ok(Some((tick, sent))) =
                sub.receive_with(|s| s.first().map_or((LAST, 0), |x| (x.tick, x.sent_ns)))
            {
                busy = true;
                if tick != LAST {
                    h.saturating_record(monotonic_now_abs().saturating_sub(sent));
                }
            }
            if !busy {
                std::thread::sleep(POLL);
            }
        }
        Ok((h, armada_runtime::clock::thread_cpu_time()))
    });
    loop {
        if Instant::now() >= limit {
            stop.store(true, Ordering::SeqCst);
            return Err("sender: the receiver never said ready".into());
        }
        if let Ok(Some(_)) = hello.recv_timeout(Duration::from_millis(20)) {
            break;
        }
    }
    let granted = apply_to_current_thread(
        cfg.rt,
        &RtRequest {
            priority: 80,
            cpu: None,
        },
    )
    .map(|g| g.to_string())
    .map_err(|e| e.to_string())?;
    let mut buf = Vec::new();
    let period = 1_000_000u64;
    let t0 = monotonic_now_abs() + 50 * period;
    let mut late = new_histogram();
    for k in 0..cfg.ticks {
        let at = t0 + k * period;
        sleep_until_abs(at);
        let now = monotonic_now_abs();
        late.saturating_record(now.saturating_sub(at));
        let slot = Slot {
            tick: k,
            frame: k,
            sent_ns: now,
            ..Slot::default()
        };
        let _ = local.send_from_fn(|_| slot);
        encode(&[slot], &mut buf);
        let _ = publisher.put(buf.as_slice()).wait();
    }
    std::thread::sleep(Duration::from_millis(20));
    let last = Slot {
        tick: LAST,
        ..Slot::default()
    };
    encode(&[last], &mut buf);
    for _ in 0..5 {
        let _ = publisher.put(buf.as_slice()).wait();
        let _ = local.send_from_fn(|_| last);
        std::thread::sleep(Duration::from_millis(20));
    }
    stop.store(true, Ordering::SeqCst);
    let (h, reader_cpu) = reader.join().map_err(|_| "reader panicked".to_string())??;
    drop(local);
    drop(bus);
    armada_runtime::bus::ipc::remove_domain(&prefix, &root);
    Ok(json!({
        "iceoryx2_local": percentiles(&h),
        "sender_wakeup_late": percentiles(&late),
        "rt": granted,
        "key": cfg.key,
        "process_cpu_ms": process_cpu_ms(),
        "local_poller_cpu_ms": reader_cpu as f64 / 1e6,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arrivals_keep_the_longest_silence() {
        let mut a = Arrivals::default();
        for (tick, at_ms) in [
            (0, 0),
            (1, 1),
            (2, 2),
            (5, 9),
            (6, 10),
            (107, 2_000),
            (108, 2_001),
        ] {
            a.arrived(tick, at_ms * 1_000_000);
        }
        let v = a.json();
        assert_eq!(v["frames"], 7);
        assert_eq!(v["longest_gap"]["ticks"], 100);
        assert_eq!(v["longest_gap"]["after_tick"], 6);
        assert_eq!(v["longest_gap"]["ms"], 1990.0);
    }
}
