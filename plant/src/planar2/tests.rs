//! The closed-form two-link path against the n-link path for random arms
//! and states.
//!
//! Every comparison is `‖fast − n-link‖∞ ≤ 1e-12 · S`, the ∞-norm (largest
//! absolute entry) of the difference against the ∞-norm scale S of the
//! quantity's terms, with `‖·‖` the largest absolute entry:
//! * M: `‖M‖`; Ṁ: `‖M‖ ‖q̇‖`; C q̇: `‖M‖ ‖q̇‖²`; G: `g (m_1 + m_2)(l_1 + l_2)`;
//! * τ = M q̈ + C q̇ + G: `‖M‖ ‖q̈‖ + ‖M‖ ‖q̇‖² + S_G`;
//! * q̈ = M⁻¹(τ − C q̇ − G − d ⊙ q̇): `‖M⁻¹‖ (‖M‖ ‖q̈‖ + ‖τ‖ + ‖M‖ ‖q̇‖² + S_G + ‖d ⊙ q̇‖)`
//!   (the first-order bound of M⁻¹'s and the right-hand side's perturbations);
//! * the regressors (unit masses): as M q̇, Ṁ q̇, C q̇ + G and τ with Θ = 1;
//! * one RK4 step of 1 ms: `‖q‖ + dt ‖q̇‖` for q, `‖q̇‖ + dt S_q̈` for q̇.

use crate::geometry::Geometry;
use crate::integrate::{ArmState, rk4_step, rk4_step_n_link, rk4_step_with};
use crate::math::{JointTrig, Matrix, Real, Vector};
use crate::model::ArmModel;
use proptest::prelude::*;

const TOLERANCE: Real = 1e-12;

#[derive(Clone, Debug)]
struct Case {
    geometry: Geometry<2>,
    masses: Vector<2>,
    q: Vector<2>,
    dq: Vector<2>,
    ddq: Vector<2>,
    tau: Vector<2>,
    damping: Vector<2>,
}

fn norm(x: &[Real]) -> Real {
    x.iter().fold(0.0, |m, v| m.max(v.abs()))
}

/// `‖got − want‖∞ / scale`.
fn ratio(got: &[Real], want: &[Real], scale: Real) -> Real {
    let err = got
        .iter()
        .zip(want)
        .fold(0.0, |m: Real, (a, b)| m.max((a - b).abs()));
    err / scale
}

/// The largest `‖fast − n-link‖∞ / S` over every quantity of `c`, with its name.
fn worst_ratio(c: &Case) -> (Real, &'static str) {
    let geo = &c.geometry;
    let model = ArmModel::new(*geo, c.masses).expect("valid masses");
    let (q, dq, ddq, tau, damping) = (&c.q, &c.dq, &c.ddq, &c.tau, &c.damping);
    let [l1, l2] = *geo.length();
    let mut worst = (0.0, "");
    let mut take = |r: Real, name: &'static str| {
        assert!(!r.is_nan(), "{name}: NaN");
        if r > worst.0 {
            worst = (r, name);
        }
    };

    let fast = geo.dynamics(&c.masses, q, dq);
    let slow = geo.dynamics_n_link(&c.masses, q, dq);
    let m = slow.mass_matrix;
    let (nm, nq, ndq) = (
        norm(m.as_slice()),
        norm(dq.as_slice()),
        norm(ddq.as_slice()),
    );
    let s_g = geo.gravity() * (c.masses[0] + c.masses[1]) * (l1 + l2);
    let s_c = nm * nq * nq;
    take(ratio(fast.mass_matrix.as_slice(), m.as_slice(), nm), "M");
    take(
        ratio(
            fast.mass_matrix_dot.as_slice(),
            slow.mass_matrix_dot.as_slice(),
            nm * nq,
        ),
        "Mdot",
    );
    take(
        ratio(fast.coriolis.as_slice(), slow.coriolis.as_slice(), s_c),
        "Cqdot",
    );
    take(
        ratio(fast.gravity.as_slice(), slow.gravity.as_slice(), s_g),
        "G",
    );

    // The lean n-link terms of the forward dynamics are the full ones.
    let (lean_m, lean_c, lean_g) = geo.mass_coriolis_gravity_n_link(&c.masses, q, dq);
    take(ratio(lean_m.as_slice(), m.as_slice(), nm), "lean M");
    take(
        ratio(lean_c.as_slice(), slow.coriolis.as_slice(), s_c),
        "lean Cqdot",
    );
    take(
        ratio(lean_g.as_slice(), slow.gravity.as_slice(), s_g),
        "lean G",
    );

    // Inverse dynamics.
    let s_tau = nm * ndq + s_c + s_g;
    let want_tau = geo.regressor_full_n_link(q, dq, ddq) * c.masses;
    take(
        ratio(
            model.inverse_dynamics(q, dq, ddq).as_slice(),
            want_tau.as_slice(),
            s_tau,
        ),
        "tau",
    );

    // Forward dynamics.
    let inv: Matrix<2> = m.try_inverse().expect("M invertible");
    let want = model.forward_dynamics_n_link(q, dq, tau, damping);
    let s_ddq = norm(inv.as_slice())
        * (nm * norm(want.as_slice())
            + norm(tau.as_slice())
            + s_c
            + s_g
            + norm(damping.component_mul(dq).as_slice()));
    take(
        ratio(
            model.forward_dynamics(q, dq, tau, damping).as_slice(),
            want.as_slice(),
            s_ddq,
        ),
        "ddq",
    );

    // Regressors, per unit mass.
    let unit = geo.dynamics_n_link(&Vector::repeat(1.0), q, dq);
    let nu = norm(unit.mass_matrix.as_slice());
    let s_gu = geo.gravity() * (l1 + l2);
    let (rf, rs) = (geo.regressors(q, dq), geo.regressors_n_link(q, dq));
    take(ratio(rf.m1.as_slice(), rs.m1.as_slice(), nu * nq), "phi_m1");
    take(
        ratio(rf.m2.as_slice(), rs.m2.as_slice(), nu * nq * nq),
        "phi_m2",
    );
    take(
        ratio(rf.vg.as_slice(), rs.vg.as_slice(), nu * nq * nq + s_gu),
        "phi_vg",
    );
    take(
        ratio(
            rf.h().as_slice(),
            rs.h().as_slice(),
            2.0 * nu * nq * nq + s_gu,
        ),
        "phi_h",
    );
    take(
        ratio(
            geo.regressor_vg(q, dq).as_slice(),
            rs.vg.as_slice(),
            nu * nq * nq + s_gu,
        ),
        "phi_vg alone",
    );
    take(
        ratio(
            geo.regressor_full(q, dq, ddq).as_slice(),
            geo.regressor_full_n_link(q, dq, ddq).as_slice(),
            nu * ndq + nu * nq * nq + s_gu,
        ),
        "phi",
    );

    // One RK4 step of 1 ms.
    let dt = 1e-3;
    let state = ArmState { q: *q, dq: *dq };
    let a = rk4_step(&model, &state, tau, damping, dt);
    let b = rk4_step_n_link(&model, &state, tau, damping, dt);
    take(
        ratio(a.q.as_slice(), b.q.as_slice(), norm(q.as_slice()) + dt * nq),
        "rk4 q",
    );
    take(
        ratio(a.dq.as_slice(), b.dq.as_slice(), nq + dt * s_ddq),
        "rk4 dq",
    );

    // The same three with q's sines and cosines given.
    let trig = JointTrig::of(q);
    take(
        ratio(
            model
                .inverse_dynamics_at(q, dq, ddq, Some(&trig))
                .as_slice(),
            want_tau.as_slice(),
            s_tau,
        ),
        "tau, trig given",
    );
    let ra = geo.regressors_at(q, dq, Some(&trig));
    take(
        ratio(ra.m1.as_slice(), rs.m1.as_slice(), nu * nq),
        "phi_m1, trig given",
    );
    take(
        ratio(ra.m2.as_slice(), rs.m2.as_slice(), nu * nq * nq),
        "phi_m2, trig given",
    );
    take(
        ratio(ra.vg.as_slice(), rs.vg.as_slice(), nu * nq * nq + s_gu),
        "phi_vg, trig given",
    );
    let two = super::Model::new(geo, &c.masses);
    let a = rk4_step_with(&model, Some(&two), Some(&trig), &state, tau, damping, dt);
    take(
        ratio(a.q.as_slice(), b.q.as_slice(), norm(q.as_slice()) + dt * nq),
        "rk4 q, trig given",
    );
    take(
        ratio(a.dq.as_slice(), b.dq.as_slice(), nq + dt * s_ddq),
        "rk4 dq, trig given",
    );
    worst
}

prop_compose! {
    fn case()(
        l in proptest::array::uniform2(0.3..1.5f64),
        alpha in proptest::array::uniform2(0.2..=1.0f64),
        beta in proptest::array::uniform2(0.0..=0.2f64),
        gravity in 0.0..=20.0f64,
        m in proptest::array::uniform2(0.2..5.0f64),
        q in proptest::array::uniform2(-10.0..=10.0f64),
        dq in proptest::array::uniform2(-5.0..=5.0f64),
        ddq in proptest::array::uniform2(-10.0..=10.0f64),
        tau in proptest::array::uniform2(-50.0..=50.0f64),
        damping in proptest::array::uniform2(0.0..=2.0f64),
    ) -> Case {
        Case {
            geometry: Geometry::new(l, alpha, beta, gravity).expect("valid geometry"),
            masses: Vector::from(m),
            q: Vector::from(q),
            dq: Vector::from(dq),
            ddq: Vector::from(ddq),
            tau: Vector::from(tau),
            damping: Vector::from(damping),
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]
    #[test]
    fn closed_form_matches_n_link(c in case()) {
        let (r, name) = worst_ratio(&c);
        prop_assert!(r <= TOLERANCE, "{name}: ratio {r:e}");
    }
}

/// SplitMix64 over [lo, hi): a reproducible sweep whose worst ratio is printed.
fn uniform(state: &mut u64, lo: Real, hi: Real) -> Real {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    lo + (hi - lo) * ((z >> 11) as Real / (1u64 << 53) as Real)
}

#[test]
fn closed_form_matches_n_link_sweep() {
    let mut s = 7;
    let mut worst = (0.0, "", 0);
    for i in 0..100_000 {
        let mut u2 = |lo, hi| [uniform(&mut s, lo, hi), uniform(&mut s, lo, hi)];
        let (l, alpha, beta) = (u2(0.3, 1.5), u2(0.2, 1.0), u2(0.0, 0.2));
        let gravity = u2(0.0, 20.0)[0];
        let c = Case {
            geometry: Geometry::new(l, alpha, beta, gravity).expect("valid geometry"),
            masses: Vector::from(u2(0.2, 5.0)),
            q: Vector::from(u2(-10.0, 10.0)),
            dq: Vector::from(u2(-5.0, 5.0)),
            ddq: Vector::from(u2(-10.0, 10.0)),
            tau: Vector::from(u2(-50.0, 50.0)),
            damping: Vector::from(u2(0.0, 2.0)),
        };
        let (r, name) = worst_ratio(&c);
        if r > worst.0 {
            worst = (r, name, i);
        }
    }
    println!(
        "closed form vs n-link, 1e5 random arms and states: worst ‖Δ‖∞/S = {:e} ({}, case {})",
        worst.0, worst.1, worst.2
    );
    assert!(worst.0 <= TOLERANCE, "{worst:?}");
}

#[test]
fn the_paper_arms_match_n_link() {
    // The embedded scenario's arms: point masses on unit links.
    let geo = Geometry::point_masses([1.0, 1.0]).expect("valid geometry");
    for masses in [[1.0, 1.35], [0.5, 1.0], [2.0, 2.5]] {
        for (q, dq) in [([0.0, 1.2], [1.0, 1.5]), ([-0.5, 1.0], [0.3, -2.0])] {
            let c = Case {
                geometry: geo,
                masses: Vector::from(masses),
                q: Vector::from(q),
                dq: Vector::from(dq),
                ddq: Vector::<2>::new(3.0, -1.0),
                tau: Vector::<2>::new(36.7, 3.0),
                damping: Vector::zeros(),
            };
            let (r, name) = worst_ratio(&c);
            assert!(r <= TOLERANCE, "{name}: {r:e}");
        }
    }
}

#[test]
fn singular_mass_matrix_falls_back_to_the_n_link_path() {
    // α = β = 0 on both links: M = [m_2 l_1², 0; 0, 0] is singular, so the
    // closed form declines and the n-link path decides (NaN here).
    let geo = Geometry::new([1.0, 1.0], [0.0, 0.0], [0.0, 0.0], 9.81).expect("valid geometry");
    let model = ArmModel::new(geo, Vector::<2>::new(1.0, 1.0)).expect("valid masses");
    let (q, dq, tau) = (
        Vector::<2>::new(0.3, -0.2),
        Vector::<2>::new(1.0, 2.0),
        Vector::<2>::new(1.0, 0.5),
    );
    let d = Vector::zeros();
    let fast = model.forward_dynamics(&q, &dq, &tau, &d);
    let slow = model.forward_dynamics_n_link(&q, &dq, &tau, &d);
    let bits = |v: &Vector<2>| v.map(Real::to_bits);
    assert_eq!(bits(&fast), bits(&slow));
    let state = ArmState { q, dq };
    let a = rk4_step(&model, &state, &tau, &d, 1e-3);
    let b = rk4_step_n_link(&model, &state, &tau, &d, 1e-3);
    assert_eq!(bits(&a.q), bits(&b.q));
    assert_eq!(bits(&a.dq), bits(&b.dq));
}

#[test]
fn nan_state_gives_nan_without_panicking() {
    let geo = Geometry::point_masses([1.0, 1.0]).expect("valid geometry");
    let model = ArmModel::new(geo, Vector::<2>::new(1.0, 1.35)).expect("valid masses");
    let nan = Vector::<2>::from_element(Real::NAN);
    let ddq = model.forward_dynamics(&nan, &nan, &nan, &Vector::zeros());
    assert!(ddq.iter().all(|x| x.is_nan()));
    let s = rk4_step(
        &model,
        &ArmState { q: nan, dq: nan },
        &nan,
        &Vector::zeros(),
        1e-3,
    );
    assert!(s.q.iter().chain(s.dq.iter()).all(|x| x.is_nan()));
}

#[test]
fn the_two_link_rk4_is_rk4_of_the_closed_form_forward_dynamics() {
    // The two-link RK4 takes the stage angles' sines and cosines by the
    // angle-sum identity (for stage offsets ≤ 1/16 rad) instead of sin_cos
    // of the rounded stage angles: against the generic RK4 over
    // `forward_dynamics` it differs by rounding only. Slow arms use the
    // identity on every stage, fast ones (up to 200 rad/s) the fallback.
    let mut s = 11;
    let (mut worst_q, mut worst_dq): (Real, Real) = (0.0, 0.0);
    for i in 0..40_000 {
        let mut u2 = |lo, hi| [uniform(&mut s, lo, hi), uniform(&mut s, lo, hi)];
        let geo =
            Geometry::new(u2(0.3, 1.5), u2(0.2, 1.0), u2(0.0, 0.2), 9.81).expect("valid geometry");
        let model = ArmModel::new(geo, Vector::from(u2(0.2, 5.0))).expect("valid masses");
        let speed = if i % 4 == 0 { 200.0 } else { 5.0 };
        let state = ArmState {
            q: Vector::from(u2(-4.0, 4.0)),
            dq: Vector::from(u2(-speed, speed)),
        };
        let (tau, damping) = (Vector::from(u2(-50.0, 50.0)), Vector::from(u2(0.0, 2.0)));
        let dt = 1e-3;
        let accel = |q: &Vector<2>, dq: &Vector<2>| model.forward_dynamics(q, dq, &tau, &damping);
        let (q, dq) = (&state.q, &state.dq);
        let h = 0.5 * dt;
        let k1_q = *dq;
        let k1_v = accel(q, dq);
        let k2_q = dq + k1_v * h;
        let k2_v = accel(&(q + k1_q * h), &k2_q);
        let k3_q = dq + k2_v * h;
        let k3_v = accel(&(q + k2_q * h), &k3_q);
        let k4_q = dq + k3_v * dt;
        let k4_v = accel(&(q + k3_q * dt), &k4_q);
        let sixth = dt / 6.0;
        let want_q = q + (k1_q + (k2_q + k3_q) * 2.0 + k4_q) * sixth;
        let want_dq = dq + (k1_v + (k2_v + k3_v) * 2.0 + k4_v) * sixth;
        let got = rk4_step(&model, &state, &tau, &damping, dt);
        // ‖Δ‖∞ relative to the state's size and what one step adds to it.
        let scale_q = norm(q.as_slice()) + dt * norm(dq.as_slice());
        let kv = [k1_v, k2_v, k3_v, k4_v].map(|k| norm(k.as_slice()));
        let scale_dq = norm(dq.as_slice()) + dt * kv.iter().fold(0.0, |m: Real, &v| m.max(v));
        worst_q = worst_q.max(ratio(got.q.as_slice(), want_q.as_slice(), scale_q));
        worst_dq = worst_dq.max(ratio(got.dq.as_slice(), want_dq.as_slice(), scale_dq));
    }
    println!("two-link RK4 vs RK4 of forward_dynamics: q {worst_q:e}, dq {worst_dq:e}");
    assert!(
        worst_q <= 1e-14 && worst_dq <= 1e-14,
        "{worst_q:e} {worst_dq:e}"
    );
}

/// [`Model::rk4`] written joint by joint, in scalars: the reference the
/// two-lane code must equal bit for bit.
fn rk4_by_joint(
    m: &super::Model,
    q: [Real; 2],
    dq: [Real; 2],
    tau: [Real; 2],
    damping: [Real; 2],
    dt: Real,
) -> Option<([Real; 2], [Real; 2])> {
    let h = 0.5 * dt;
    let step = |x: [Real; 2], k: [Real; 2], s: Real| [x[0] + k[0] * s, x[1] + k[1] * s];
    let scaled = |k: [Real; 2], s: Real| [k[0] * s, k[1] * s];
    let a1 = super::Angles::new(q);
    let k1_q = dq;
    let k1_v = m.forward_at(&a1.trig(), dq, tau, damping)?;
    let k2_q = step(dq, k1_v, h);
    let a2 = a1.advanced(q, scaled(k1_q, h));
    let k2_v = m.forward_at(&a2.trig(), k2_q, tau, damping)?;
    let k3_q = step(dq, k2_v, h);
    let a3 = a1.advanced(q, scaled(k2_q, h));
    let k3_v = m.forward_at(&a3.trig(), k3_q, tau, damping)?;
    let k4_q = step(dq, k3_v, dt);
    let a4 = a1.advanced(q, scaled(k3_q, dt));
    let k4_v = m.forward_at(&a4.trig(), k4_q, tau, damping)?;
    let sixth = dt / 6.0;
    let combine = |x: [Real; 2], k1: [Real; 2], k2: [Real; 2], k3: [Real; 2], k4: [Real; 2]| {
        let at = |i: usize| x[i] + (k1[i] + (k2[i] + k3[i]) * 2.0 + k4[i]) * sixth;
        [at(0), at(1)]
    };
    Some((
        combine(q, k1_q, k2_q, k3_q, k4_q),
        combine(dq, k1_v, k2_v, k3_v, k4_v),
    ))
}

#[test]
fn the_two_lane_rk4_is_the_joint_by_joint_rk4_to_the_bit() {
    // Slow arms take the series on every stage, fast ones (200 rad/s) the
    // per-joint fallback, mixed ones one of each; NaN and infinite states
    // and singular arms (None) are included.
    let mut s = 23;
    let bits = |x: [Real; 2]| x.map(Real::to_bits);
    let mut cases = 0;
    for i in 0..100_000 {
        let mut u2 = |lo, hi| [uniform(&mut s, lo, hi), uniform(&mut s, lo, hi)];
        let lengths = u2(0.3, 1.5);
        let alpha = if i % 97 == 0 {
            [0.0, 0.0]
        } else {
            u2(0.2, 1.0)
        };
        let beta = if i % 97 == 0 {
            [0.0, 0.0]
        } else {
            u2(0.0, 0.2)
        };
        let geo = Geometry::new(lengths, alpha, beta, 9.81).expect("valid geometry");
        let masses = Vector::from(u2(0.2, 5.0));
        let (mut q, tau, damping) = (u2(-4.0, 4.0), u2(-50.0, 50.0), u2(0.0, 2.0));
        let model = super::Model::new(&geo, &masses);
        let speed = match i % 4 {
            0 => [200.0, 200.0],
            1 => [5.0, 200.0],
            _ => [5.0, 5.0],
        };
        let mut dq = [
            uniform(&mut s, -speed[0], speed[0]),
            uniform(&mut s, -speed[1], speed[1]),
        ];
        match i % 1000 {
            3 => q[1] = Real::NAN,
            5 => dq[0] = Real::INFINITY,
            _ => {}
        }
        let got = model.rk4(q, dq, tau, damping, 1e-3);
        let want = rk4_by_joint(&model, q, dq, tau, damping, 1e-3);
        match (got, want) {
            (Some((gq, gv)), Some((wq, wv))) => {
                let nan = |a: [Real; 2], b: [Real; 2]| {
                    a.iter().zip(&b).all(|(x, y)| x.is_nan() && y.is_nan())
                };
                assert!(
                    (bits(gq) == bits(wq) || nan(gq, wq)) && (bits(gv) == bits(wv) || nan(gv, wv)),
                    "case {i}: {got:?} != {want:?}"
                );
                cases += 1;
            }
            (None, None) => {}
            _ => panic!("case {i}: {got:?} != {want:?}"),
        }
    }
    assert!(cases > 90_000, "{cases}");
}

#[test]
fn given_sines_and_cosines_give_the_bits_of_the_angles() {
    let bits = |x: &[Real]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
    let mut s = 0x5EED_u64;
    for i in 0..20_000 {
        let u2 = |s: &mut u64, lo, hi| [uniform(s, lo, hi), uniform(s, lo, hi)];
        let geo = Geometry::new(
            u2(&mut s, 0.3, 1.5),
            u2(&mut s, 0.2, 1.0),
            u2(&mut s, 0.0, 0.2),
            9.81,
        )
        .expect("valid geometry");
        let masses = Vector::from(u2(&mut s, 0.2, 5.0));
        let model = ArmModel::new(geo, masses).expect("valid masses");
        let scale = if i % 2 == 0 { 4.0 } else { 1e3 };
        let q = Vector::from(u2(&mut s, -scale, scale));
        let dq = Vector::from(u2(&mut s, -20.0, 20.0));
        let ddq = Vector::from(u2(&mut s, -50.0, 50.0));
        let tau = Vector::from(u2(&mut s, -50.0, 50.0));
        let damping = Vector::from(u2(&mut s, 0.0, 2.0));
        let trig = JointTrig::of(&q);
        for j in 0..2 {
            let (sin, cos) = crate::math::sin_cos(q[j]);
            assert_eq!(
                (trig.sin[j].to_bits(), trig.cos[j].to_bits()),
                (sin.to_bits(), cos.to_bits())
            );
        }
        let (a, b) = (
            geo.regressors_at(&q, &dq, Some(&trig)),
            geo.regressors(&q, &dq),
        );
        for (x, y) in [(a.m1, b.m1), (a.m2, b.m2), (a.vg, b.vg)] {
            assert_eq!(bits(x.as_slice()), bits(y.as_slice()), "case {i}");
        }
        assert_eq!(
            bits(
                model
                    .inverse_dynamics_at(&q, &dq, &ddq, Some(&trig))
                    .as_slice()
            ),
            bits(model.inverse_dynamics(&q, &dq, &ddq).as_slice()),
            "case {i}"
        );
        let state = ArmState { q, dq };
        let two = super::Model::new(&geo, &masses);
        let a = rk4_step_with(
            &model,
            Some(&two),
            Some(&trig),
            &state,
            &tau,
            &damping,
            1e-3,
        );
        let b = rk4_step(&model, &state, &tau, &damping, 1e-3);
        assert_eq!(bits(a.q.as_slice()), bits(b.q.as_slice()), "case {i}");
        assert_eq!(bits(a.dq.as_slice()), bits(b.dq.as_slice()), "case {i}");
    }
}
