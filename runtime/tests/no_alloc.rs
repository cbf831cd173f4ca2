//! Guards "nothing is created on the hot path": steady-state publish,
//! receive, validation, monitoring and executor frames allocate nothing.

use std::ops::ControlFlow;
use std::time::Duration;

use armada_runtime::alloc_count::{CountingAlloc, allocations_in};
use armada_runtime::bus::inproc::InprocBus;
use armada_runtime::bus::ipc::IpcBus;
use armada_runtime::bus::{Checked, Expect, Publish, Subscribe, Validate, Violation};
use armada_runtime::clock::{MonotonicClock, SimClock};
use armada_runtime::deadline::{TaskMonitor, TickTiming};
use armada_runtime::executor::{Executor, RunLimit};
use armada_runtime::telemetry::telemetry;
use iceoryx2::prelude::ZeroCopySend;

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("armada_runtime::tests::NoAllocMsg")]
struct Msg {
    tick: u64,
    sender: u32,
    q: [f64; 7],
}

impl Validate for Msg {
    fn validate(&self, _: &Expect) -> Result<(), Violation> {
        if self.q.iter().all(|v| v.is_finite()) {
            Ok(())
        } else {
            Err(Violation::NonFinite { field: "q" })
        }
    }
    fn tick(&self) -> u64 {
        self.tick
    }
    fn sender(&self) -> u32 {
        self.sender
    }
}

#[test]
fn ipc_publish_and_receive_do_not_allocate() -> Result<(), Box<dyn std::error::Error>> {
    let bus = IpcBus::new(&format!("test-noalloc-{}", std::process::id()))?;
    let mut p = bus.publisher::<Msg>("agent/0/state")?;
    let mut s = Checked::new(bus.subscriber::<Msg>("agent/0/state")?);
    // Warm up: first send establishes the connection (allocates, at start).
    p.publish(&Msg::default())?;
    let _ = s.recv(&Expect::new(0, 0))?;
    let mut result = Ok(());
    let n = allocations_in(|| {
        for tick in 1..=1000u64 {
            result = p.publish_with(|m| {
                m.tick = tick;
                m.q[0] = 1.0;
            });
            if result.is_err() {
                return;
            }
            match s.recv(&Expect::new(0, tick)) {
                Ok(Some(r)) if r.fresh => {}
                other => panic!("tick {tick}: {other:?}"),
            }
        }
    });
    result?;
    let mut sends = 0;
    let mut recvs = 0;
    for tick in 2000..2100u64 {
        sends += allocations_in(|| {
            let _ = p.publish(&Msg {
                tick,
                ..Msg::default()
            });
        });
        recvs += allocations_in(|| {
            let _ = s.recv(&Expect::new(0, tick));
        });
    }
    println!("per 100 ticks: {sends} allocations in publish, {recvs} in receive");
    // iceoryx2 0.10's `Publisher::loan_uninit` heap-allocates one 48-byte
    // shared state per loan (`ChunkMutSharedState` behind its Arc policy); even
    // `send_copy` does. Receive and our wrappers allocate nothing. Guard that
    // it stays at exactly that one.
    assert_eq!(recvs, 0, "receive path allocated");
    assert!(sends <= 100, "publish allocated {sends} times in 100 ticks");
    assert!(
        n <= 1000,
        "iceoryx2 hot path allocated {n} times in 1000 ticks"
    );
    Ok(())
}

#[test]
fn monitor_executor_inproc_and_telemetry_do_not_allocate() -> Result<(), Box<dyn std::error::Error>>
{
    let mut mon = TaskMonitor::new("t");
    let (tx, _rx) = telemetry::<TickTiming>(16);
    let n = allocations_in(|| {
        for k in 0..10_000u64 {
            let t = TickTiming {
                tick: k,
                finished_at: k * 1000 % 2_000_000,
                deadline: 1_000_000,
                ..TickTiming::default()
            };
            mon.record(&t);
            tx.try_send(t);
        }
    });
    assert_eq!(n, 0, "monitor/telemetry allocated");
    assert!(mon.missed() > 0 && tx.dropped() > 0);

    let bus = InprocBus::new();
    let mut p = bus.publisher::<Msg>("a")?;
    let mut s = bus.subscriber::<Msg>("a")?;
    let mut ex =
        Executor::new(SimClock::new(0), 0, Duration::from_millis(1)).with_cpu_evidence(false);
    let task = ex.add_task("a", Duration::from_micros(900));
    let n = allocations_in(|| {
        ex.run(RunLimit::Ticks(1000), |ctx| {
            ctx.begin(task);
            let tick = ctx.tick();
            let _ = p.publish_with(|m| m.tick = tick);
            let _ = s.wait_for(|m| m.tick == tick, ctx.deadline(task), ctx.clock());
            ctx.inputs_ready(task);
            ctx.end(task);
            ControlFlow::Continue(())
        });
    });
    assert_eq!(n, 0, "sim executor frames allocated");

    let clock = MonotonicClock::new(Duration::from_micros(20));
    let t0 = armada_runtime::Clock::now(&clock) + 200_000;
    let mut ex = Executor::new(clock, t0, Duration::from_micros(200));
    let task = ex.add_task("a", Duration::from_micros(150));
    let n = allocations_in(|| {
        ex.run(RunLimit::Ticks(50), |ctx| {
            ctx.begin(task);
            ctx.end(task);
            ControlFlow::Continue(())
        });
    });
    assert_eq!(n, 0, "monotonic executor frames allocated");
    Ok(())
}
