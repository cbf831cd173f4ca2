//! Property tests of the model identities for N = 2, 3 and 6.

use armada_plant::math::{Matrix, Real, Vector};
use armada_plant::{ArmModel, Geometry};
use proptest::prelude::*;
use std::f64::consts::PI;

/// A random arm and state: geometry, masses Θ (kg), q (rad), q̇ (rad/s), q̈ (rad/s²).
#[derive(Clone, Debug)]
struct Case<const N: usize> {
    geometry: Geometry<N>,
    masses: Vector<N>,
    q: Vector<N>,
    dq: Vector<N>,
    ddq: Vector<N>,
}

fn close(got: &[Real], want: &[Real], scale: Real, tol: Real) -> Result<(), TestCaseError> {
    let err = got
        .iter()
        .zip(want)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, Real::max);
    prop_assert!(
        err <= tol * scale,
        "max error {err:e} > {tol:e} * {scale:e}\n got {got:?}\nwant {want:?}"
    );
    Ok(())
}

fn unit<const N: usize>(j: usize) -> Vector<N> {
    let mut e = Vector::<N>::zeros();
    e[j] = 1.0;
    e
}

fn check<const N: usize>(c: &Case<N>) -> Result<(), TestCaseError> {
    let geo = &c.geometry;
    let (q, dq, ddq, theta) = (&c.q, &c.dq, &c.ddq, &c.masses);
    let model = ArmModel::new(*geo, *theta).expect("valid masses");
    let d = model.dynamics(q, dq);
    let m = d.mass_matrix;

    // M symmetric positive definite.
    prop_assert!(m == m.transpose(), "M not symmetric: {m}");
    // Cholesky succeeds iff the symmetric M is positive definite.
    prop_assert!(m.cholesky().is_some(), "M not positive definite: {m}");
    prop_assert!(dq.norm() == 0.0 || dq.dot(&(m * dq)) > 0.0);

    // q̇ᵀ(Ṁ − 2C)q̇ = 0.
    let a = dq.dot(&(d.mass_matrix_dot * dq));
    let b = 2.0 * dq.dot(&d.coriolis);
    let floor = 1e-14 * (1.0 + m.norm()) * (1.0 + dq.norm()).powi(3);
    prop_assert!(
        (a - b).abs() <= 1e-10 * (a.abs() + b.abs()) + floor,
        "q̇ᵀṀq̇ = {a}, 2q̇ᵀCq̇ = {b}"
    );

    // Ṁ against a central difference of M along q̇.
    let h = 1e-5;
    let m_plus = geo.dynamics(theta, &(q + dq * h), dq).mass_matrix;
    let m_minus = geo.dynamics(theta, &(q - dq * h), dq).mass_matrix;
    let fd: Matrix<N> = (m_plus - m_minus) / (2.0 * h);
    let scale = d.mass_matrix_dot.norm() + m.norm() * dq.norm() + 1e-3;
    close(d.mass_matrix_dot.as_slice(), fd.as_slice(), scale, 1e-6)?;

    // φ(q, q̇, q̈) Θ = M q̈ + C q̇ + G (eq. 2), and it is the inverse dynamics.
    let rhs = m * ddq + d.coriolis + d.gravity;
    let scale = 1.0 + (m * ddq).norm() + d.coriolis.norm() + d.gravity.norm();
    let phi = geo.regressor_full(q, dq, ddq);
    close((phi * theta).as_slice(), rhs.as_slice(), scale, 1e-12)?;
    close(
        model.inverse_dynamics(q, dq, ddq).as_slice(),
        rhs.as_slice(),
        scale,
        1e-12,
    )?;

    // The estimator's regressors (eq. 21–23).
    let reg = geo.regressors(q, dq);
    let scale = 1.0
        + (m * dq).norm()
        + (d.mass_matrix_dot * dq).norm()
        + d.coriolis.norm()
        + d.gravity.norm();
    close(
        (reg.m1 * theta).as_slice(),
        (m * dq).as_slice(),
        scale,
        1e-12,
    )?;
    close(
        (reg.m2 * theta).as_slice(),
        (-(d.mass_matrix_dot * dq)).as_slice(),
        scale,
        1e-12,
    )?;
    let vg = d.coriolis + d.gravity;
    close((reg.vg * theta).as_slice(), vg.as_slice(), scale, 1e-12)?;
    close(
        (geo.regressor_vg(q, dq) * theta).as_slice(),
        vg.as_slice(),
        scale,
        1e-12,
    )?;
    close(
        (reg.h() * theta).as_slice(),
        (vg - d.mass_matrix_dot * dq).as_slice(),
        scale,
        1e-12,
    )?;

    // Column j of every regressor is the model with unit mass j alone.
    for j in 0..N {
        let dj = geo.dynamics(&unit(j), q, dq);
        let cols = [
            (reg.m1.column(j).into_owned(), dj.mass_matrix * dq),
            (reg.m2.column(j).into_owned(), -(dj.mass_matrix_dot * dq)),
            (reg.vg.column(j).into_owned(), dj.coriolis + dj.gravity),
            (
                phi.column(j).into_owned(),
                dj.mass_matrix * ddq + dj.coriolis + dj.gravity,
            ),
        ];
        for (got, want) in cols {
            close(got.as_slice(), want.as_slice(), scale, 1e-12)?;
        }
    }
    Ok(())
}

macro_rules! case_strategy {
    ($n:literal, $uniform:ident) => {{
        use proptest::array::$uniform;
        (
            $uniform(0.3..1.5f64),
            $uniform(0.2..=1.0f64),
            $uniform(0.0..=0.2f64),
            $uniform(0.2..5.0f64),
            $uniform(-PI..=PI),
            $uniform(-3.0..=3.0f64),
            $uniform(-10.0..=10.0f64),
        )
            .prop_map(|(l, alpha, beta, m, q, dq, ddq)| Case::<$n> {
                geometry: Geometry::new(l, alpha, beta, 9.81).expect("valid geometry"),
                masses: Vector::from(m),
                q: Vector::from(q),
                dq: Vector::from(dq),
                ddq: Vector::from(ddq),
            })
    }};
}

proptest! {
    #[test]
    fn identities_hold_for_2_dof(c in case_strategy!(2, uniform2)) {
        check(&c)?;
    }

    #[test]
    fn identities_hold_for_3_dof(c in case_strategy!(3, uniform3)) {
        check(&c)?;
    }

    #[test]
    fn identities_hold_for_6_dof(c in case_strategy!(6, uniform6)) {
        check(&c)?;
    }
}
