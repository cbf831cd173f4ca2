//! Frame latency at the real 1 kHz cadence against team size, and the
//! largest team that runs 10 s with zero overruns — threads, processes (the
//! default placement: a plants process and a control process) and one
//! process per agent (`--placement per-agent`, same-tick and previous-tick
//! exchange), generated chains and trees (`scenarios/chain8.toml`'s arm,
//! gains and estimator with `agents = N`). Every row carries the host
//! baseline measured in the same run, so a reader can tell the runtime
//! from the host.
//!
//! `cargo bench --bench frame_latency [-- SECONDS]` prints markdown tables
//! (default: 5 s per latency run; the scale runs are always 10 s).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::AtomicBool;

use armada::realtime::placement::Placement;
use armada::realtime::processes::run_processes;
use armada::realtime::{RunConfig, run_threads};
use armada::scenario::Scenario;
use serde_json::Value;

/// The chain8 scenario with `kind`, `agents` and the exchange replaced.
fn scenario(kind: &str, agents: u32, seconds: f64, previous_tick: bool) -> (Scenario, String) {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(root.join("scenarios/chain8.toml")).expect("chain8.toml");
    let text = text
        .replace("kind = \"chain\"", &format!("kind = \"{kind}\""))
        .replace("agents = 8", &format!("agents = {agents}"))
        .replace("duration_s = 6.0", &format!("duration_s = {seconds}"));
    let text = if previous_tick {
        text.replace("exchange = \"same-tick\"", "exchange = \"previous-tick\"")
    } else {
        text
    };
    let s = Scenario::from_toml(&text).expect("generated scenario");
    (s, text)
}

/// The `armada` binary for task processes, built next to this bench.
fn armada_bin() -> PathBuf {
    let exe = std::env::current_exe().expect("current_exe");
    let profile = exe
        .parent()
        .and_then(|p| p.parent())
        .expect("target/<profile>")
        .to_path_buf();
    let status = Command::new(env!("CARGO"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args([
            "build",
            "--release",
            "-p",
            "armada-tools",
            "--bin",
            "armada",
            "--target-dir",
        ])
        .arg(profile.parent().expect("target"))
        .status()
        .expect("cargo build");
    assert!(status.success(), "building armada failed");
    profile.join("armada")
}

/// How a run is laid out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Mode {
    /// Executor threads of one process, default placement.
    Threads,
    /// One process per executor, default placement (plants, control).
    Processes,
    /// Plants, leader and every agent a process of its own.
    PerAgent,
    /// [`Mode::PerAgent`] with previous-tick exchange: every agent computes
    /// from its neighbours' tick k−1 at once, no wave through the graph.
    PerAgentPrevious,
}

impl Mode {
    fn label(self) -> &'static str {
        match self {
            Mode::Threads => "threads",
            Mode::Processes => "processes",
            Mode::PerAgent => "process per agent",
            Mode::PerAgentPrevious => "process per agent, previous-tick",
        }
    }

    fn tag(self) -> &'static str {
        match self {
            Mode::Threads => "t",
            Mode::Processes => "p",
            Mode::PerAgent => "a",
            Mode::PerAgentPrevious => "ap",
        }
    }
}

struct Outcome {
    frame: Value,
    baseline: Value,
    overruns: u64,
    missed: u64,
}

/// Moves run directory `out` under `target/<under>/`; where it went.
/// Moves run directory `out` to `target/<under>/`; returns where, relative
/// to the workspace (what the tables print).
fn keep(out: &Path, under: &str) -> PathBuf {
    let rel = Path::new("target")
        .join(under)
        .join(out.file_name().unwrap_or_default());
    let kept = Path::new(env!("CARGO_MANIFEST_DIR")).join(&rel);
    let _ = std::fs::create_dir_all(kept.parent().unwrap_or(&kept));
    let _ = std::fs::remove_dir_all(&kept);
    let _ = std::fs::rename(out, &kept);
    rel
}

/// One run. A run that fails (e.g. a plant diverged) is a result, not a
/// crash of the bench: its error is returned and its run directory kept
/// under `target/bench-failures/` for inspection; a run with an overrun
/// tick is kept under `target/bench-overruns/`.
fn run(kind: &str, agents: u32, seconds: f64, mode: Mode, exe: &Path) -> Result<Outcome, String> {
    let (s, text) = scenario(kind, agents, seconds, mode == Mode::PerAgentPrevious);
    let out = std::env::temp_dir().join(format!(
        "armada-bench-{kind}{agents}-{}-{}",
        mode.tag(),
        std::process::id()
    ));
    let mut cfg = RunConfig::new(s, text, out.clone());
    cfg.task_exe = Some(exe.to_path_buf());
    if matches!(mode, Mode::PerAgent | Mode::PerAgentPrevious) {
        cfg.placement = Placement::per_agent(&cfg.scenario);
    }
    let stop = AtomicBool::new(false);
    let summary = if mode == Mode::Threads {
        run_threads(&cfg, &stop)
    } else {
        run_processes(&cfg, &stop)
    }
    .map_err(|e| {
        format!(
            "{e} (run kept in {})",
            keep(&out, "bench-failures").display()
        )
    })?;
    let d = summary.deadline.expect("deadline section");
    let overruns = d["overruns"].as_u64().unwrap_or(u64::MAX);
    if overruns > 0 {
        let kept = keep(&out, "bench-overruns");
        eprintln!("{overruns} overrun ticks: run kept in {}", kept.display());
    } else {
        let _ = std::fs::remove_dir_all(&out);
    }
    Ok(Outcome {
        frame: d["frame_latency"]["plants"].clone(),
        baseline: d["host_baseline"].clone(),
        overruns,
        missed: d["missed"].as_u64().unwrap_or(0),
    })
}

fn us(v: &Value, key: &str) -> String {
    v[key].as_f64().map_or("-".into(), |x| format!("{x:.1}"))
}

fn main() {
    let seconds: f64 = std::env::args()
        .filter_map(|a| a.parse().ok())
        .next()
        .unwrap_or(5.0);
    let exe = armada_bin();
    println!("## Frame latency against team size (chains, {seconds} s each)\n");
    println!(
        "| mode | N | frame p50 µs | p50 / N | p99 | p99.9 | max | missed ticks | overrun ticks | host baseline p50 / p99 µs |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|");
    let cases: [(Mode, &[u32]); 4] = [
        (Mode::Threads, &[2, 8, 32, 64, 128, 256]),
        (Mode::Processes, &[2, 8, 16]),
        (Mode::PerAgent, &[2, 8, 16]),
        (Mode::PerAgentPrevious, &[8, 16, 24, 32]),
    ];
    for (mode, ns) in cases {
        for &n in ns {
            let o = match run("chain", n, seconds, mode, &exe) {
                Ok(o) => o,
                Err(e) => {
                    println!("| {} | {n} | failed: {e} | | | | | | | |", mode.label());
                    continue;
                }
            };
            let per_agent = o.frame["p50_us"]
                .as_f64()
                .map_or("-".into(), |x| format!("{:.2}", x / f64::from(n)));
            println!(
                "| {} | {n} | {} | {per_agent} | {} | {} | {} | {} | {} | {} / {} |",
                mode.label(),
                us(&o.frame, "p50_us"),
                us(&o.frame, "p99_us"),
                us(&o.frame, "p999_us"),
                us(&o.frame, "max_us"),
                o.missed,
                o.overruns,
                us(&o.baseline, "p50_us"),
                us(&o.baseline, "p99_us"),
            );
        }
    }
    println!("\n## Scale: largest N with zero overruns in 10 s\n");
    println!("| mode | network | N tried (overrun ticks) | largest N with 0 |");
    println!("|---|---|---|---|");
    let ladders: [(Mode, &[u32]); 4] = [
        (Mode::Threads, &[64, 128, 256]),
        (Mode::Processes, &[16, 32, 64]),
        (Mode::PerAgent, &[8, 16, 24]),
        (Mode::PerAgentPrevious, &[16, 24, 32]),
    ];
    for (mode, ns) in ladders {
        for kind in ["chain", "tree"] {
            let mut tried = Vec::new();
            let mut best = None;
            for &n in ns {
                let o = match run(kind, n, 10.0, mode, &exe) {
                    Ok(o) => o,
                    Err(e) => {
                        tried.push(format!("{n} (failed: {e})"));
                        break;
                    }
                };
                tried.push(format!("{n} ({})", o.overruns));
                if o.overruns == 0 {
                    best = Some(n);
                } else {
                    break;
                }
            }
            println!(
                "| {} | {kind} | {} | {} |",
                mode.label(),
                tried.join(", "),
                best.map_or("none".into(), |n| n.to_string())
            );
        }
    }
}
