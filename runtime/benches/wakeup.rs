//! Wake-up latency at 1 kHz: Armada's clock (sleep then spin) next to a
//! bare absolute `clock_nanosleep` loop, measured in the same run.
//! `cargo bench -p armada-runtime --bench wakeup [-- TICKS]`
//!
//! Both are counted the way cyclictest counts: one sample per wake-up, and
//! after a wake-up that came more than a period late, the periods that
//! already passed are skipped. Armada's executor does not skip (it computes
//! every tick, late ones back to back), so a 40 ms stall gives it about 40
//! late ticks against the baseline's one. That view is printed as well,
//! but the goal's ratio compares like with like.

use std::time::Duration;

use armada_runtime::baseline::HostBaseline;
use armada_runtime::clock::{Clock, MonotonicClock};
use armada_runtime::histogram::new_histogram;
use armada_runtime::percentiles;
use armada_runtime::rt::{RtMode, RtRequest, apply_to_current_thread, lock_memory};

fn main() {
    // `cargo bench` passes `--bench`; a number is the tick count.
    let ticks: u64 = std::env::args()
        .filter_map(|a| a.parse().ok())
        .next()
        .unwrap_or(5000);
    let mode = RtMode::Auto;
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
    // The margin `armada run` uses: sleep to 150 µs before, then spin.
    let mut clock = MonotonicClock::new(Duration::from_micros(150));
    let mut h = new_histogram();
    let mut every = new_histogram();
    let period_ns = period.as_nanos() as u64;
    let t0 = clock.now() + 10_000_000;
    let mut k = 0;
    let mut woken = 0;
    while k < ticks {
        let planned = t0 + k * period_ns;
        let woke = clock.sleep_until(planned).woke_at;
        let late = woke - planned;
        h.saturating_record(late);
        woken += 1;
        // The ticks a non-skipping executor would have run late, back to back.
        let next = (late / period_ns + 1).min(ticks - k);
        for j in 0..next {
            every.saturating_record(late.saturating_sub(j * period_ns));
        }
        k += next;
    }
    let b = baseline.stop().expect("baseline");
    let p = percentiles(&h);
    let e = percentiles(&every);
    let q = percentiles(&b.wakeup);
    println!(
        "## Wake-up at 1 kHz, same run ({ticks} ticks; baseline: {})\n",
        b.granted
    );
    println!("| | p50 µs | p99 | p99.9 | max |\n|---|---|---|---|---|");
    println!(
        "| Armada clock (150 µs spin margin, FIFO 80, CPU 1), {woken} wake-ups | {:.1} | {:.1} | {:.1} | {:.1} |",
        p.p50_us, p.p99_us, p.p999_us, p.max_us
    );
    println!(
        "| bare clock_nanosleep loop (FIFO 81, CPU 0) | {:.1} | {:.1} | {:.1} | {:.1} |",
        q.p50_us, q.p99_us, q.p999_us, q.max_us
    );
    println!(
        "| Armada clock, every tick as the executor runs them (late ticks back to back) | {:.1} | {:.1} | {:.1} | {:.1} |",
        e.p50_us, e.p99_us, e.p999_us, e.max_us
    );
    println!(
        "\nArmada p99 / bare p99: {:.2} (goal ≤ 0.2; both counted per wake-up, missed periods skipped)",
        p.p99_us / q.p99_us.max(1e-9)
    );
    // cyclictest, when installed, after the run (not concurrently).
    let loops = ticks.to_string();
    match std::process::Command::new("cyclictest")
        .args(["-m", "-p81", "-i1000", "-q", "-l", &loops])
        .output()
    {
        Ok(o) if o.status.success() => {
            println!("\ncyclictest -m -p81 -i1000 -l{ticks}:\n```");
            print!("{}", String::from_utf8_lossy(&o.stdout));
            println!("```");
        }
        _ => println!("\ncyclictest: not installed (Debian package rt-tests)"),
    }
}
