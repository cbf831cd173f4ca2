//! Synchronisation errors (eq. 11–12), the sliding variable and Ě
//! (eq. 31–37), and the switching direction SIGN(r̃).

use crate::math::{Real, Vector};

/// How SIGN(r̃) is evaluated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SignMode {
    /// The paper's unit vector r̃/‖r̃‖ (0 at r̃ = 0).
    Sign,
    /// Boundary layer measured on r: SIGN(r̃)·min(1, ‖r‖/δ).
    SatR { delta: Real },
}

/// Sliding-surface gains of one agent.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SlidingGains<const N: usize> {
    /// Exponent ρ, 1 < ρ < 2.
    pub rho: Real,
    /// λ per joint (Λ = diag(λ)), > 0.
    pub lambda: Vector<N>,
}

/// Sliding quantities of one agent at one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sliding<const N: usize> {
    /// r = |e_B|^ρ·sign(e_B) + Λ e_A (eq. 31, 33).
    pub r: Vector<N>,
    /// r̃ = Ě r with Ě = diag(|e_B|^{ρ−1}) (eq. 37).
    pub r_tilde: Vector<N>,
    /// SIGN(r̃) under the agent's [`SignMode`].
    pub sign: Vector<N>,
}

impl<const N: usize> SlidingGains<N> {
    /// Evaluates eq. 31–37 and SIGN for errors e_A (rad) and e_B (rad/s).
    pub fn evaluate(&self, e_a: &Vector<N>, e_b: &Vector<N>, mode: SignMode) -> Sliding<N> {
        let mut r = Vector::<N>::zeros();
        let mut r_tilde = Vector::<N>::zeros();
        // |e_B|^ρ = |e_B|·|e_B|^{ρ−1}: one power per joint, a square root
        // for the paper's ρ = 1.5.
        let half = self.rho == 1.5;
        for m in 0..N {
            let mag = e_b[m].abs();
            let ee = if half {
                mag.sqrt()
            } else {
                mag.powf(self.rho - 1.0)
            };
            let eb_rho = if mag == 0.0 {
                0.0
            } else {
                (mag * ee).copysign(e_b[m])
            };
            r[m] = eb_rho + self.lambda[m] * e_a[m];
            r_tilde[m] = ee * r[m];
        }
        let norm = r_tilde.norm();
        let mut sign = if norm > 0.0 {
            r_tilde / norm
        } else {
            Vector::<N>::zeros()
        };
        if let SignMode::SatR { delta } = mode {
            sign *= (r.norm() / delta).min(1.0);
        }
        Sliding { r, r_tilde, sign }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gains() -> SlidingGains<2> {
        SlidingGains {
            rho: 1.5,
            lambda: Vector::<2>::new(10.0, 10.0),
        }
    }

    #[test]
    fn sign_is_zero_at_rest_on_the_surface() {
        let s = gains().evaluate(&Vector::<2>::zeros(), &Vector::<2>::zeros(), SignMode::Sign);
        assert_eq!(s.sign, Vector::<2>::zeros());
        // e_B = 0 but e_A != 0: Ě = 0 so r̃ = 0 too.
        let s = gains().evaluate(
            &Vector::<2>::new(0.1, 0.0),
            &Vector::<2>::zeros(),
            SignMode::Sign,
        );
        assert_eq!(s.r_tilde, Vector::<2>::zeros());
        assert_eq!(s.r, Vector::<2>::new(1.0, 0.0));
    }

    #[test]
    fn sliding_matches_eq_31_and_37() {
        let e_a = Vector::<2>::new(0.01, -0.02);
        let e_b = Vector::<2>::new(-0.25, 0.04);
        let s = gains().evaluate(&e_a, &e_b, SignMode::Sign);
        let r0 = -(0.25f64.powf(1.5)) + 10.0 * 0.01;
        let r1 = 0.04f64.powf(1.5) + 10.0 * -0.02;
        assert_eq!(s.r, Vector::<2>::new(r0, r1));
        assert_eq!(
            s.r_tilde,
            Vector::<2>::new(0.25f64.sqrt() * r0, 0.04f64.sqrt() * r1)
        );
        assert!((s.sign.norm() - 1.0).abs() < 1e-15);
    }

    #[test]
    fn the_square_root_path_agrees_with_powf_and_other_exponents_use_powf() {
        let mut x: u64 = 0x2545_F491_4F6C_DD1D;
        let mut unit = || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        };
        for _ in 0..10_000 {
            let e_a = Vector::<2>::new(unit(), unit());
            let e_b = Vector::<2>::new(unit() * 3.0, unit() * 1e-3);
            let s = gains().evaluate(&e_a, &e_b, SignMode::Sign);
            for m in 0..2 {
                let mag = e_b[m].abs();
                let r = mag.powf(1.5).copysign(e_b[m]) + 10.0 * e_a[m];
                let rt = mag.powf(0.5) * r;
                let tol = |v: f64| 4.0 * f64::EPSILON * (v.abs() + 10.0 * e_a[m].abs() + 1e-300);
                assert!((s.r[m] - r).abs() <= tol(r), "r {} vs {r}", s.r[m]);
                assert!(
                    (s.r_tilde[m] - rt).abs() <= tol(rt),
                    "r̃ {} vs {rt}",
                    s.r_tilde[m]
                );
            }
        }
        let g = SlidingGains {
            rho: 1.25,
            lambda: Vector::<2>::new(10.0, 10.0),
        };
        let s = g.evaluate(
            &Vector::<2>::zeros(),
            &Vector::<2>::new(0.5, 0.0),
            SignMode::Sign,
        );
        assert_eq!(s.r[0], 0.5 * 0.5f64.powf(0.25));
        assert_eq!(s.r_tilde[0], 0.5f64.powf(0.25) * s.r[0]);
    }

    #[test]
    fn sat_r_scales_inside_the_boundary_layer() {
        let e_a = Vector::<2>::new(1e-4, 0.0);
        let e_b = Vector::<2>::new(1e-3, 0.0);
        let sign = gains().evaluate(&e_a, &e_b, SignMode::Sign).sign;
        let s = gains().evaluate(&e_a, &e_b, SignMode::SatR { delta: 0.01 });
        let scale = s.r.norm() / 0.01;
        assert!(scale < 1.0);
        assert_eq!(s.sign, sign * scale);
    }
}
