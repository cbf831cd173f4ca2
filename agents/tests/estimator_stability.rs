//! Regression: a real-time chain8 run whose agent 1 diverged. After host
//! stalls let its arm spin up, T·Γ·ω2·λ_max(W) passed 2 and the explicit
//! update of Θ̂ (eq. 29) went unstable: Θ̂ flipped sign and doubled every
//! tick until the torque overflowed. Replaying the agent's recorded samples
//! and torques reproduces the recorded Θ̂; the semi-implicit form, fed the
//! same inputs, stays bounded.

use armada_agents::estimator::{Discretisation, Estimator, EstimatorParams};
use armada_plant::Geometry;
use armada_plant::math::Vector;

struct Row {
    k: u64,
    computed: bool,
    q: Vector<2>,
    dq: Vector<2>,
    tau: Vector<2>,
}

fn rows() -> Vec<Row> {
    include_str!("fixtures/chain8-agent1-divergence.csv")
        .lines()
        .filter(|l| !l.starts_with('#') && !l.starts_with("k,"))
        .map(|l| {
            let v: Vec<f64> = l.split(',').map(|x| x.parse().expect("number")).collect();
            Row {
                k: v[0] as u64,
                computed: v[1] == 1.0,
                q: Vector::<2>::new(v[2], v[3]),
                dq: Vector::<2>::new(v[4], v[5]),
                tau: Vector::<2>::new(v[6], v[7]),
            }
        })
        .collect()
}

/// Θ̂ after each tick, and the largest T·Γ·ω2·λ_max(W) seen.
fn replay(discretisation: Discretisation) -> (Vec<Vector<2>>, f64) {
    // chain8.toml's arm and estimator.
    let geometry = Geometry::<2>::new([1.0, 1.0], [1.0, 1.0], [0.0, 0.0], 9.81).expect("geometry");
    let params = EstimatorParams {
        kappa: 0.02,
        kff: 2.0,
        w0: 1.0,
        gamma: Vector::<2>::new(1.0, 1.0),
        omega1: 2.0,
        omega2: 0.05,
        theta0: Vector::<2>::new(1.25, 1.25),
        discretisation,
    };
    let mut est = Estimator::new(params, 1e-3).expect("params");
    let mut held: Option<Vector<2>> = None;
    let mut started = false;
    let mut thetas = Vec::new();
    let mut worst = 0.0f64;
    for r in rows() {
        if r.computed {
            let regs = geometry.regressors(&r.q, &r.dq);
            est.update(&regs, held.as_ref().filter(|_| started));
            started = true;
        }
        held = Some(r.tau);
        let lam = est.state().w.symmetric_eigenvalues().max();
        worst = worst.max(1e-3 * 1.0 * 0.05 * lam);
        thetas.push(*est.theta());
        assert_eq!(thetas.len() as u64, r.k + 1);
    }
    (thetas, worst)
}

#[test]
fn explicit_update_reproduces_the_recorded_divergence() {
    let (thetas, worst) = replay(Discretisation::Explicit);
    assert!(worst > 2.0, "stability bound exceeded: {worst}");
    // Recorded by the run: Θ̂ at tick 1000 and the blow-up at 1366.
    let t = thetas[1000];
    assert!(
        (t[0] - 0.7252).abs() < 1e-3 && (t[1] - 0.2746).abs() < 1e-3,
        "{t}"
    );
    let last = thetas[1366];
    assert!(last[1].abs() > 100.0, "explicit Θ̂ at 1366: {last}");
}

#[test]
fn semi_implicit_update_stays_bounded_on_the_same_inputs() {
    let (thetas, worst) = replay(Discretisation::SemiImplicit);
    assert!(worst > 2.0, "the same stiff inputs: {worst}");
    for (k, t) in thetas.iter().enumerate() {
        assert!(
            t.iter().all(|x| x.is_finite() && (-0.5..3.0).contains(x)),
            "tick {k}: Θ̂ = {t}"
        );
    }
}
