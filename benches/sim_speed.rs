//! Lockstep simulation speed (ticks per second): the paper example with
//! recording off and on (CSV to a sink), the generated 8-agent chain and a
//! 64-agent tree. Simulated seconds per wall second = ticks/s × period.

use std::time::Duration;

use armada::record::Recorder;
use armada::scenario::{PAPER_TOML, Scenario};
use armada::system::System;
use criterion::{BatchSize, Criterion, Throughput, criterion_group, criterion_main};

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

criterion_group!(sim, benches);
criterion_main!(sim);
