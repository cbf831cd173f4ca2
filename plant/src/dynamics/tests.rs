//! The n = 2 model, both the closed-form path and the n-link path, against
//! the closed form of docs/model.md, typed in by hand.

use crate::dynamics::Dynamics;
use crate::geometry::Geometry;
use crate::math::{Matrix, Real, Vector};
use crate::regressor::Regressors;

struct ClosedForm {
    m: Matrix<2>,
    m_dot: Matrix<2>,
    coriolis: Vector<2>,
    gravity: Vector<2>,
}

/// docs/model.md, "The arm (plant)", n = 2.
fn closed_form(geo: &Geometry<2>, masses: &Vector<2>, q: &Vector<2>, dq: &Vector<2>) -> ClosedForm {
    let [l1, l2] = *geo.length();
    let [a1, a2] = *geo.com();
    let [b1, b2] = *geo.inertia();
    let g = geo.gravity();
    let (m1, m2) = (masses[0], masses[1]);
    let (c1, c2, s2, c12) = (q[0].cos(), q[1].cos(), q[1].sin(), (q[0] + q[1]).cos());
    let (dq1, dq2) = (dq[0], dq[1]);
    let k1 = (a1 * a1 + b1) * l1 * l1;
    let k2 = (a2 * a2 + b2) * l2 * l2;
    let k3 = a2 * l1 * l2;
    let m = Matrix::<2>::new(k1, 0.0, 0.0, 0.0) * m1
        + Matrix::<2>::new(l1 * l1 + k2 + 2.0 * k3 * c2, k2 + k3 * c2, k2 + k3 * c2, k2) * m2;
    let coriolis = Vector::<2>::new(-(2.0 * dq1 * dq2 + dq2 * dq2), dq1 * dq1) * (m2 * k3 * s2);
    let gravity = Vector::<2>::new(a1 * l1 * g * c1, 0.0) * m1
        + Vector::<2>::new(g * (l1 * c1 + a2 * l2 * c12), g * a2 * l2 * c12) * m2;
    let m_dot = Matrix::<2>::new(-2.0 * k3 * s2 * dq2, -k3 * s2 * dq2, -k3 * s2 * dq2, 0.0) * m2;
    ClosedForm {
        m,
        m_dot,
        coriolis,
        gravity,
    }
}

fn states() -> Vec<(Vector<2>, Vector<2>, Vector<2>)> {
    vec![
        (
            Vector::<2>::new(0.0, 0.0),
            Vector::<2>::new(0.0, 0.0),
            Vector::<2>::new(1.0, 1.0),
        ),
        (
            Vector::<2>::new(0.5, 1.2),
            Vector::<2>::new(-0.7, 2.1),
            Vector::<2>::new(2.35, 3.0),
        ),
        (
            Vector::<2>::new(-2.9, 3.1),
            Vector::<2>::new(3.0, -3.0),
            Vector::<2>::new(0.5, 1.0),
        ),
        (
            Vector::<2>::new(1.0, -0.4),
            Vector::<2>::new(0.0, 1.5),
            Vector::<2>::new(1.0, 1.35),
        ),
        (
            Vector::<2>::new(3.1, 1.6),
            Vector::<2>::new(-2.0, 0.0),
            Vector::<2>::new(4.0, 0.2),
        ),
    ]
}

fn close(a: Real, b: Real) -> bool {
    (a - b).abs() <= 1e-12 * (1.0 + a.abs().max(b.abs()))
}

fn assert_matches_closed_form(geo: &Geometry<2>) {
    for (q, dq, masses) in states() {
        let want = closed_form(geo, &masses, &q, &dq);
        for got in [
            geo.dynamics(&masses, &q, &dq),
            geo.dynamics_n_link(&masses, &q, &dq),
        ] {
            assert_dynamics(&got, &want, &q, &dq);
        }
        for reg in [geo.regressors(&q, &dq), geo.regressors_n_link(&q, &dq)] {
            assert_regressors(&reg, &want, &masses, &q, &dq);
        }
    }
}

fn assert_dynamics(got: &Dynamics<2>, want: &ClosedForm, q: &Vector<2>, dq: &Vector<2>) {
    let pairs = [
        (got.mass_matrix.as_slice(), want.m.as_slice(), "M"),
        (
            got.mass_matrix_dot.as_slice(),
            want.m_dot.as_slice(),
            "Mdot",
        ),
        (got.coriolis.as_slice(), want.coriolis.as_slice(), "Cqdot"),
        (got.gravity.as_slice(), want.gravity.as_slice(), "G"),
    ];
    for (g, w, name) in pairs {
        for (x, y) in g.iter().zip(w) {
            assert!(close(*x, *y), "{name} at q={q:?} dq={dq:?}: {g:?} != {w:?}");
        }
    }
}

/// The regressors against the same closed form.
fn assert_regressors(
    reg: &Regressors<2>,
    want: &ClosedForm,
    masses: &Vector<2>,
    q: &Vector<2>,
    dq: &Vector<2>,
) {
    let checks = [
        (reg.m1 * masses, want.m * dq, "m1"),
        (reg.m2 * masses, -(want.m_dot * dq), "m2"),
        (reg.vg * masses, want.coriolis + want.gravity, "vg"),
    ];
    for (g, w, name) in checks {
        for (x, y) in g.iter().zip(w.iter()) {
            assert!(close(*x, *y), "{name} at q={q:?} dq={dq:?}: {g:?} != {w:?}");
        }
    }
}

#[test]
fn two_link_point_masses_match_closed_form() {
    let geo = Geometry::point_masses([1.0, 1.0]).expect("valid geometry");
    assert_matches_closed_form(&geo);
    let geo = Geometry::point_masses([0.7, 1.3]).expect("valid geometry");
    assert_matches_closed_form(&geo);
}

#[test]
fn two_link_general_com_and_inertia_match_closed_form() {
    let geo = Geometry::new([0.8, 1.25], [0.35, 0.6], [0.05, 0.15], 9.81).expect("valid geometry");
    assert_matches_closed_form(&geo);
    let geo = Geometry::uniform_rods([1.1, 0.4]).expect("valid geometry");
    assert_matches_closed_form(&geo);
    let geo = Geometry::new([1.0, 1.0], [0.0, 0.2], [0.3, 0.0], 3.7).expect("valid geometry");
    assert_matches_closed_form(&geo);
}

#[test]
fn one_link_pendulum() {
    let geo = Geometry::new([2.0], [0.5], [1.0 / 12.0], 9.81).expect("valid geometry");
    let (q, dq, m) = (
        Vector::<1>::new(0.3),
        Vector::<1>::new(1.7),
        Vector::<1>::new(3.0),
    );
    let d = geo.dynamics(&m, &q, &dq);
    // Uniform rod about its end: m l² / 3.
    assert!(close(d.mass_matrix[(0, 0)], 3.0 * 4.0 / 3.0));
    assert!(d.mass_matrix_dot[(0, 0)].abs() < 1e-15);
    assert!(d.coriolis[0].abs() < 1e-15);
    assert!(close(d.gravity[0], 3.0 * 9.81 * 1.0 * 0.3f64.cos()));
}
