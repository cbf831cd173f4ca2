//! Cost of the per-task CPU-evidence reads on this host.
use std::time::Instant;
fn main() {
    let n = 20_000;
    let t = Instant::now();
    for _ in 0..n {
        std::hint::black_box(armada_runtime::clock::thread_cpu_time());
    }
    println!(
        "thread_cpu_time: {:.2} µs",
        t.elapsed().as_secs_f64() * 1e6 / n as f64
    );
    let t = Instant::now();
    for _ in 0..n {
        std::hint::black_box(armada_runtime::clock::involuntary_context_switches());
    }
    println!(
        "involuntary_context_switches: {:.2} µs",
        t.elapsed().as_secs_f64() * 1e6 / n as f64
    );
    let t = Instant::now();
    for _ in 0..n {
        std::hint::black_box(armada_runtime::clock::monotonic_now_abs());
    }
    println!(
        "monotonic_now_abs: {:.3} µs",
        t.elapsed().as_secs_f64() * 1e6 / n as f64
    );
}
