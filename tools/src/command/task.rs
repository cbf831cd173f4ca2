//! `armada task`: one executor of a `run --processes`, started by the supervisor.

use std::time::Duration;

use anyhow::Result;
use armada::realtime::processes::{TaskArgs, task_main};
use armada_runtime::ledger::LedgerSeat;

use crate::cli::TaskCliArgs;

pub fn run(a: &TaskCliArgs) -> Result<()> {
    let args = TaskArgs {
        dir: a.dir.clone(),
        run_id: a.run_id.clone(),
        executor: a.executor.clone(),
        cpu: a.cpu,
        priority: a.priority,
        ledger_slots: a.ledger_slots,
        seat: LedgerSeat {
            slot: a.seat,
            ahead: a
                .seat_ahead
                .split(',')
                .filter(|s| !s.is_empty())
                .map(|s| {
                    s.parse()
                        .map_err(|e| anyhow::anyhow!("--seat-ahead {s:?}: {e}"))
                })
                .collect::<Result<_>>()?,
        },
        tasks: a.tasks.split(',').map(str::to_owned).collect(),
        ticks: a.ticks,
        rt: a.rt.parse().map_err(|e| anyhow::anyhow!("--rt: {e}"))?,
        deadline: Duration::from_nanos(a.deadline_ns),
        spin_margin: Duration::from_nanos(a.spin_ns),
        inject: a.inject.clone(),
    };
    task_main(&args)?;
    Ok(())
}
