//! `armada deploy FILE` and `armada run --deployment FILE --host NAME`.

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

use anyhow::{Context, Result};
use armada::deploy::Deployment;
use armada::deploy::host::{HostConfig, run_host as run_one_host};
use armada::deploy::merge::{DeployConfig, deploy};
use armada_runtime::rt::RtMode;

use super::print_table;
use crate::cli::{DeployArgs, NetBenchArgs, RunArgs};

/// The ticks of `--duration S` of a scenario of `period` s.
fn ticks_of(duration: Option<f64>, period: f64) -> Result<Option<u64>> {
    match duration {
        None => Ok(None),
        Some(d) if d.is_finite() && d >= period => Ok(Some((d / period).round() as u64)),
        Some(d) => anyhow::bail!("--duration {d}: must be at least one period ({period} s)"),
    }
}

/// One host of a deployment (`armada run --deployment FILE --host NAME`).
pub fn run_host(
    args: &RunArgs,
    file: &Path,
    host: &str,
    rt: RtMode,
    stop: &AtomicBool,
) -> Result<()> {
    let deployment = Deployment::load(file)?;
    deployment.host(host)?;
    let deployment_toml =
        std::fs::read_to_string(file).with_context(|| format!("cannot read {}", file.display()))?;
    let out = args
        .output
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("out/{}-{host}", deployment.name)));
    let ticks = ticks_of(args.duration, deployment.scenario.period)?;
    let cfg = HostConfig {
        deployment,
        deployment_toml,
        host: host.to_owned(),
        out: out.clone(),
        ticks,
        rt,
        status: !args.output.json,
        resume: args.resume.clone(),
    };
    let summary = run_one_host(&cfg, stop)?;
    if args.output.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        let e = &summary["executor"];
        println!(
            "host {host}: {} ticks, missed {} (preempted {}, overruns {}), held inputs {} -> {}",
            e["ticks"],
            e["missed"],
            e["preempted"],
            e["overruns"],
            e["held_inputs"],
            out.display()
        );
    }
    Ok(())
}

/// `armada deploy FILE`.
pub fn run(args: &DeployArgs) -> Result<()> {
    let stop =
        armada_runtime::signal::stop_on_signals().context("installing SIGINT/SIGTERM handlers")?;
    let deployment = Deployment::load(&args.file)?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("out/{}-deploy", deployment.name)));
    let _: RtMode = args.rt.parse().map_err(|e| anyhow::anyhow!("--rt: {e}"))?;
    ticks_of(args.duration, deployment.scenario.period)?;
    let cfg = DeployConfig {
        deployment,
        file: args.file.clone(),
        out: out.clone(),
        duration: args.duration,
        rt: args.rt.clone(),
        exe: None,
    };
    let summary = deploy(&cfg, stop)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
        return Ok(());
    }
    println!(
        "{} ticks of {:?} over {} hosts -> {}",
        summary.ticks,
        summary.scenario,
        cfg.deployment.hosts.len(),
        out.display()
    );
    print_table(&summary);
    if let Some(d) = &summary.deployment {
        let g = &d["graph_health"];
        println!(
            "graph health: every agent reachable in {} of {} ticks (budget {} ticks)",
            g["all_reachable_ticks"], g["ticks"], d["staleness_budget_ticks"]
        );
    }
    Ok(())
}

/// `armada net-bench`: one side of the edge-latency bench.
pub fn net_bench(args: &NetBenchArgs) -> Result<()> {
    let send = match args.role.as_str() {
        "send" => true,
        "receive" => false,
        other => anyhow::bail!("--role {other:?}: expected send or receive"),
    };
    for e in args.listen.iter().chain(&args.connect) {
        armada::deploy::parse_endpoint(e).map_err(|why| anyhow::anyhow!("endpoint: {why}"))?;
    }
    let rt: RtMode = args.rt.parse().map_err(|e| anyhow::anyhow!("--rt: {e}"))?;
    let v = armada::deploy::netbench::run(&armada::deploy::netbench::BenchConfig {
        send,
        key: args.key.clone(),
        listen: args.listen.clone(),
        connect: args.connect.clone(),
        ticks: args.ticks,
        rt,
        via_tunnel: args.via_tunnel,
    })
    .map_err(|e| anyhow::anyhow!("net-bench {}: {e}", args.role))?;
    println!("{v}");
    Ok(())
}
