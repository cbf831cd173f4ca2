#![forbid(unsafe_code)]
//! The `armada` binary.

use std::io::Write as _;
use std::process::ExitCode;

use armada_tools::cli::{Cli, Command};
use armada_tools::command;
use clap::Parser;

fn main() -> ExitCode {
    let cli = Cli::parse();
    let level = match (cli.quiet, cli.verbose) {
        (true, _) => tracing::Level::ERROR,
        (false, 0) => tracing::Level::INFO,
        (false, 1) => tracing::Level::DEBUG,
        (false, _) => tracing::Level::TRACE,
    };
    // Zenoh (the deployment gateways) logs its session life at INFO and
    // warns that gossip is off, which Armada asks for: errors only, unless -vv.
    let zenoh_level = if cli.verbose >= 2 {
        level
    } else {
        tracing::Level::ERROR
    };
    use tracing_subscriber::layer::SubscriberExt as _;
    use tracing_subscriber::util::SubscriberInitExt as _;
    tracing_subscriber::registry()
        .with(
            tracing_subscriber::fmt::layer()
                .with_writer(std::io::stderr)
                .with_target(false),
        )
        .with(
            tracing_subscriber::filter::Targets::new()
                .with_default(level)
                .with_target("zenoh", zenoh_level),
        )
        .init();
    let result = match &cli.command {
        Command::Sim(a) => command::sim::run(a),
        Command::Sweep(a) => command::sweep::run(a),
        Command::Run(a) => command::run::run(a),
        Command::Task(a) => command::task::run(a),
        Command::Hil(a) => command::hil::run(a),
        Command::HilChild(a) => command::hil::child(a),
        Command::Check(a) => command::check::run(a),
        Command::Report(a) => command::report::run(a),
        Command::Soak(a) => command::soak::run(a),
        Command::Replay(a) => command::replay::run(a),
        Command::Deploy(a) => command::deploy::run(a),
        Command::NetBench(a) => command::deploy::net_bench(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // One write (task processes share this stderr), and a closed
            // stderr must not turn the error into a panic.
            let line = format!("armada: error: {e:#}\n");
            let _ = std::io::stderr().write_all(line.as_bytes());
            ExitCode::FAILURE
        }
    }
}
