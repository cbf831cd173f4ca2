//! Wake-up latency at 1 kHz: Armada's clock (sleep then spin) next to a
//! bare absolute `clock_nanosleep` loop, measured in the same run.
//! `cargo run --release -p armada-runtime --example cadence -- [ticks] [rt]`

use std::time::Duration;

use armada_runtime::baseline::HostBaseline;
use armada_runtime::clock::{Clock, MonotonicClock};
use armada_runtime::histogram::new_histogram;
use armada_runtime::percentiles;
use armada_runtime::rt::{RtMode, RtRequest, apply_to_current_thread, lock_memory};

fn main() {
    let mut args = std::env::args().skip(1);
    let ticks: u64 = args.next().and_then(|a| a.parse().ok()).unwrap_or(5000);
    let mode: RtMode = args
        .next()
        .and_then(|a| a.parse().ok())
        .unwrap_or(RtMode::Auto);
    let _ = lock_memory(mode);
    let period = Duration::from_millis(1);
    let baseline = HostBaseline::spawn(
        period,
        None,
        mode,
        RtRequest {
            priority: 81,
            cpu: Some(0),
        },
    )
    .expect("baseline");
    let granted = apply_to_current_thread(
        mode,
        &RtRequest {
            priority: 80,
            cpu: Some(1),
        },
    );
    println!("armada clock thread: {granted:?}");
    let mut clock = MonotonicClock::new(Duration::from_micros(50));
    let mut h = new_histogram();
    let t0 = clock.now() + 10_000_000;
    for k in 0..ticks {
        let planned = t0 + k * 1_000_000;
        let w = clock.sleep_until(planned);
        h.saturating_record(w.woke_at - planned);
    }
    let b = baseline.stop().expect("baseline");
    let p = percentiles(&h);
    let q = percentiles(&b.wakeup);
    println!(
        "armada clock : p50 {:.1} p99 {:.1} p99.9 {:.1} max {:.1} µs",
        p.p50_us, p.p99_us, p.p999_us, p.max_us
    );
    println!(
        "bare baseline: p50 {:.1} p99 {:.1} p99.9 {:.1} max {:.1} µs ({})",
        q.p50_us, q.p99_us, q.p999_us, q.max_us, b.granted
    );
}
