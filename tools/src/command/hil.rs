//! `armada hil`: a hardware-in-the-loop rehearsal (see `armada::hil`).

use std::path::PathBuf;

use anyhow::{Context, Result};
use armada::hil::fault::FaultPlan;
use armada::hil::supervisor::{ChildArgs, HilConfig, child_main, run_hil};
use armada_runtime::rt::RtMode;

use super::{load_scenario_text, with_duration};
use crate::cli::{HilArgs, HilChildArgs};

pub fn run(args: &HilArgs) -> Result<()> {
    // First, as in `run`: a signal before the handlers takes its inherited disposition.
    let stop =
        armada_runtime::signal::stop_on_signals().context("installing SIGINT/SIGTERM handlers")?;
    let rt: RtMode = args.rt.parse().map_err(|e| anyhow::anyhow!("--rt: {e}"))?;
    let (scenario, text) = match (&args.replay, args.run.scenario.scenario.as_deref()) {
        (Some(dir), None) => load_scenario_text(Some(&dir.join("scenario.toml")))?,
        (_, given) => load_scenario_text(given)?,
    };
    let scenario = with_duration(scenario, args.run.duration)?;
    let (faults, seed) = match &args.replay {
        Some(dir) => {
            let plan = FaultPlan::load(dir, &scenario).context("--replay")?;
            (plan.specs().to_vec(), plan.seed())
        }
        None => (args.faults.clone(), args.seed),
    };
    let out = args
        .run
        .output
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("out/{}-hil", scenario.name)));
    if args.lockstep {
        let plan = FaultPlan::parse(&faults, seed, &scenario).context("--fault")?;
        let r = armada::hil::lockstep::rehearse_dir(&scenario, &text, &plan, &out)?;
        if args.run.output.report {
            crate::report::write_report(&out)?;
        }
        super::sim::print_summary(&r.summary, args.run.output.json, &out.display().to_string())?;
        if let Some(e) = r.ended_with {
            anyhow::bail!(e);
        }
        return Ok(());
    }
    let cfg = HilConfig {
        ticks: scenario.ticks(),
        scenario,
        scenario_toml: text,
        out: out.clone(),
        faults,
        seed,
        rt,
        status: !args.run.output.json,
        exe: None,
        writer_stall: match &args.inject_writer_stall {
            Some(spec) => {
                let (role, at) = spec.split_once('@').with_context(|| {
                    format!("--inject-writer-stall {spec:?}: expected <role>@<tick>:<µs>")
                })?;
                let (tick, pause) = super::parse_writer_stall("--inject-writer-stall", at)?;
                Some((role.to_owned(), tick, pause))
            }
            None => None,
        },
    };
    let summary = run_hil(&cfg, stop)?;
    if args.run.output.report {
        crate::report::write_report(&out)?;
    }
    super::sim::print_summary(&summary, args.run.output.json, &out.display().to_string())?;
    if !args.run.output.json
        && let Some(h) = &summary.hil
    {
        let ph = &h["plant_host"];
        for (i, c) in ph["commands"].as_array().into_iter().flatten().enumerate() {
            println!(
                "plant {i}: commands on time {}, late {}, missing {}, rejected {}, safe-stop ticks {}",
                c["on_time"], c["late"], c["missing"], c["rejected"], c["safe_stop_ticks"]
            );
        }
        println!(
            "graph health: all agents reachable over fresh edges in {} of {} ticks (min {})",
            h["graph_health"]["all_reachable_ticks"],
            h["graph_health"]["ticks"],
            h["graph_health"]["min_reachable"]
        );
        for r in h["restarts"].as_array().into_iter().flatten() {
            println!("restart: {r}");
        }
    }
    Ok(())
}

pub fn child(a: &HilChildArgs) -> Result<()> {
    let args = ChildArgs {
        dir: a.dir.clone(),
        run_id: a.run_id.clone(),
        role: a.role.clone(),
        generation: a.generation,
        ticks: a.ticks,
        cpu: a.cpu,
        rt: a.rt.parse().map_err(|e| anyhow::anyhow!("--rt: {e}"))?,
        restore: a.restore.clone(),
        writer_stall: a
            .writer_stall
            .as_deref()
            .map(|s| super::parse_writer_stall("--writer-stall", s))
            .transpose()?,
    };
    child_main(&args)?;
    Ok(())
}
