//! Zero-torque, undamped motion conserves energy under RK4 at 1 ms.

use armada_plant::math::{Real, Vector};
use armada_plant::{ArmModel, ArmState, Geometry, SimulatedArm};
use std::f64::consts::FRAC_PI_2;

const DT: Real = 1e-3;
const STEPS: usize = 10_000;
const TOLERANCE: Real = 1e-6;

/// Largest `|E(t) − E(0)| / scale` over 10 s, where `scale = |E(0)| + K(0) + U_span`
/// and `U_span = Σ m_j g (reach of COM j)` is the potential energy's amplitude
/// (E = K + U is zero-referenced at the base, so |E(0)| alone can be ≈ 0).
fn relative_drift<const N: usize>(model: ArmModel<N>, initial: ArmState<N>) -> Real {
    let geo = model.geometry;
    let energy = |s: &ArmState<N>| model.kinetic_energy(&s.q, &s.dq) + model.potential_energy(&s.q);
    let mut reach = 0.0;
    let mut u_span = 0.0;
    for j in 0..N {
        u_span += model.masses()[j] * geo.gravity() * (reach + geo.com()[j] * geo.length()[j]);
        reach += geo.length()[j];
    }
    let e0 = energy(&initial);
    let scale = e0.abs() + model.kinetic_energy(&initial.q, &initial.dq) + u_span;
    let mut sim = SimulatedArm::new(model, initial);
    let mut worst: Real = 0.0;
    for _ in 0..STEPS {
        sim.step(&Vector::zeros(), DT);
        worst = worst.max((energy(sim.state()) - e0).abs());
    }
    let drift = worst / scale;
    println!("N = {N}: E0 = {e0:.6} J, scale = {scale:.6} J, max relative drift = {drift:.3e}");
    drift
}

#[test]
fn energy_is_conserved_for_2_dof() {
    let geo = Geometry::point_masses([1.0, 1.0]).expect("valid geometry");
    let model = ArmModel::new(geo, Vector::<2>::new(1.0, 1.35)).expect("valid masses");
    let initial = ArmState {
        q: Vector::<2>::new(-0.5, 1.0),
        dq: Vector::<2>::new(1.0, -1.5),
    };
    assert!(relative_drift(model, initial) < TOLERANCE);
}

#[test]
fn energy_is_conserved_for_3_dof() {
    let geo = Geometry::new(
        [1.0, 0.8, 0.6],
        [0.5, 0.45, 1.0],
        [1.0 / 12.0, 0.1, 0.0],
        9.81,
    )
    .expect("valid geometry");
    let model = ArmModel::new(geo, Vector::<3>::new(2.0, 1.2, 0.6)).expect("valid masses");
    let initial = ArmState {
        q: Vector::<3>::new(0.3, -0.8, 1.2),
        dq: Vector::<3>::new(0.8, -1.0, 1.5),
    };
    assert!(relative_drift(model, initial) < TOLERANCE);
}

#[test]
fn energy_is_conserved_for_6_dof() {
    let geo = Geometry::uniform_rods([0.8, 0.7, 0.6, 0.5, 0.4, 0.3]).expect("valid geometry");
    let model = ArmModel::new(geo, Vector::<6>::from([3.0, 2.5, 2.0, 1.5, 1.0, 0.8]))
        .expect("valid masses");
    // Swinging about the hanging configuration: started upright instead, the
    // falling chain whips its light tip past 200 rad/s and RK4 at 1 ms drifts
    // by ~1e-4 (see `rk4_energy_error_is_fourth_order_for_a_whipping_chain`).
    let initial = ArmState {
        q: Vector::<6>::from([-FRAC_PI_2 + 0.5, -0.4, 0.3, -0.2, 0.6, -0.5]),
        dq: Vector::<6>::from([0.5, -0.6, 0.8, -0.5, 0.7, -0.4]),
    };
    assert!(relative_drift(model, initial) < TOLERANCE);
}

/// Energy error after `seconds` of zero-torque motion with `substeps` per 1 ms tick.
fn energy_error<const N: usize>(
    model: ArmModel<N>,
    initial: ArmState<N>,
    substeps: u32,
    seconds: Real,
) -> Real {
    let energy = |s: &ArmState<N>| model.kinetic_energy(&s.q, &s.dq) + model.potential_energy(&s.q);
    let mut sim = SimulatedArm::new(model, initial)
        .with_substeps(substeps)
        .expect("valid substeps");
    let ticks = (seconds / DT).round() as usize;
    let mut worst: Real = 0.0;
    for _ in 0..ticks {
        sim.step(&Vector::zeros(), DT);
        worst = worst.max((energy(sim.state()) - energy(&initial)).abs());
    }
    worst
}

#[test]
fn rk4_energy_error_is_fourth_order_for_a_whipping_chain() {
    // Started upright, a tapered 6-link chain falls and whips; the energy
    // error is then integrator error, shrinking ~16x per halving of the step.
    let geo = Geometry::uniform_rods([0.8, 0.7, 0.6, 0.5, 0.4, 0.3]).expect("valid geometry");
    let model = ArmModel::new(geo, Vector::<6>::from([3.0, 2.5, 2.0, 1.5, 1.0, 0.8]))
        .expect("valid masses");
    let initial = ArmState {
        q: Vector::<6>::from([0.5, -0.4, 0.3, -0.2, 0.6, -0.5]),
        dq: Vector::<6>::from([0.5, -0.6, 0.8, -0.5, 0.7, -0.4]),
    };
    let errors = [1, 2, 4].map(|s| energy_error(model, initial, s, 2.0));
    let [e1, e2, e4] = errors;
    println!(
        "whipping 6-DOF chain, 2 s, max |ΔE| at dt = 1, 0.5, 0.25 ms: {e1:.3e}, {e2:.3e}, {e4:.3e} J"
    );
    assert!(
        errors[0] / errors[1] > 8.0 && errors[1] / errors[2] > 8.0,
        "{errors:?}"
    );
}
