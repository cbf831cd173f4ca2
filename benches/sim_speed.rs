//! Lockstep simulation speed (ticks per second): the paper example with
//! recording off and on (CSV to a sink), the generated 8-agent chain and a
//! 64-agent tree. Simulated seconds per wall second = ticks/s × period.
//!
//! Two host probes run with them (`host/…`): a guest's speed per
//! instruction changes from day to day, and they tell a slower host from
//! slower code when two days' figures are set side by side. A third
//! reference, `floor/paper_5s`, is the paper's closed loop with nothing but
//! its arithmetic (`bare/mod.rs`, no frame engine): what the paper's 5 s
//! would take if the engine cost nothing, on the same host in the same run.

use std::hint::black_box;
use std::time::Duration;

use armada::record::Recorder;
use armada::scenario::{PAPER_TOML, Scenario};
use armada::system::System;

use criterion::{BatchSize, Criterion, Throughput, criterion_group, criterion_main};

mod bare;

const CHAIN8: &str = include_str!("../scenarios/chain8.toml");

fn scenario(text: &str) -> Scenario {
    Scenario::from_toml(text).expect("scenario")
}

fn bench(c: &mut Criterion, name: &str, s: &Scenario, record: bool) {
    assert_eq!(s.dof, 2);
    let system = System::<2>::new(s).expect("system");
    let ticks = s.ticks();
    let mut g = c.benchmark_group("simulate");
    g.sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(4))
        .throughput(Throughput::Elements(ticks));
    g.bench_function(name, |b| {
        b.iter_batched(
            || {
                let rec = record
                    .then(|| Recorder::new(s, Some(Box::new(std::io::sink()))).expect("recorder"));
                (system.clone(), rec)
            },
            |(mut sys, mut rec)| {
                sys.simulate(ticks, rec.as_mut(), None).expect("simulate");
                (sys, rec)
            },
            BatchSize::PerIteration,
        )
    });
    g.finish();
}

fn benches(c: &mut Criterion) {
    let paper = scenario(PAPER_TOML);
    assert_eq!(paper.ticks(), 5000);
    bench(c, "paper_5s/record_off", &paper, false);
    bench(c, "paper_5s/record_csv_sink", &paper, true);
    let chain8 = scenario(CHAIN8);
    bench(c, "chain8_6s/record_off", &chain8, false);
    let tree64 = scenario(&CHAIN8.replacen("agents = 8", "agents = 64", 1).replacen(
        "kind = \"chain\"",
        "kind = \"tree\"",
        1,
    ));
    assert_eq!(tree64.agent_count(), 64);
    bench(c, "tree64_6s/record_off", &tree64, false);
}

/// The paper's 5 s of arithmetic alone ([`bare::bare_loop`]).
fn floor(c: &mut Criterion) {
    let paper = scenario(PAPER_TOML);
    let system = System::<2>::new(&paper).expect("system");
    let start = bare::Bare::of(&system).expect("paper");
    let ticks = paper.ticks();
    // The same computation as the engine's: the same end states, bit for bit.
    let (mut once, mut simulated) = (start.clone(), system);
    bare::bare_loop(&mut once, ticks);
    simulated.simulate(ticks, None, None).expect("simulate");
    for ((q, dq), p) in once.states().zip(&simulated.plants) {
        assert_eq!((*q, *dq), (p.arm().state().q, p.arm().state().dq));
    }
    let mut g = c.benchmark_group("floor");
    g.sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(4))
        .throughput(Throughput::Elements(ticks));
    g.bench_function("paper_5s", |b| {
        b.iter_batched(
            || start.clone(),
            |mut loop_| {
                bare::bare_loop(&mut loop_, ticks);
                loop_
            },
            BatchSize::PerIteration,
        )
    });
    g.finish();
}

/// One dependent chain of f64 multiply-then-add (its latency: the clock the
/// guest gets) and eight independent chains (their throughput: the share of
/// the core it gets), 10^6 operations each.
fn host(c: &mut Criterion) {
    const OPS: u64 = 1_000_000;
    let mut g = c.benchmark_group("host");
    g.sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2))
        .throughput(Throughput::Elements(OPS));
    g.bench_function("fp_chain", |b| {
        b.iter(|| {
            let (m, a) = black_box((0.999_999_f64, 1e-6_f64));
            let mut x = black_box(1.0_f64);
            for _ in 0..OPS {
                x = x * m + a;
            }
            x
        })
    });
    g.bench_function("fp_8_chains", |b| {
        b.iter(|| {
            let (m, a) = black_box((0.999_999_f64, 1e-6_f64));
            let mut x = black_box([1.0_f64; 8]);
            for _ in 0..OPS / 8 {
                for v in &mut x {
                    *v = *v * m + a;
                }
            }
            x
        })
    });
    g.finish();
}

criterion_group!(sim, benches, floor, host);
criterion_main!(sim);
