//! One module per subcommand.

pub mod check;
pub mod deploy;
pub mod hil;
pub mod replay;
pub mod report;
pub mod run;
pub mod sim;
pub mod soak;
pub mod sweep;
pub mod task;

use std::path::Path;

use anyhow::{Context, Result, bail};
use armada::realtime::Placement;
use armada::scenario::Scenario;
use armada::summary::Summary;

/// Loads the scenario file, or the embedded paper scenario.
pub fn load_scenario(path: Option<&Path>) -> Result<Scenario> {
    Ok(load_scenario_text(path)?.0)
}

/// The scenario and its TOML text.
pub fn load_scenario_text(path: Option<&Path>) -> Result<(Scenario, String)> {
    match path {
        None => Ok((
            Scenario::from_toml(armada::scenario::PAPER_TOML)?,
            armada::scenario::PAPER_TOML.to_owned(),
        )),
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("cannot read scenario {}", p.display()))?;
            let s =
                Scenario::from_toml(&text).with_context(|| format!("scenario {}", p.display()))?;
            Ok((s, text))
        }
    }
}

/// The placement `--placement` names: `per-agent`, a placement file, or
/// (none) the default placement of the scenario.
pub fn load_placement(arg: Option<&Path>, s: &Scenario) -> Result<Placement> {
    match arg {
        None => Ok(Placement::default_for(s)),
        Some(p) if p.as_os_str() == "per-agent" => Ok(Placement::per_agent(s)),
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("cannot read placement {}", p.display()))?;
            Ok(Placement::from_toml(&text, s)?)
        }
    }
}

/// Applies a `--duration` override.
/// A record-writer stall of a test hook, `<tick>:<µs>`, for `flag`.
pub fn parse_writer_stall(flag: &str, spec: &str) -> Result<(u64, std::time::Duration)> {
    let parsed = spec
        .split_once(':')
        .and_then(|(k, us)| Some((k.parse().ok()?, us.parse().ok()?)));
    let (tick, us) = parsed.with_context(|| format!("{flag} {spec:?}: expected <tick>:<µs>"))?;
    Ok((tick, std::time::Duration::from_micros(us)))
}

pub fn with_duration(mut s: Scenario, duration: Option<f64>) -> Result<Scenario> {
    if let Some(d) = duration {
        if !(d.is_finite() && d >= s.period) {
            bail!(
                "--duration must be a finite number of seconds >= one period ({} s), got {d}",
                s.period
            );
        }
        s.duration = d;
    }
    Ok(s)
}

fn opt(v: Option<f64>) -> String {
    v.map_or_else(|| "never".into(), |x| format!("{x:.3}"))
}

fn list(v: &[f64], digits: usize) -> String {
    let items: Vec<String> = v.iter().map(|x| format!("{x:.digits$}")).collect();
    items.join(" ")
}

/// The short result table.
pub fn print_table(s: &Summary) {
    println!(
        "{:>5} {:>10} {:>10} {:>10} {:>16} {:>16} {:>14}",
        "agent", "track1e-2", "track1e-3", "mass2%", "mass err %", "peak N·m", "ripple N·m"
    );
    for a in &s.agents {
        println!(
            "{:>5} {:>10} {:>10} {:>10} {:>16} {:>16} {:>14}",
            a.id,
            opt(a.track_settle_1e2),
            opt(a.track_settle_1e3),
            opt(a.mass_settle_s_2pct),
            list(&a.final_mass_error_pct, 3),
            list(&a.peak_torque_nm, 1),
            list(&a.ripple_rms_nm, 2)
        );
    }
}
