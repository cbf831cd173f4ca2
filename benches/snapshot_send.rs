//! What an agent's estimator snapshot costs its thread each tick, at the
//! real 1 kHz cadence, as a HIL agent sends it: inside its control frame
//! (the snapshot written into the frame's slots, then one frame of 1 + 2
//! slots sent), against the control frame and a sample of its own (a
//! frame of 1 slot, then the snapshot captured and published as one
//! 2.6 KB sample on a second service), the way HIL agents sent it before.
//!
//! Paper scenario (2 joints), agent 1's frame as `armada hil` lays it out.
//! The sender is pinned to CPU 1 (SCHED_FIFO 70 when granted); a reader
//! thread on CPU 0 drains every service, as the plant host and the
//! supervisor do. Figures are the sender's time from the first slot
//! written to the last send returned.
//!
//! `cargo bench --bench snapshot_send [-- TICKS]` prints a markdown table
//! (default 5 000 ticks per variant).

mod common;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use armada::engine::frame_qos;
use armada::messages::{EstimatorSnapshot, Slot};
use armada::realtime::placement::{Placement, TaskRef};
use armada::scenario::{PAPER_TOML, Scenario};
use armada::system::System;
use armada::topology::{FrameId, Port, Topology};
use armada_plant::math::{MAX_DOF, Real};
use armada_runtime::bus::Publish;
use armada_runtime::bus::ipc::IpcBus;
use armada_runtime::clock::monotonic_now_abs;
use armada_runtime::rt::{RtMode, RtRequest, apply_to_current_thread, lock_memory};
use common::{cadence, row, sender_on_cpu1, ticks_arg};
use hdrhistogram::Histogram;
use iceoryx2::prelude::*;

/// The snapshot as HIL agents published it on a stream of its own.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("armada::bench::SnapshotSample")]
struct SnapshotSample {
    tick: u64,
    sender: u32,
    dof: u32,
    sent_ns: u64,
    started: u64,
    vectors: [[Real; MAX_DOF]; 4],
    matrices: [[Real; MAX_DOF * MAX_DOF]; 6],
}

impl From<EstimatorSnapshot> for SnapshotSample {
    fn from(s: EstimatorSnapshot) -> Self {
        Self {
            tick: s.tick,
            sender: s.sender,
            dof: s.dof,
            sent_ns: monotonic_now_abs(),
            started: s.started,
            vectors: s.vectors,
            matrices: s.matrices,
        }
    }
}

fn scenario() -> Scenario {
    Scenario::from_toml(PAPER_TOML).expect("paper")
}

/// Agent 1's control frame in the rehearsal's topology, with or without
/// the snapshots in it.
fn agent_frame(snapshots: bool) -> (Topology, FrameId) {
    let s = scenario();
    let t = Topology::new(&s, &Placement::per_agent_on(&s, |_| 1)).expect("topology");
    let t = if snapshots {
        t.with_estimator_snapshots(s.dof)
    } else {
        t
    };
    let f = FrameId {
        executor: t.executor_of(TaskRef::Agent(1)),
        port: Port::Control,
    };
    (t, f)
}

/// A thread on CPU 0 that drains agent 1's frame (and the snapshot
/// stream, when the frame does not carry the snapshot) until `stop`:
/// what it took.
fn reader(run_id: String, snapshots: bool, stop: Arc<AtomicBool>) -> std::thread::JoinHandle<u64> {
    std::thread::spawn(move || {
        let _ = apply_to_current_thread(
            RtMode::Auto,
            &RtRequest {
                priority: 60,
                cpu: Some(0),
            },
        );
        let bus = IpcBus::new(&run_id).expect("bus");
        let (t, f) = agent_frame(snapshots);
        let mut frames = bus
            .frame_subscriber::<Slot>(&f.service(), &frame_qos(&t, f))
            .expect("frame subscriber");
        let mut stream = (!snapshots).then(|| {
            bus.subscriber::<SnapshotSample>("agent/1/estimator")
                .expect("snapshot subscriber")
        });
        let mut taken = 0u64;
        while !stop.load(Ordering::Relaxed) {
            while let Ok(Some(n)) = frames.receive_with(|s| s.len()) {
                taken += n as u64;
            }
            if let Some(s) = stream.as_mut() {
                use armada_runtime::bus::Subscribe;
                while let Ok(Some(m)) = s.try_recv() {
                    taken += m.tick & 1;
                }
            }
            std::thread::sleep(Duration::from_micros(200));
        }
        taken
    })
}

/// One variant: the sender's times over `ticks` ticks.
fn variant(ticks: u64, in_frame: bool) -> Histogram<u64> {
    let run_id = format!("bench-snap-{}-{in_frame}", std::process::id());
    let bus = IpcBus::new(&run_id).expect("bus");
    let (t, f) = agent_frame(in_frame);
    let mut out = bus
        .frame_publisher::<Slot>(&f.service(), &frame_qos(&t, f), t.slots(f))
        .expect("frame publisher");
    let mut stream = (!in_frame).then(|| {
        bus.publisher::<SnapshotSample>("agent/1/estimator")
            .expect("snapshot publisher")
    });
    let stop = Arc::new(AtomicBool::new(false));
    let r = reader(run_id, in_frame, Arc::clone(&stop));
    std::thread::sleep(Duration::from_millis(200));
    out.connect().expect("connect");
    let system = System::<2>::new(&scenario()).expect("system");
    let state = *system.agents[0].controller().estimator().state();
    let mut slots = vec![Slot::default(); t.slots(f)];
    let snap_at = t.snapshot_at(1);
    let h = cadence(
        ticks,
        |k| k,
        |k| {
            slots[0].tick = k;
            if let Some(at) = &snap_at {
                EstimatorSnapshot::write_slots(k, 1, &state, &mut slots[at.clone()]);
            }
            out.send_from_fn(|i| slots[i]).expect("send");
            if let Some(p) = stream.as_mut() {
                let snap = EstimatorSnapshot::capture(k, 1, &state);
                p.publish(&snap.into()).expect("publish");
            }
        },
    );
    stop.store(true, Ordering::Relaxed);
    let taken = r.join().expect("reader");
    assert!(taken > 0, "the reader took nothing");
    h
}

fn main() {
    let ticks = ticks_arg();
    let locked = lock_memory(RtMode::Auto);
    sender_on_cpu1();
    println!("memory locked: {locked:?}");
    println!();
    println!("| an agent's tick sends | ticks | p50 µs | p99 µs | p99.9 µs | max µs |");
    println!("|---|---|---|---|---|---|");
    for _ in 0..3 {
        row(
            "control frame (1 slot) + snapshot sample (2.6 KB)",
            &variant(ticks, false),
        );
        row(
            "control frame with the snapshot (1 + 2 slots)",
            &variant(ticks, true),
        );
    }
}
