//! Worst `TelemetrySender::try_send` on this host while its queue is full
//! and the writer shares the sender's core.
//!
//! A SCHED_FIFO sender and a SCHED_OTHER writer are pinned to one CPU. Each
//! millisecond the sender wakes (preempting the writer wherever it is) and
//! offers more records than the queue holds, so it meets a full queue
//! while the writer is in the middle of taking one record out. The writer
//! spends about a microsecond per record, as the CSV writer does.
//!
//! `cargo run --release -p armada-runtime --example queue_inversion -- [seconds] [cpu]`
//! (as root: it needs SCHED_FIFO).
use std::time::{Duration, Instant};

use armada_runtime::clock::{monotonic_now_abs, sleep_until_abs};
use armada_runtime::rt::{RtMode, RtRequest, apply_to_current_thread, pin_current_thread};
use armada_runtime::telemetry::telemetry;

const CAPACITY: usize = 256;
const BURST: usize = 400;

fn main() {
    let mut args = std::env::args().skip(1);
    let seconds: u64 = args.next().map_or(5, |s| s.parse().expect("seconds"));
    let cpu: usize = args.next().map_or(1, |s| s.parse().expect("cpu"));
    let (tx, rx) = telemetry::<[u64; 16]>(CAPACITY);
    let writer = std::thread::spawn(move || {
        pin_current_thread(cpu).expect("pin the writer");
        let mut sum = 0u64;
        while let Some(r) = rx.recv() {
            // About a microsecond of formatting per record.
            let t = Instant::now();
            while t.elapsed() < Duration::from_micros(1) {
                sum = std::hint::black_box(sum.wrapping_add(r[0]));
            }
        }
        sum
    });
    let sender = std::thread::spawn(move || {
        apply_to_current_thread(
            RtMode::On,
            &RtRequest {
                priority: 80,
                cpu: Some(cpu),
            },
        )
        .expect("SCHED_FIFO (run as root)");
        let (mut worst, mut over_1ms, mut sent, mut offered) = (Duration::ZERO, 0u64, 0u64, 0u64);
        let mut next = monotonic_now_abs();
        let end = next + seconds * 1_000_000_000;
        while next < end {
            next += 1_000_000;
            sleep_until_abs(next);
            for i in 0..BURST {
                let t = Instant::now();
                sent += u64::from(tx.try_send([i as u64; 16]));
                let d = t.elapsed();
                offered += 1;
                worst = worst.max(d);
                over_1ms += u64::from(d > Duration::from_millis(1));
            }
        }
        (worst, over_1ms, sent, offered)
    });
    let (worst, over_1ms, sent, offered) = sender.join().expect("sender");
    let _ = writer.join();
    println!(
        "{seconds} s on CPU {cpu}, queue of {CAPACITY}, bursts of {BURST}: \
         {sent} of {offered} records queued; worst try_send {:.1} µs; \
         {over_1ms} try_send calls over 1 ms",
        worst.as_secs_f64() * 1e6
    );
}
