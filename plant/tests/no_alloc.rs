//! Nothing on the per-tick path allocates: a plant tick, the model's terms,
//! the forward and inverse dynamics and the regressors, for N = 2 (the
//! closed form) and N = 3, 6 (the n-link sums).

use armada_plant::math::{Vector, sin_cos};
use armada_plant::{ArmModel, ArmState, Geometry, SimulatedArm, rk4_step};
use armada_runtime::alloc_count::{CountingAlloc, allocations_in};

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

fn per_tick<const N: usize>() {
    let geo = Geometry::uniform_rods([0.6; N]).expect("valid geometry");
    let model = ArmModel::new(geo, Vector::<N>::repeat(1.2)).expect("valid masses");
    let q = Vector::<N>::from_fn(|j, _| 0.3 + 0.2 * j as f64);
    let dq = Vector::<N>::from_fn(|j, _| 0.5 - 0.15 * j as f64);
    let tau = Vector::<N>::repeat(2.0);
    let mut arm = SimulatedArm::new(model, ArmState { q, dq })
        .with_substeps(2)
        .expect("valid substeps");
    let mut sink = 0.0;
    let n = allocations_in(|| {
        for _ in 0..100 {
            arm.step(&tau, 1e-3);
            let s = rk4_step(&model, arm.state(), &tau, &Vector::zeros(), 1e-3);
            let d = model.dynamics(&s.q, &s.dq);
            let ddq = model.forward_dynamics(&s.q, &s.dq, &tau, &Vector::zeros());
            let t = model.inverse_dynamics(&s.q, &s.dq, &ddq);
            let r = geo.regressors(&s.q, &s.dq);
            let phi = geo.regressor_full(&s.q, &s.dq, &ddq);
            sink += d.mass_matrix[(0, 0)] + t[0] + r.h()[(0, 0)] + phi[(0, 0)];
            sink += sin_cos(s.q[0]).0;
        }
    });
    assert!(sink.is_finite());
    assert_eq!(n, 0, "N = {N}: {n} allocations");
}

#[test]
fn the_per_tick_path_does_not_allocate() {
    per_tick::<2>();
    per_tick::<3>();
    per_tick::<6>();
}

#[test]
fn the_counter_counts() {
    let n = allocations_in(|| drop(std::hint::black_box(vec![1u8; 16])));
    assert_eq!(n, 1);
}
