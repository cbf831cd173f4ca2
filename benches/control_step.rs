//! Micro-benches of the per-tick compute: one agent control step (with its
//! estimator update), the estimator update alone, one plant RK4 tick, and
//! the Lemma 1 analysis of a graph.

use std::hint::black_box;

use armada::scenario::{PAPER_TOML, Scenario};
use armada_agents::{
    AgentController, AgentGains, AgentInputs, Discretisation, Estimator, EstimatorParams, Graph,
    NeighbourSample, SignMode, SlidingGains, lemma1,
};
use armada_plant::math::Vector;
use armada_plant::{ArmModel, ArmState, Geometry, SimulatedArm};
use criterion::{BatchSize, BenchmarkId, Criterion, criterion_group, criterion_main};

const PERIOD: f64 = 1e-3;
const TREE8: &str = include_str!("../scenarios/tree8.toml");

/// A realistic, nonzero state: q_j = 0.3 + 0.2 j rad, q̇_j = 0.5 − 0.15 j rad/s.
fn state<const N: usize>() -> (Vector<N>, Vector<N>) {
    let q = Vector::<N>::from_fn(|j, _| 0.3 + 0.2 * j as f64);
    let dq = Vector::<N>::from_fn(|j, _| 0.5 - 0.15 * j as f64);
    (q, dq)
}

fn geometry<const N: usize>() -> Geometry<N> {
    Geometry::uniform_rods([0.5; N]).expect("geometry")
}

fn params<const N: usize>() -> EstimatorParams<N> {
    EstimatorParams {
        kappa: 0.02,
        kff: 2.0,
        w0: 1.0,
        gamma: Vector::<N>::repeat(1.0),
        omega1: 2.0,
        omega2: 0.05,
        theta0: Vector::<N>::repeat(1.25),
        discretisation: Discretisation::Explicit,
    }
}

/// One agent pinned to the leader, warmed up so the estimator is running.
fn controller<const N: usize>() -> AgentController<N> {
    let graph = Graph::new(&[vec![0.0]], &[1.0]).expect("graph");
    let gains = AgentGains {
        sliding: SlidingGains {
            rho: 1.5,
            lambda: Vector::<N>::repeat(10.0),
        },
        k: Vector::<N>::repeat(60.0),
        eta: 1.0,
        sign_mode: SignMode::SatR { delta: 0.03 },
        torque_limit: None,
    };
    let mut c = AgentController::new(0, &graph, geometry::<N>(), gains, params::<N>(), PERIOD)
        .expect("controller");
    let (q, dq) = state::<N>();
    let (q0, dq0) = (q.add_scalar(0.05), dq.add_scalar(-0.1));
    let tau = Vector::<N>::repeat(2.0);
    for k in 0..100 {
        c.step(&AgentInputs {
            q: &q,
            dq: &dq,
            tau_applied_prev: (k > 0).then_some(&tau),
            gap: 1,
            adapt: true,
            leader: Some((&q0, &dq0)),
            neighbours: &[],
        });
    }
    c
}

fn control_step<const N: usize>(c: &mut Criterion) {
    let warm = controller::<N>();
    let (q, dq) = state::<N>();
    let (q0, dq0) = (q.add_scalar(0.05), dq.add_scalar(-0.1));
    let tau = Vector::<N>::repeat(2.0);
    let none: [NeighbourSample<N>; 0] = [];
    c.bench_function(&format!("agent_control_step/n={N}"), |b| {
        b.iter_batched_ref(
            || warm.clone(),
            |ctl| {
                ctl.step(black_box(&AgentInputs {
                    q: &q,
                    dq: &dq,
                    tau_applied_prev: Some(&tau),
                    gap: 1,
                    adapt: true,
                    leader: Some((&q0, &dq0)),
                    neighbours: &none,
                }))
            },
            BatchSize::SmallInput,
        )
    });
}

fn estimator_update<const N: usize>(c: &mut Criterion) {
    let geo = geometry::<N>();
    let (q, dq) = state::<N>();
    let mut warm = Estimator::new(params::<N>(), PERIOD).expect("estimator");
    let regs = geo.regressors(&q, &dq);
    let tau = Vector::<N>::repeat(2.0);
    warm.update(&regs, None);
    for _ in 0..100 {
        warm.update(&regs, Some(&tau));
    }
    c.bench_function(&format!("estimator_update/n={N}"), |b| {
        b.iter_batched_ref(
            || warm.clone(),
            |e| e.update(black_box(&regs), Some(black_box(&tau))),
            BatchSize::SmallInput,
        )
    });
}

fn plant_step<const N: usize>(c: &mut Criterion) {
    let model = ArmModel::new(geometry::<N>(), Vector::<N>::repeat(1.25)).expect("model");
    let (q, dq) = state::<N>();
    let arm = SimulatedArm::new(model, ArmState { q, dq });
    let tau = Vector::<N>::from_fn(|j, _| 3.0 - j as f64);
    c.bench_function(&format!("plant_rk4_step/n={N}"), |b| {
        b.iter_batched_ref(
            || arm.clone(),
            |a| a.step(black_box(&tau), PERIOD),
            BatchSize::SmallInput,
        )
    });
}

fn lemma(c: &mut Criterion) {
    let paper = Scenario::from_toml(PAPER_TOML).expect("paper").graph;
    let text = TREE8.replacen("agents = 8", "agents = 64", 1);
    let tree64 = Scenario::from_toml(&text).expect("tree64").graph;
    assert_eq!(tree64.agents(), 64);
    let mut g = c.benchmark_group("lemma1");
    for (name, graph) in [("paper", &paper), ("tree64", &tree64)] {
        g.bench_with_input(BenchmarkId::from_parameter(name), graph, |b, graph| {
            b.iter(|| lemma1(black_box(graph)))
        });
    }
    g.finish();
}

fn benches(c: &mut Criterion) {
    control_step::<2>(c);
    control_step::<6>(c);
    estimator_update::<2>(c);
    estimator_update::<6>(c);
    plant_step::<2>(c);
    plant_step::<6>(c);
    lemma(c);
}

criterion_group!(control, benches);
criterion_main!(control);
