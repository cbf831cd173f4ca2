//! `trajectory.csv`: one row per tick, columns found by name.

use std::collections::HashMap;
use std::path::Path;

use super::ReportError;
use super::csv::{Reader, bad_header};

/// The per-arm and per-agent quantities of one column group.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub(crate) enum Quantity {
    /// Joint angle q [rad], arms 0..=N.
    Q,
    /// Joint velocity q̇ [rad/s], arms 0..=N.
    Dq,
    /// Applied joint torque τ [N·m], arms 0..=N.
    Tau,
    /// Control torque τ_c [N·m], agents 1..=N.
    TauC,
    /// Link-mass estimate θ̂ [kg], agents 1..=N.
    Theta,
    /// Position consensus error e_A [rad], agents 1..=N.
    EA,
}

impl Quantity {
    /// Longest prefix first, so `tauc` is tried before `tau`.
    const BY_PREFIX_LENGTH: [Self; 6] = [
        Self::Theta,
        Self::TauC,
        Self::Tau,
        Self::Dq,
        Self::EA,
        Self::Q,
    ];

    fn prefix(self) -> &'static str {
        match self {
            Self::Q => "q",
            Self::Dq => "dq",
            Self::Tau => "tau",
            Self::TauC => "tauc",
            Self::Theta => "theta",
            Self::EA => "eA",
        }
    }

    /// Splits `q12_3` into `(Q, 12, 3)`.
    fn parse(name: &str) -> Option<(Self, usize, usize)> {
        Self::BY_PREFIX_LENGTH.iter().find_map(|&q| {
            let rest = name.strip_prefix(q.prefix())?;
            let (i, j) = rest.split_once('_')?;
            let digits = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
            if !digits(i) || !digits(j) {
                return None;
            }
            Some((q, i.parse().ok()?, j.parse().ok()?))
        })
    }
}

/// The whole trajectory, column by column.
#[derive(Debug)]
pub(crate) struct Trajectory {
    /// Time of each row [s].
    pub t: Vec<f64>,
    /// Followers N (arm 0 is the leader).
    pub agents: usize,
    /// Joints per arm n.
    pub joints: usize,
    columns: Vec<Vec<f64>>,
    index: HashMap<(Quantity, usize, usize), usize>,
}

impl Trajectory {
    /// Reads `path`. Needs `t` and every `q{i}_{j}` for i in 0..=N, j in 1..=n,
    /// where N and n are the largest indices among the `q` columns; the other
    /// groups are optional (their figures are left out).
    pub(crate) fn read(path: &Path) -> Result<Self, ReportError> {
        let text = std::fs::read_to_string(path).map_err(|e| ReportError::io(path, e))?;
        let mut reader = Reader::new(path, &text)?;
        let t_col = reader.column("t")?;
        let mut index = HashMap::new();
        for (k, name) in reader.header.iter().enumerate() {
            if let Some(key) = Quantity::parse(name) {
                index.insert(key, k);
            }
        }
        let qs = index.keys().filter(|(q, _, _)| *q == Quantity::Q);
        let agents = qs.clone().map(|&(_, i, _)| i).max();
        let joints = qs.map(|&(_, _, j)| j).max();
        let (Some(agents), Some(joints)) = (agents, joints) else {
            return Err(bad_header(path, "no `q{i}_{j}` columns".into()));
        };
        if joints == 0 {
            return Err(bad_header(
                path,
                "joints are numbered from 1 (`q0_1`)".into(),
            ));
        }
        for i in 0..=agents {
            for j in 1..=joints {
                if !index.contains_key(&(Quantity::Q, i, j)) {
                    return Err(bad_header(path, format!("no `q{i}_{j}` column")));
                }
            }
        }

        let width = reader.header.len();
        let mut columns = vec![Vec::new(); width];
        let mut fields = Vec::with_capacity(width);
        while let Some(line) = reader.next_row(&mut fields)? {
            for (k, value) in fields.iter().enumerate() {
                // An empty cell is a value the run did not have (an agent
                // before its first computed tick): a gap in the figures.
                let x = if value.is_empty() {
                    f64::NAN
                } else {
                    reader.number(line, k, value)?
                };
                columns[k].push(x);
            }
        }
        if columns[t_col].is_empty() {
            return Err(ReportError::NoRows {
                path: path.to_path_buf(),
            });
        }
        let t = std::mem::take(&mut columns[t_col]);
        Ok(Self {
            t,
            agents,
            joints,
            columns,
            index,
        })
    }

    /// Column `{q}{i}_{j}` if the file has it.
    pub(crate) fn get(&self, q: Quantity, i: usize, j: usize) -> Option<&[f64]> {
        self.index
            .get(&(q, i, j))
            .map(|&k| self.columns[k].as_slice())
    }

    /// Whether every agent 1..=N has every joint of group `q`.
    pub(crate) fn has_all(&self, q: Quantity) -> bool {
        (1..=self.agents).all(|i| (1..=self.joints).all(|j| self.get(q, i, j).is_some()))
    }

    /// Euclidean norm over joints, row by row: ‖f(j)‖ for each tick.
    pub(crate) fn norm_over_joints(&self, f: impl Fn(usize, usize) -> f64) -> Vec<f64> {
        (0..self.t.len())
            .map(|row| {
                (1..=self.joints)
                    .map(|j| f(row, j).powi(2))
                    .sum::<f64>()
                    .sqrt()
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_split_into_group_arm_joint() {
        assert_eq!(Quantity::parse("q0_1"), Some((Quantity::Q, 0, 1)));
        assert_eq!(Quantity::parse("tauc2_3"), Some((Quantity::TauC, 2, 3)));
        assert_eq!(Quantity::parse("tau2_3"), Some((Quantity::Tau, 2, 3)));
        assert_eq!(Quantity::parse("eA10_2"), Some((Quantity::EA, 10, 2)));
        assert_eq!(Quantity::parse("q_1"), None);
        assert_eq!(Quantity::parse("q1_x"), None);
        assert_eq!(Quantity::parse("t"), None);
    }
}
