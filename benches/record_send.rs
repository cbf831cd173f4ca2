//! What handing a tick's records to the writer costs the sending thread, at
//! the real 1 kHz cadence: a HIL child's `Writer::send` (a copy into its
//! crash journal, then the queue to a writer thread that naps when idle),
//! against the queue alone to a writer thread that blocks on it and so must
//! be woken (a futex wake when it is parked) — how HIL children sent their
//! records before they had a journal.
//!
//! Each tick sends an agent's records: its data flow, its row and three
//! edge ages. The sender is pinned to CPU 1 (SCHED_FIFO 70 when granted);
//! the writer thread is a normal thread. Figures are the sender's time for
//! the tick's five sends.
//!
//! `cargo bench --bench record_send [-- TICKS]` prints a markdown table
//! (default 5 000 ticks per variant).

mod common;

use armada::hil::child::{ChildRecord, Writer, agent_tick_records, hil_dir};

use armada_runtime::telemetry::telemetry;
use common::{cadence, row, sender_on_cpu1, ticks_arg};

fn main() {
    let ticks = ticks_arg();
    sender_on_cpu1();
    println!();
    println!("| records of a tick sent through | ticks | p50 µs | p99 µs | p99.9 µs | max µs |");
    println!("|---|---|---|---|---|---|");

    // The queue alone, to a writer that blocks on it.
    let (tx, rx) = telemetry::<ChildRecord>(1 << 14);
    let writer = std::thread::spawn(move || {
        let mut n = 0u64;
        while let Some(r) = rx.recv_blocking() {
            n += std::hint::black_box(&r).tick() & 1;
        }
        n
    });
    let h = cadence(ticks, agent_tick_records, |rs| {
        for r in rs {
            tx.try_send(r);
        }
    });
    drop(tx);
    let _ = writer.join();
    row("queue to a blocking writer (woken per record)", &h);

    // A HIL child's writer: journal, then queue to a napping writer.
    let dir = std::env::temp_dir().join(format!("armada-record-send-{}", std::process::id()));
    std::fs::create_dir_all(hil_dir(&dir)).expect("bench dir");
    let run_id = format!("bench-{}", std::process::id());
    let w = Writer::spawn(&dir, &run_id, "agent-1.0", None).expect("writer");
    let h = cadence(ticks, agent_tick_records, |rs| {
        for r in rs {
            w.send(r);
        }
    });
    w.finish().expect("writer");
    armada::hil::child::recover(&dir, &run_id, "agent-1.0").expect("journal removed");
    let _ = std::fs::remove_dir_all(&dir);
    row("crash journal + queue to a napping writer (HIL child)", &h);
}
