//! `armada run`: the scenario in real time.

use std::path::PathBuf;

use anyhow::{Context, Result};
use armada::realtime::{RunConfig, run_threads};
use armada_runtime::rt::RtMode;

use super::{load_scenario_text, print_table, with_duration};
use crate::cli::RunArgs;

pub fn run(args: &RunArgs) -> Result<()> {
    // First: until the handlers are in, a signal takes its inherited
    // disposition (default: the process dies without its files; ignored, as
    // in a shell's background job: it is lost and the run goes on).
    let stop =
        armada_runtime::signal::stop_on_signals().context("installing SIGINT/SIGTERM handlers")?;
    let rt: RtMode = args.rt.parse().map_err(|e| anyhow::anyhow!("--rt: {e}"))?;
    if let (Some(file), Some(host)) = (&args.deployment, &args.host) {
        return super::deploy::run_host(args, file, host, rt, stop);
    }
    let (scenario, text) = load_scenario_text(args.scenario.scenario.as_deref())?;
    let until_signal = args.duration.is_none();
    let scenario = with_duration(scenario, args.duration)?;
    let dir = args
        .output
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("out/{}-run", scenario.name)));
    let mut cfg = RunConfig::new(scenario, text, dir.clone());
    cfg.rt = rt;
    cfg.status = !args.output.json;
    if until_signal {
        cfg.ticks = None;
    }
    let n = cfg.scenario.agent_count() as u32;
    if let Some(spec) = &args.inject_overrun {
        cfg.inject = Some(
            armada::realtime::Injection::parse(spec, n)
                .filter(|i| i.kind == armada::realtime::InjectionKind::Compute)
                .with_context(|| {
                    format!("--inject-overrun {spec:?}: expected <leader/0|agent/<i>>@<tick>:<µs>")
                })?,
        );
    }
    if let Some(spec) = &args.inject_stall {
        let stall = format!("stall:{spec}");
        cfg.inject = Some(
            armada::realtime::Injection::parse(&stall, n).with_context(|| {
                format!(
                    "--inject-stall {spec:?}: expected <leader/0|agent/<i>|plant/<i>>@<tick>:<µs>"
                )
            })?,
        );
    }
    if let Some(spec) = &args.inject_writer_stall {
        cfg.writer_stall = Some(super::parse_writer_stall("--inject-writer-stall", spec)?);
    }
    cfg.placement = super::load_placement(args.placement.as_deref(), &cfg.scenario)?;
    if let Some(e) = args.inject_port_conflict {
        let n = cfg.placement.executors.len();
        anyhow::ensure!(
            e < n,
            "--inject-port-conflict {e}: the placement has executors 0..{n}"
        );
        cfg.port_conflict = Some(e);
    }
    let admission = armada::admission::Admission::estimate(
        &cfg.placement,
        args.processes,
        cfg.deadline,
        cfg.period(),
    );
    if let Some(why) = admission.refusal() {
        if !args.force {
            anyhow::bail!("{why}; run with --force to run it anyway\n{admission}");
        }
        tracing::warn!("{why}; running it anyway (--force)");
    }
    if until_signal && !args.output.json {
        println!(
            "running {:?} in real time until Ctrl-C -> {}",
            cfg.scenario.name,
            dir.display()
        );
    }
    tracing::info!(
        scenario = %cfg.scenario.name,
        processes = args.processes,
        rt = %cfg.rt,
        executors = cfg.placement.executors.len(),
        "starting real-time run"
    );
    for e in &cfg.placement.executors {
        let tasks: Vec<String> = e.tasks.iter().map(|t| t.name()).collect();
        tracing::debug!(executor = %e.name, cpu = ?e.cpu, priority = e.priority, tasks = %tasks.join(","), "placement");
    }
    let summary = if args.processes {
        armada::realtime::processes::run_processes(&cfg, stop)?
    } else {
        run_threads(&cfg, stop)?
    };
    if let Some(d) = &summary.deadline {
        for note in d["rt"].as_array().into_iter().flatten() {
            tracing::info!("rt: {}", note.as_str().unwrap_or_default());
        }
        if let Some(rejected) = d["rejected_inputs"].as_object() {
            for (stream, c) in rejected {
                tracing::debug!(%stream, counts = %c, "inputs rejected or missing");
            }
        }
        if d["overruns"].as_u64().is_some_and(|o| o > 0) {
            tracing::warn!(overruns = %d["overruns"], "ticks missed by overrun (not explained by preemption)");
        }
    }
    if let Some(n) = summary.records_dropped.filter(|&n| n > 0) {
        tracing::warn!(records = n, "records dropped: the outputs are incomplete");
    }
    if args.output.report {
        crate::report::write_report(&dir)?;
    }
    if args.output.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
        return Ok(());
    }
    println!(
        "{} ticks of {:?} -> {}",
        summary.ticks,
        summary.scenario,
        dir.display()
    );
    print_table(&summary);
    if let Some(d) = &summary.deadline {
        println!(
            "deadline: missed {} (preempted {}, overruns {}), task misses {}{}",
            d["missed"],
            d["preempted"],
            d["overruns"],
            d["task_misses"],
            if d["misses_truncated"] == true {
                " (miss list truncated: ticks missed at least, none attributed to the host)"
            } else {
                ""
            }
        );
        if let Some(f) = d["frame_latency"].as_object() {
            for (name, p) in f {
                println!(
                    "frame latency [{name}]: p50 {:.1} µs, p99 {:.1} µs, p99.9 {:.1} µs, max {:.1} µs",
                    p["p50_us"].as_f64().unwrap_or(f64::NAN),
                    p["p99_us"].as_f64().unwrap_or(f64::NAN),
                    p["p999_us"].as_f64().unwrap_or(f64::NAN),
                    p["max_us"].as_f64().unwrap_or(f64::NAN)
                );
            }
        }
        let b = &d["host_baseline"];
        println!(
            "host baseline wake-up: p50 {:.1} µs, p99 {:.1} µs, p99.9 {:.1} µs, max {:.1} µs",
            b["p50_us"].as_f64().unwrap_or(f64::NAN),
            b["p99_us"].as_f64().unwrap_or(f64::NAN),
            b["p999_us"].as_f64().unwrap_or(f64::NAN),
            b["max_us"].as_f64().unwrap_or(f64::NAN)
        );
    }
    if let Some(n) = summary.records_dropped.filter(|&n| n > 0) {
        println!(
            "records dropped: {n} (the writer's queue was full): {} rows of trajectory.csv have empty cells for them, and dataflow.bin and the miss list lack them",
            summary.incomplete_rows.unwrap_or(0)
        );
    }
    Ok(())
}
