//! What the cadence benches share: the 1 kHz loop and the table row.

use armada_runtime::clock::{monotonic_now_abs, sleep_until_abs};
use armada_runtime::histogram::new_histogram;
use hdrhistogram::Histogram;

/// The control period, ns.
pub const PERIOD_NS: u64 = 1_000_000;

/// Runs `ticks` ticks at 1 kHz: each tick, `prepare(k)` untimed, then
/// `send` of what it made, timed.
pub fn cadence<P>(
    ticks: u64,
    mut prepare: impl FnMut(u64) -> P,
    mut send: impl FnMut(P),
) -> Histogram<u64> {
    let mut h = new_histogram();
    let t0 = monotonic_now_abs() + 10 * PERIOD_NS;
    for k in 0..ticks {
        sleep_until_abs(t0 + k * PERIOD_NS);
        let p = prepare(k);
        let start = monotonic_now_abs();
        send(p);
        let _ = h.record(monotonic_now_abs() - start);
    }
    h
}

/// A markdown row: name, count, p50, p99, p99.9 and max in µs.
pub fn row(name: &str, h: &Histogram<u64>) {
    let us = |q: f64| h.value_at_quantile(q) as f64 / 1e3;
    println!(
        "| {name} | {} | {:.2} | {:.2} | {:.2} | {:.2} |",
        h.len(),
        us(0.5),
        us(0.99),
        us(0.999),
        h.max() as f64 / 1e3
    );
}

/// The bench's `TICKS` argument (the first that is not a flag), 5 000 if
/// none; a value that is not a count ends the bench with a message.
pub fn ticks_arg() -> u64 {
    match std::env::args().skip(1).find(|a| !a.starts_with('-')) {
        None => 5_000,
        Some(a) => a.parse().unwrap_or_else(|_| {
            eprintln!("TICKS: {a:?} is not a number of ticks");
            std::process::exit(2)
        }),
    }
}

/// Puts the sending thread on CPU 1 at SCHED_FIFO 70 (when granted) and
/// prints what was granted.
pub fn sender_on_cpu1() {
    let granted = armada_runtime::rt::apply_to_current_thread(
        armada_runtime::rt::RtMode::Auto,
        &armada_runtime::rt::RtRequest {
            priority: 70,
            cpu: Some(1),
        },
    );
    println!("sender: {granted:?}");
}
