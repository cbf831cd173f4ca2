//! `armada check`: the graph, its topological order, the Lemma 1 analysis
//! and gain warnings of a validated scenario. Warnings never fail a check.

use std::fmt::{self, Write as _};

use armada_agents::lemma1;
use armada_plant::math::Vector;
use armada_plant::{ArmModel, Geometry};

use crate::scenario::Scenario;
use crate::system::DofVisitor;

/// What `armada check` found.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckReport {
    pub text: String,
    pub warnings: Vec<String>,
}

impl fmt::Display for CheckReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.text)?;
        if self.warnings.is_empty() {
            writeln!(f, "no warnings")
        } else {
            for w in &self.warnings {
                writeln!(f, "warning: {w}")?;
            }
            Ok(())
        }
    }
}

fn fmt_list(v: &[f64]) -> String {
    let items: Vec<String> = v.iter().map(|x| format!("{x:.4}")).collect();
    format!("[{}]", items.join(", "))
}

/// Analyses a validated scenario.
pub fn check(s: &Scenario) -> CheckReport {
    crate::system::with_dof(s, Check)
}

struct Check;

impl DofVisitor for Check {
    type Output = CheckReport;

    fn visit<const N: usize>(self, s: &Scenario) -> CheckReport {
        let mut t = String::new();
        let mut warnings = Vec::new();
        let g = &s.graph;
        let n = g.agents();
        let _ = writeln!(
            t,
            "scenario {:?}: {n} agents, dof {}, T = {} s, {} s",
            s.name, s.dof, s.period, s.duration
        );
        let _ = writeln!(t, "graph (who listens to whom):");
        for i in 0..n {
            let mut from: Vec<String> = g
                .in_neighbours(i)
                .iter()
                .map(|&(j, a)| format!("agent {} (a={a})", j + 1))
                .collect();
            if g.pinning(i) > 0.0 {
                from.insert(0, format!("leader (b={})", g.pinning(i)));
            }
            let _ = writeln!(t, "  agent {} <- {}", i + 1, from.join(", "));
        }
        let order: Vec<String> = g.topological_order().map(|i| (i + 1).to_string()).collect();
        let _ = writeln!(t, "topological order: {}", order.join(" -> "));
        if let Some(l) = lemma1(g) {
            let _ = writeln!(t, "Lemma 1 (corrected P = diag(y/x)):");
            let _ = writeln!(t, "  x = (L+B)^-1 1   = {}", fmt_list(&l.x));
            let _ = writeln!(t, "  y = (L+B)^-T 1   = {}", fmt_list(&l.y));
            let _ = writeln!(t, "  P               = diag{}", fmt_list(&l.p));
            let _ = writeln!(
                t,
                "  eig(P(L+B)+(L+B)^T P) = {} -> {}",
                fmt_list(&l.eigenvalues),
                if l.positive_definite() {
                    "positive definite"
                } else {
                    "NOT positive definite"
                }
            );
            let _ = writeln!(
                t,
                "  with the paper's P = diag(x/y): eig = {}",
                fmt_list(&l.paper_eigenvalues)
            );
            if !l.positive_definite() {
                warnings.push("P(L+B)+(L+B)^T P is not positive definite".into());
            }
        }
        // Condition (38) at the initial states with N_i = η_i M_i(q_i(0))⁻¹.
        let geometry = Geometry::<N>::new(
            std::array::from_fn(|j| s.arm.length[j]),
            std::array::from_fn(|j| s.arm.com[j]),
            std::array::from_fn(|j| s.arm.inertia[j]),
            s.arm.gravity,
        );
        let Ok(geometry) = geometry else {
            return CheckReport { text: t, warnings };
        };
        let acc = leader_acceleration_bound(s);
        let mut sigma = Vec::new();
        let _ = writeln!(
            t,
            "gains (switching gain k_i against ||M_i q0''|| <= tr M_i(0) * {acc:.3} rad/s^2):"
        );
        for (i, a) in s.agents.iter().enumerate() {
            let Ok(model) = ArmModel::new(geometry, Vector::<N>::from_column_slice(&a.masses))
            else {
                continue;
            };
            let q0 = Vector::<N>::from_column_slice(&a.q0);
            let m = model.dynamics(&q0, &Vector::<N>::zeros()).mass_matrix;
            let sv = (m / a.gains.eta).try_inverse().map(|inv| {
                nalgebra::DMatrix::from_iterator(N, N, inv.iter().copied()).singular_values()
            });
            if let Some(sv) = sv {
                sigma.push((sv.min(), sv.max()));
            }
            // M's trace is largest with every relative joint at 0 (all cosines 1).
            let trace = model
                .dynamics(&Vector::<N>::zeros(), &Vector::<N>::zeros())
                .mass_matrix
                .trace();
            let bound = trace * acc;
            let kmin = a.gains.k.iter().copied().fold(f64::INFINITY, f64::min);
            let _ = writeln!(
                t,
                "  agent {}: k = {}, eta = {}, bound {bound:.2} N·m",
                i + 1,
                fmt_list(&a.gains.k),
                a.gains.eta
            );
            if kmin < bound {
                warnings.push(format!(
                    "agent {}: smallest switching gain k = {kmin} N·m is below the bound {bound:.2} N·m on ||M_{} q0''|| (conservative: trace bound); the agent may lose sliding",
                    i + 1, i + 1
                ));
            }
        }
        let holds = sigma.windows(2).all(|w| w[0].0 > w[1].1);
        let _ = writeln!(
            t,
            "condition (38) with N_i = eta_i M_i(q_i(0))^-1: {}",
            if holds { "holds" } else { "fails" }
        );
        if !holds {
            warnings.push("condition (38) fails at the initial states; it is only sufficient (docs/model.md): enforcing it with scalar eta wrecks the 1 kHz loop".into());
        }
        CheckReport { text: t, warnings }
    }
}

fn leader_acceleration_bound(s: &Scenario) -> f64 {
    s.leader
        .reference
        .iter()
        .map(|(_, terms)| {
            terms
                .iter()
                .map(|t| (t.amplitude * t.omega * t.omega).abs())
                .sum::<f64>()
        })
        .map(|a| a * a)
        .sum::<f64>()
        .sqrt()
}
