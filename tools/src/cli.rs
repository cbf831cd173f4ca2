//! Raw command-line arguments (clap). Validation into scenarios and run
//! settings happens in the commands.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};

/// Armada: distributed adaptive leader-following control of robot-arm teams
/// as a deterministic 1 kHz runtime.
#[derive(Debug, Parser)]
#[command(name = "armada", version, about)]
pub struct Cli {
    /// More log output on stderr (-v: debug, -vv: trace).
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    pub verbose: u8,
    /// Only errors on stderr.
    #[arg(short, long, global = true, conflicts_with = "verbose")]
    pub quiet: bool,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Lockstep simulation on the simulated clock (deterministic, fast).
    Sim(SimArgs),
    /// Many lockstep runs of seeded perturbations of a scenario on every
    /// core: settle times and whether the paper's claims held, per case.
    Sweep(SweepArgs),
    /// The scenario in real time (1 kHz frames over iceoryx2, deadline monitoring).
    Run(RunArgs),
    /// One executor of a `run --processes` (started by the supervisor).
    #[command(hide = true)]
    Task(TaskCliArgs),
    /// Hardware-in-the-loop rehearsal: plants in their own process on their
    /// own clock, controllers as processes, seeded faults, crash-restart.
    Hil(HilArgs),
    /// One process of an `armada hil` (started by the supervisor).
    #[command(hide = true)]
    HilChild(HilChildArgs),
    /// Validate a scenario: graph, topological order, Lemma 1, gain
    /// warnings, and the estimated frame time of a placement.
    Check(CheckArgs),
    /// Plots and tables from a run directory.
    Report(ReportArgs),
    /// Re-run a real-time run offline from its recorded data flow and
    /// check that its trajectory is reproduced bit for bit.
    Replay(ReplayArgs),
    /// A long real-time run (`run` for N ticks), optionally under a bounded
    /// CPU load on every core that it starts and stops itself.
    Soak(SoakArgs),
    /// Every host of a deployment file on this machine (each in its network
    /// namespace, if the file names one), supervised, their run directories
    /// merged into one report.
    Deploy(DeployArgs),
    /// Edge latency at 1 kHz: Zenoh between two hosts next to a local
    /// iceoryx2 edge (one side; `tools/net-bench.sh` runs both).
    #[command(hide = true)]
    NetBench(NetBenchArgs),
}

#[derive(Debug, Args)]
pub struct NetBenchArgs {
    /// `send` (1 kHz, also the local iceoryx2 edge) or `receive`.
    #[arg(long)]
    pub role: String,
    /// Names the run's Zenoh keys and iceoryx2 domain.
    #[arg(long, default_value = "edge")]
    pub key: String,
    #[arg(long)]
    pub listen: Vec<String>,
    #[arg(long)]
    pub connect: Vec<String>,
    #[arg(long, default_value_t = 10_000)]
    pub ticks: u64,
    #[arg(long, default_value = "auto")]
    pub rt: String,
    /// The receiver reads the frames from its own iceoryx2 domain, where
    /// iceoryx2's Zenoh link tunnel puts them (`tools/tunnel-bench.sh`).
    #[arg(long)]
    pub via_tunnel: bool,
}

#[derive(Debug, Args)]
pub struct DeployArgs {
    /// The deployment file (TOML: name, scenario, [[hosts]]).
    pub file: PathBuf,
    /// Run length in seconds (default: the scenario's duration_s).
    #[arg(long, value_name = "S")]
    pub duration: Option<f64>,
    /// Report directory (default: out/<deployment>-deploy).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Real-time setup of every host: auto, on, off.
    #[arg(long, value_name = "MODE", default_value = "auto")]
    pub rt: String,
    /// Print the merged summary as JSON.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// Run directory of `armada run` (scenario.toml, dataflow.bin, trajectory.csv).
    pub dir: PathBuf,
    /// Where the replay's files go (default: DIR/replay).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct SoakArgs {
    /// The run: scenario, mode, placement and output, as for `run`.
    #[command(flatten)]
    pub run: RunArgs,
    /// Ticks to run.
    #[arg(long, value_name = "N")]
    pub ticks: u64,
    /// Load every core with a SCHED_OTHER thread streaming 32 MiB while the
    /// run lasts (bounded: it stops by itself 60 s after the planned end).
    #[arg(long)]
    pub load: bool,
}

#[derive(Debug, Clone, Args)]
pub struct ScenarioArg {
    /// Scenario TOML file (default: the embedded paper scenario).
    pub scenario: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct SimArgs {
    #[command(flatten)]
    pub scenario: ScenarioArg,
    /// Run length in seconds (default: the scenario's duration_s).
    #[arg(long, value_name = "S")]
    pub duration: Option<f64>,
    #[command(flatten)]
    pub output: OutputArgs,
}

#[derive(Debug, Args)]
pub struct SweepArgs {
    #[command(flatten)]
    pub scenario: ScenarioArg,
    /// Number of cases (perturbed copies of the scenario).
    #[arg(long, value_name = "N")]
    pub cases: u64,
    /// Seed of the perturbations: case i's values depend only on (seed, i).
    #[arg(long, value_name = "S")]
    pub seed: u64,
    /// A varied quantity, repeatable: q0=±A (or q0=+-A: every initial joint
    /// angle plus uniform in [-A, A] rad) | theta0=LO..HI (every component
    /// of every Θ̂(0) uniform in [LO, HI]) | k=LO..HI (one switching gain
    /// per agent, on all its joints, uniform in [LO, HI]).
    #[arg(long = "vary", value_name = "SPEC")]
    pub vary: Vec<String>,
    /// Worker threads (default: the number of available cores).
    #[arg(long, value_name = "J")]
    pub jobs: Option<usize>,
    /// Run length of each case in seconds (default: the scenario's duration_s).
    #[arg(long, value_name = "S")]
    pub duration: Option<f64>,
    /// Output directory (default: out/<scenario>-sweep).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

/// Where a run's files go and what is printed.
#[derive(Debug, Clone, Args)]
pub struct OutputArgs {
    /// Output directory (default: out/<scenario>-<command>).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Write PNG plots and report.md into the output directory.
    #[arg(long)]
    pub report: bool,
    /// Print the summary as JSON on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct ReportArgs {
    /// Run directory holding trajectory.csv (and summary.json).
    pub dir: PathBuf,
}

#[derive(Debug, Args)]
pub struct CheckArgs {
    #[command(flatten)]
    pub scenario: ScenarioArg,
    /// Estimate this placement (`per-agent` or a placement file; default:
    /// the default placement).
    #[arg(long, value_name = "per-agent|FILE")]
    pub placement: Option<PathBuf>,
    /// Estimate the executors as processes (as `run --processes`).
    #[arg(long)]
    pub processes: bool,
}

#[derive(Debug, Clone, Args)]
pub struct RunArgs {
    #[command(flatten)]
    pub scenario: ScenarioArg,
    /// Run length in seconds (default: until Ctrl-C).
    #[arg(long, value_name = "S")]
    pub duration: Option<f64>,
    #[command(flatten)]
    pub output: OutputArgs,
    /// One OS process per executor (task group) instead of threads.
    #[arg(long)]
    pub processes: bool,
    /// Real-time setup: auto (take what the host grants), on (fail if refused), off.
    #[arg(long, value_name = "MODE", default_value = "auto")]
    pub rt: String,
    /// `per-agent` (plants on CPU 0, the leader and every agent an executor
    /// of its own), or a placement file (TOML: [[executor]] name, cpu,
    /// tasks, optional priority).
    #[arg(long, value_name = "per-agent|FILE")]
    pub placement: Option<PathBuf>,
    /// Run a placement whose estimated frame time exceeds the deadline
    /// (see `armada check --placement`).
    #[arg(long)]
    pub force: bool,
    /// Run one host's part of this deployment file (with --host).
    #[arg(long, value_name = "FILE", requires = "host", conflicts_with_all = ["processes", "placement"])]
    pub deployment: Option<PathBuf>,
    /// The host of --deployment to run.
    #[arg(long, value_name = "NAME", requires = "deployment")]
    pub host: Option<String>,
    /// With --deployment: start the host again from the run directory of
    /// its run before (which died), joining the other hosts' ticks.
    #[arg(long, value_name = "DIR", requires = "deployment")]
    pub resume: Option<PathBuf>,
    /// Test hook: make an agent compute for extra µs in one tick, a real
    /// overrun: `agent/<i>@<tick>:<µs>`.
    #[arg(long, value_name = "SPEC", hide = true)]
    pub inject_overrun: Option<String>,
    /// Test hook: stop a task's thread (it sleeps) for µs in one tick, as
    /// a host stall does: a controller's before it reads its inputs, a
    /// plant's after its samples are out, before it looks for its commands:
    /// `<leader/0|agent/<i>|plant/<i>>@<tick>:<µs>`.
    #[arg(
        long,
        value_name = "SPEC",
        hide = true,
        conflicts_with = "inject_overrun"
    )]
    pub inject_stall: Option<String>,
    /// Test hook (threads): stop the record writer's thread for µs at the
    /// first record of a tick, so the tasks' record queue fills and drops:
    /// `<tick>:<µs>`.
    #[arg(long, value_name = "SPEC", hide = true, conflicts_with_all = ["processes", "deployment"])]
    pub inject_writer_stall: Option<String>,
    /// Test hook (threads): before the executors start, open a service of
    /// another payload type under executor E's control-frame name, so that
    /// E cannot open its port: `<E>` (an executor's index in the placement).
    #[arg(long, value_name = "E", hide = true, conflicts_with_all = ["processes", "deployment"])]
    pub inject_port_conflict: Option<usize>,
}

#[derive(Debug, Args)]
pub struct TaskCliArgs {
    #[arg(long)]
    pub dir: PathBuf,
    #[arg(long)]
    pub run_id: String,
    #[arg(long)]
    pub executor: String,
    /// Comma-separated task names (plant/<i>, leader/0, agent/<i>).
    #[arg(long)]
    pub tasks: String,
    #[arg(long)]
    pub cpu: Option<usize>,
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=99))]
    pub priority: u8,
    #[arg(long)]
    pub ledger_slots: usize,
    #[arg(long)]
    pub seat: usize,
    /// Comma-separated ledger slots of the executors ahead on this core.
    #[arg(long, default_value = "")]
    pub seat_ahead: String,
    #[arg(long)]
    pub ticks: u64,
    #[arg(long, default_value = "auto")]
    pub rt: String,
    #[arg(long)]
    pub deadline_ns: u64,
    #[arg(long)]
    pub spin_ns: u64,
    #[arg(long)]
    pub inject: Option<String>,
}

#[derive(Debug, Args)]
pub struct HilArgs {
    /// Scenario, duration and output, as for `sim`.
    #[command(flatten)]
    pub run: SimArgs,
    /// A fault, repeatable: drop:edge=2->1,p=0.05 | delay:edge=2->1,by=3 |
    /// stall:agent=1,at=2.0,ms=50 | kill:agent=1,at=2.0 |
    /// leader-loss:at=1.0,ms=200 | nan:plant=2,at=1.0,ticks=20 | drift:ppm=200
    #[arg(long = "fault", value_name = "SPEC")]
    pub faults: Vec<String>,
    /// Seed of the fault plan's random decisions.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Replay a HIL run: its faults.toml (seed and faults) and, unless a
    /// SCENARIO is given, its scenario.toml.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["faults", "seed"])]
    pub replay: Option<PathBuf>,
    /// Real-time setup: auto (take what the host grants), on (fail if refused), off.
    #[arg(long, value_name = "MODE", default_value = "auto")]
    pub rt: String,
    /// Rehearse on the simulated clock instead: the fault plan's data flow
    /// on a host that never stalls, deterministic and as fast as `sim`.
    #[arg(long)]
    pub lockstep: bool,
    /// Test hook: the first process of a role stops its record writer's
    /// thread for µs at the first record of a tick, so records wait in its
    /// crash journal: `<leader|agent/<i>|plant-host>@<tick>:<µs>`.
    #[arg(long, value_name = "SPEC", hide = true, conflicts_with = "lockstep")]
    pub inject_writer_stall: Option<String>,
}

#[derive(Debug, Args)]
pub struct HilChildArgs {
    #[arg(long)]
    pub dir: PathBuf,
    #[arg(long)]
    pub run_id: String,
    /// plant-host, leader or agent/<i>.
    #[arg(long)]
    pub role: String,
    #[arg(long, default_value_t = 0)]
    pub generation: u32,
    #[arg(long)]
    pub ticks: u64,
    #[arg(long)]
    pub cpu: Option<usize>,
    #[arg(long, default_value = "auto")]
    pub rt: String,
    #[arg(long)]
    pub restore: Option<PathBuf>,
    /// Test hook: `<tick>:<µs>`, see `hil --inject-writer-stall`.
    #[arg(long, value_name = "SPEC", hide = true)]
    pub writer_stall: Option<String>,
}
