//! Round trip over Armada's iceoryx2 bus between two pinned threads,
//! busy-polling: one-way latency = round trip / 2, plus the cost of one
//! publish and one receive on the calling thread.
//! `cargo run --release -p armada-runtime --example bus_hop -- [rounds]`

use std::time::Instant;

use armada_runtime::bus::ipc::IpcBus;
use armada_runtime::bus::{Publish, Subscribe};
use armada_runtime::histogram::new_histogram;
use armada_runtime::percentiles;
use armada_runtime::rt::{RtMode, RtRequest, apply_to_current_thread};
use iceoryx2::prelude::ZeroCopySend;

#[repr(C)]
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[type_name("armada::bench::Payload")]
struct Payload {
    tick: u64,
    data: [f64; 21],
}

fn main() {
    let rounds: u64 = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(20_000);
    let run = format!("hop-{}", std::process::id());
    let r2 = run.clone();
    let echo = std::thread::spawn(move || {
        let _ = apply_to_current_thread(
            RtMode::Auto,
            &RtRequest {
                priority: 70,
                cpu: Some(0),
            },
        );
        let bus = IpcBus::new(&r2).expect("bus");
        let mut sub = bus.subscriber::<Payload>("bench/0/ping").expect("sub");
        let mut publ = bus.publisher::<Payload>("bench/0/pong").expect("pub");
        let mut n = 0;
        while n < rounds + 1 {
            if let Ok(Some(p)) = sub.try_recv() {
                publ.publish(&p).expect("pong");
                n += 1;
            }
        }
    });
    let _ = apply_to_current_thread(
        RtMode::Auto,
        &RtRequest {
            priority: 70,
            cpu: Some(1),
        },
    );
    let bus = IpcBus::new(&run).expect("bus");
    let mut publ = bus.publisher::<Payload>("bench/0/ping").expect("pub");
    let mut sub = bus.subscriber::<Payload>("bench/0/pong").expect("sub");
    std::thread::sleep(std::time::Duration::from_millis(200));
    let mut rtt = new_histogram();
    let mut pub_cost = new_histogram();
    let mut recv_cost = new_histogram();
    for k in 0..=rounds {
        let t = Instant::now();
        publ.publish(&Payload {
            tick: k,
            ..Default::default()
        })
        .expect("ping");
        pub_cost.saturating_record(t.elapsed().as_nanos() as u64);
        loop {
            let r = Instant::now();
            let got = sub.try_recv().expect("recv");
            if got.is_some() {
                recv_cost.saturating_record(r.elapsed().as_nanos() as u64);
                break;
            }
        }
        if k > 0 {
            rtt.saturating_record(t.elapsed().as_nanos() as u64);
        }
    }
    echo.join().expect("echo");
    for (name, h) in [
        ("round trip", &rtt),
        ("publish", &pub_cost),
        ("receive (hit)", &recv_cost),
    ] {
        let p = percentiles(h);
        println!(
            "{name:14}: p50 {:.2} p99 {:.2} p99.9 {:.2} max {:.1} µs",
            p.p50_us, p.p99_us, p.p999_us, p.max_us
        );
    }
}
