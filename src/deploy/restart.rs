//! A host that died starts again from what its run before kept.
//!
//! Every host's records (`records.bin`) carry, besides the trajectory and
//! the data flow, its agents' estimator snapshots after every tick they
//! computed ([`Record::Snapshot`]). The writer thread writes them as they
//! come, so a host killed with SIGKILL leaves them on disk up to its last
//! flush (at most 50 ms before it died). `armada run --deployment FILE
//! --host NAME --resume DIR` reads the run directory `DIR` of the host's
//! run before and starts again from it ([`Restart`]):
//! - each plant's arm where its last record left it, advanced over that
//!   tick, then in safe stop tick by tick up to the first tick the host
//!   runs again, as its drive held it while the host was gone; it leaves
//!   the stop by its resume rule once commands come;
//! - each agent from its last complete snapshot, having received nothing:
//!   it withholds its command until its inputs come again;
//! - the leader as it is (it keeps no state).
//!
//! The host joins the others' ticks from their clock messages
//! ([`super::clock::join`]). `armada deploy` merges the host's runs into
//! one report, and `armada replay` does the same restart from the same
//! records ([`crate::replay::Feed::with_restarts`]).

use std::collections::BTreeMap;
use std::path::Path;

use serde_json::{Value, json};

use super::Host;
use super::host::RECORDS_FILE;
use crate::engine::{PlantLast, Restart};
use crate::messages::{EstimatorSnapshot, Joints};
use crate::realtime::placement::TaskRef;
use crate::record::{RECORD_BYTES, Record};

/// The records of a run directory's `records.bin`, in the order written;
/// a record cut short at the end (the host died while writing it) is left
/// out.
pub fn read_records(path: &Path) -> std::io::Result<Vec<Record>> {
    let bytes = std::fs::read(path)?;
    Ok(bytes
        .chunks_exact(RECORD_BYTES)
        .filter_map(|c| c.try_into().ok().and_then(Record::decode))
        .collect())
}

/// A snapshot's tick and the parts of it come so far.
type Parts = (u64, Vec<Option<[Joints; 3]>>);

/// Each agent's last complete estimator snapshot in `records`.
pub fn last_snapshots(records: &[Record]) -> Result<Vec<EstimatorSnapshot>, String> {
    // Per agent: the tick being assembled and its parts so far.
    let mut assembling: BTreeMap<u32, Parts> = BTreeMap::new();
    let mut done: BTreeMap<u32, EstimatorSnapshot> = BTreeMap::new();
    for r in records {
        let Record::Snapshot {
            tick,
            agent,
            dof,
            part,
            parts,
            reals,
        } = *r
        else {
            continue;
        };
        let a = assembling
            .entry(agent)
            .or_insert_with(|| (tick, vec![None; usize::from(parts)]));
        if a.0 != tick || a.1.len() != usize::from(parts) {
            *a = (tick, vec![None; usize::from(parts)]);
        }
        if let Some(p) = a.1.get_mut(usize::from(part)) {
            *p = Some(reals);
        }
        if a.1.iter().all(Option::is_some) {
            let values = a.1.iter().flatten().flatten().flatten().copied();
            let snap = EstimatorSnapshot::from_values(tick, agent, u32::from(dof), 0, values)
                .map_err(|v| format!("agent {agent}'s snapshot of tick {tick}: {v}"))?;
            done.insert(agent, snap);
        }
    }
    Ok(done.into_values().collect())
}

/// What host `host` starts again from, out of the run directory `dir` of
/// its run before (the first tick is set when the host has joined the
/// others), and a note for `summary.json`.
pub fn from_dir(dir: &Path, host: &Host) -> Result<(Restart, Value), String> {
    let path = dir.join(RECORDS_FILE);
    let records = read_records(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut plants: BTreeMap<u32, PlantLast> = BTreeMap::new();
    for r in &records {
        if let Record::Plant {
            tick,
            arm,
            q,
            dq,
            tau,
            ..
        } = *r
            && host.runs(TaskRef::Plant(arm))
        {
            plants.insert(
                arm,
                PlantLast {
                    arm,
                    tick,
                    q,
                    dq,
                    tau,
                },
            );
        }
    }
    let mut snapshots = last_snapshots(&records)?;
    snapshots.retain(|s| host.agents.contains(&s.sender));
    let note = json!({
        "from": dir.display().to_string(),
        "records": records.len(),
        "plants": plants.values().map(|p| json!({ "arm": p.arm, "last_tick": p.tick })).collect::<Vec<_>>(),
        "snapshots": snapshots.iter().map(|s| json!({ "agent": s.sender, "tick": s.tick })).collect::<Vec<_>>(),
    });
    Ok((
        Restart {
            first_tick: 0,
            plants: plants.into_values().collect(),
            snapshots,
        },
        note,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::record::{SNAPSHOT_PART_REALS, snapshot_parts};

    /// The parts of a dof-2 snapshot whose reals are `base`, `base + 1`, …
    fn parts(tick: u64, agent: u32, base: f64) -> Vec<Record> {
        let n = snapshot_parts(2);
        let mut v = (0..).map(|i| base + f64::from(i));
        let mut first = true;
        (0..n)
            .map(|part| {
                let mut reals = [[0.0; armada_plant::math::MAX_DOF]; 3];
                for (i, x) in reals.iter_mut().flatten().enumerate() {
                    if part * SNAPSHOT_PART_REALS + i < crate::messages::snapshot_len(2) {
                        *x = if first { 1.0 } else { v.next().unwrap_or(0.0) };
                        first = false;
                    }
                }
                Record::Snapshot {
                    tick,
                    agent,
                    dof: 2,
                    part: part as u8,
                    parts: n as u8,
                    reals,
                }
            })
            .collect()
    }

    #[test]
    fn the_last_complete_snapshot_of_each_agent_is_kept_and_a_cut_one_is_not() {
        let mut records = parts(7, 2, 10.0);
        records.extend(parts(8, 2, 20.0));
        records.extend(parts(8, 1, 30.0));
        // Agent 2's snapshot of tick 9 lost its last part (the host died).
        let mut cut = parts(9, 2, 40.0);
        cut.pop();
        records.extend(cut);
        let snaps = last_snapshots(&records).expect("snapshots");
        assert_eq!(snaps.len(), 2);
        assert_eq!((snaps[0].sender, snaps[0].tick), (1, 8));
        assert_eq!((snaps[1].sender, snaps[1].tick), (2, 8));
        // started, then Θ̂ = (20, 21).
        assert_eq!(snaps[1].started, 1);
        assert_eq!(&snaps[1].vectors[0][..2], &[20.0, 21.0]);
    }

    #[test]
    fn a_snapshot_with_a_value_that_is_not_finite_is_refused_naming_the_agent() {
        let mut records = parts(3, 2, 1.0);
        if let Some(Record::Snapshot { reals, .. }) = records.first_mut() {
            reals[0][1] = f64::NAN;
        }
        let e = last_snapshots(&records).expect_err("refused");
        assert!(e.contains("agent 2's snapshot of tick 3"), "{e}");
    }
}
