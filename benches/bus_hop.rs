//! Bus hop, same run, same 176-byte payload, two threads pinned to CPUs 0
//! and 1: Armada's bus over iceoryx2, raw iceoryx2 publish-subscribe, and a
//! crossbeam channel.
//!
//! 1. Busy-polling ping-pong: one-way = round trip / 2.
//! 2. The real 1 kHz cadence: the sender publishes at each tick start t_k
//!    (absolute `clock_nanosleep`); the receiver sleeps until 200 µs before
//!    t_k and then receives the way each transport does when it sleeps:
//!    Armada's bounded wait (spin 50 µs, then 20 µs naps), the same naps
//!    around raw iceoryx2 `receive`, and crossbeam's blocking
//!    `recv_timeout`, then drain to the newest. Latency = receipt − publish
//!    stamp of the newest; `lost` = ticks with nothing within 0.9 ms.
//!
//! `cargo bench --bench bus_hop [-- ROUNDS TICKS]` prints markdown tables.

use std::sync::{Arc, Barrier};
use std::time::Duration;

use armada_runtime::bus::ipc::IpcBus;
use armada_runtime::bus::{Publish, Subscribe};
use armada_runtime::clock::{MonotonicClock, monotonic_now_abs, sleep_until_abs};
use armada_runtime::histogram::new_histogram;
use armada_runtime::rt::{RtMode, RtRequest, apply_to_current_thread};
use hdrhistogram::Histogram;
use iceoryx2::prelude::*;

#[repr(C)]
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[type_name("armada::bench::HopPayload")]
struct Payload {
    /// CLOCK_MONOTONIC ns at publish.
    stamp: u64,
    seq: u64,
    data: [f64; 20],
}

/// One direction of a transport, created in the thread that uses it.
trait Tx {
    fn send(&mut self, p: &Payload);
}
trait Rx {
    fn try_recv(&mut self) -> Option<Payload>;
    /// Sleeping receive until `until_abs` (ns); the transport's own way.
    fn recv_until(&mut self, until_abs: u64) -> Option<Payload>;
}

fn pin(cpu: usize) {
    let _ = apply_to_current_thread(
        RtMode::Auto,
        &RtRequest {
            priority: 70,
            cpu: Some(cpu),
        },
    );
}

/// Spin 50 µs, then 20 µs naps: Armada's bounded wait, for the polling buses.
fn nap_poll(until_abs: u64, mut f: impl FnMut() -> Option<Payload>) -> Option<Payload> {
    let start = monotonic_now_abs();
    loop {
        if let Some(p) = f() {
            return Some(p);
        }
        let now = monotonic_now_abs();
        if now >= until_abs {
            return None;
        }
        if now - start < 50_000 {
            std::hint::spin_loop();
        } else {
            sleep_until_abs((now + 20_000).min(until_abs));
        }
    }
}

// --- Armada's bus -------------------------------------------------------

/// A port and the node it lives on.
struct ArmadaTx(
    armada_runtime::bus::ipc::IpcPublisher<Payload>,
    #[allow(dead_code)] IpcBus,
);
struct ArmadaRx(
    armada_runtime::bus::ipc::IpcSubscriber<Payload>,
    #[allow(dead_code)] IpcBus,
);

impl Tx for ArmadaTx {
    fn send(&mut self, p: &Payload) {
        self.0.publish(p).expect("publish");
    }
}
impl Rx for ArmadaRx {
    fn try_recv(&mut self) -> Option<Payload> {
        self.0.try_recv().expect("receive")
    }
    fn recv_until(&mut self, until_abs: u64) -> Option<Payload> {
        let clock = MonotonicClock::new(Duration::from_micros(20));
        let until = until_abs.saturating_sub(clock.epoch_abs());
        self.0.wait_for(|_| true, until, &clock).expect("wait")
    }
}

fn armada(run: &str, name: &str, publish: bool) -> (Option<ArmadaTx>, Option<ArmadaRx>) {
    let bus = IpcBus::new(run).expect("bus");
    if publish {
        let p = bus.publisher::<Payload>(name).expect("publisher");
        (Some(ArmadaTx(p, bus)), None)
    } else {
        let s = bus.subscriber::<Payload>(name).expect("subscriber");
        (None, Some(ArmadaRx(s, bus)))
    }
}

// --- raw iceoryx2 --------------------------------------------------------

struct RawTx {
    port: iceoryx2::port::publisher::Publisher<ipc::Service, Payload, ()>,
    _node: Node<ipc::Service>,
}
struct RawRx {
    port: iceoryx2::port::subscriber::Subscriber<ipc::Service, Payload, ()>,
    _node: Node<ipc::Service>,
}

fn raw_service(
    name: &str,
) -> (
    Node<ipc::Service>,
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, Payload, ()>,
) {
    let node = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .expect("node");
    let service = node
        .service_builder(&ServiceName::new(name).expect("name"))
        .publish_subscribe::<Payload>()
        .subscriber_max_buffer_size(4)
        .history_size(1)
        .enable_safe_overflow(true)
        .open_or_create()
        .expect("service");
    (node, service)
}

impl Tx for RawTx {
    fn send(&mut self, p: &Payload) {
        let s = self.port.loan_uninit().expect("loan");
        s.write_payload(*p).send().expect("send");
    }
}
impl Rx for RawRx {
    fn try_recv(&mut self) -> Option<Payload> {
        self.port.receive().expect("receive").map(|s| *s.payload())
    }
    fn recv_until(&mut self, until_abs: u64) -> Option<Payload> {
        nap_poll(until_abs, || self.try_recv())
    }
}

fn raw(name: &str, publish: bool) -> (Option<RawTx>, Option<RawRx>) {
    let (node, service) = raw_service(name);
    if publish {
        let port = service.publisher_builder().create().expect("publisher");
        (Some(RawTx { port, _node: node }), None)
    } else {
        let port = service
            .subscriber_builder()
            .buffer_size(4)
            .create()
            .expect("subscriber");
        (None, Some(RawRx { port, _node: node }))
    }
}

// --- crossbeam -----------------------------------------------------------

struct CbTx(crossbeam::channel::Sender<Payload>);
struct CbRx(crossbeam::channel::Receiver<Payload>);
impl Tx for CbTx {
    fn send(&mut self, p: &Payload) {
        let _ = self.0.try_send(*p);
    }
}
impl Rx for CbRx {
    fn try_recv(&mut self) -> Option<Payload> {
        self.0.try_recv().ok()
    }
    fn recv_until(&mut self, until_abs: u64) -> Option<Payload> {
        let left = until_abs.saturating_sub(monotonic_now_abs());
        self.0.recv_timeout(Duration::from_nanos(left)).ok()
    }
}

// --- the two measurements ------------------------------------------------

type Make = Arc<dyn Fn(&str, bool) -> (Option<Box<dyn Tx>>, Option<Box<dyn Rx>>) + Send + Sync>;

/// Busy-polling ping-pong; one-way latency = RTT / 2, ns.
fn ping_pong(make: &Make, tag: &str, rounds: u64) -> Histogram<u64> {
    let barrier = Arc::new(Barrier::new(2));
    let (m2, b2, t2) = (make.clone(), barrier.clone(), tag.to_owned());
    let echo = std::thread::spawn(move || {
        pin(0);
        let (_, rx) = m2(&format!("{t2}/ping"), false);
        let (tx, _) = m2(&format!("{t2}/pong"), true);
        let (mut rx, mut tx) = (rx.expect("rx"), tx.expect("tx"));
        b2.wait();
        let mut n = 0;
        while n < rounds {
            if let Some(p) = rx.try_recv() {
                tx.send(&p);
                n += 1;
            }
        }
    });
    pin(1);
    let (tx, _) = make(&format!("{tag}/ping"), true);
    let (_, rx) = make(&format!("{tag}/pong"), false);
    let (mut tx, mut rx) = (tx.expect("tx"), rx.expect("rx"));
    barrier.wait();
    std::thread::sleep(Duration::from_millis(100));
    let mut h = new_histogram();
    for seq in 0..rounds {
        let t = monotonic_now_abs();
        tx.send(&Payload {
            stamp: t,
            seq,
            data: [0.5; 20],
        });
        loop {
            if let Some(p) = rx.try_recv()
                && p.seq == seq
            {
                break;
            }
        }
        h.saturating_record((monotonic_now_abs() - t) / 2);
    }
    echo.join().expect("echo");
    h
}

/// 1 kHz: publish at t_k, the receiver asleep until t_k − 200 µs. ns.
fn cadence(make: &Make, tag: &str, ticks: u64) -> (Histogram<u64>, u64) {
    let t0 = monotonic_now_abs() + 300_000_000;
    let period = 1_000_000u64;
    let (m2, t2) = (make.clone(), tag.to_owned());
    let rx_thread = std::thread::spawn(move || {
        pin(1);
        let (_, rx) = m2(&format!("{t2}/tick"), false);
        let mut rx = rx.expect("rx");
        let mut h = new_histogram();
        let mut lost = 0;
        for k in 0..ticks {
            let tk = t0 + k * period;
            sleep_until_abs(tk - 200_000);
            match rx.recv_until(tk + 900_000) {
                Some(mut p) => {
                    // After a stall several may wait: the newest is this tick's.
                    while let Some(n) = rx.try_recv() {
                        p = n;
                    }
                    h.saturating_record(monotonic_now_abs().saturating_sub(p.stamp));
                }
                None => lost += 1,
            }
        }
        (h, lost)
    });
    pin(0);
    let (tx, _) = make(&format!("{tag}/tick"), true);
    let mut tx = tx.expect("tx");
    for k in 0..ticks {
        sleep_until_abs(t0 + k * period);
        tx.send(&Payload {
            stamp: monotonic_now_abs(),
            seq: k,
            data: [0.5; 20],
        });
    }
    rx_thread.join().expect("receiver")
}

fn us(h: &Histogram<u64>, q: f64) -> String {
    format!("{:.2}", h.value_at_quantile(q) as f64 / 1e3)
}

fn row(name: &str, h: &Histogram<u64>) -> String {
    format!(
        "| {name} | {} | {} | {} | {:.2} |",
        us(h, 0.5),
        us(h, 0.99),
        us(h, 0.999),
        h.max() as f64 / 1e3
    )
}

fn main() {
    // `cargo bench` passes `--bench`; numbers are ours.
    let nums: Vec<u64> = std::env::args().filter_map(|a| a.parse().ok()).collect();
    let rounds = nums.first().copied().unwrap_or(20_000);
    let ticks = nums.get(1).copied().unwrap_or(5_000);
    let run = format!("hop-{}", std::process::id());
    let r = run.clone();
    let armada_make: Make = Arc::new(move |name, publish| {
        let (t, rx) = armada(&r, name, publish);
        (
            t.map(|t| Box::new(t) as Box<dyn Tx>),
            rx.map(|r| Box::new(r) as Box<dyn Rx>),
        )
    });
    let r = run.clone();
    let raw_make: Make = Arc::new(move |name, publish| {
        let (t, rx) = raw(&format!("raw/{r}/{name}"), publish);
        (
            t.map(|t| Box::new(t) as Box<dyn Tx>),
            rx.map(|r| Box::new(r) as Box<dyn Rx>),
        )
    });
    // Crossbeam: one channel per name, shared by both ends.
    let channels = Arc::new(std::sync::Mutex::new(std::collections::HashMap::<
        String,
        (
            crossbeam::channel::Sender<Payload>,
            crossbeam::channel::Receiver<Payload>,
        ),
    >::new()));
    let cb_make: Make = Arc::new(move |name, publish| {
        let mut m = channels.lock().expect("channels");
        let (s, r) = m
            .entry(name.to_owned())
            .or_insert_with(|| crossbeam::channel::bounded(4))
            .clone();
        if publish {
            (Some(Box::new(CbTx(s)) as Box<dyn Tx>), None)
        } else {
            (None, Some(Box::new(CbRx(r)) as Box<dyn Rx>))
        }
    });
    let transports = [
        ("Armada bus (iceoryx2)", armada_make, "armada"),
        ("raw iceoryx2", raw_make, "raw"),
        ("crossbeam channel", cb_make, "cb"),
    ];
    println!("## Bus hop, same run ({rounds} round trips busy-polling, {ticks} ticks at 1 kHz)\n");
    println!("One-way latency, busy-polling ping-pong (RTT / 2), µs:\n");
    println!("| transport | p50 | p99 | p99.9 | max |\n|---|---|---|---|---|");
    let mut p50 = Vec::new();
    for (name, make, tag) in &transports {
        let h = ping_pong(make, tag, rounds);
        p50.push(h.value_at_quantile(0.5));
        println!("{}", row(name, &h));
    }
    println!(
        "\nArmada / raw iceoryx2 (p50): {:.2}×\n",
        p50[0] as f64 / p50[1].max(1) as f64
    );
    println!(
        "Publish → receipt at the 1 kHz cadence, receiver asleep until 200 µs before the tick, µs:\n"
    );
    println!("| transport | p50 | p99 | p99.9 | max | lost |\n|---|---|---|---|---|---|");
    for (name, make, tag) in &transports {
        let (h, lost) = cadence(make, &format!("{tag}c"), ticks);
        println!("{} {lost} |", row(name, &h));
    }
}
