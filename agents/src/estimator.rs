//! The finite-time parameter estimator (Section V, eq. 24–30), discretised
//! exactly for a first-order hold of the regressors and a zero-order hold of
//! the torque.
//!
//! Filter 1/(κs+1) (the paper's "e^{−1/k t}" is a typo for (1/κ)e^{−t/κ}):
//! with a = e^{−T/κ} and c = 1 − κ(1−a)/T,
//! `X_f ← a·X_f + (1−a)·X[k−1] + c·(X[k] − X[k−1])` for X ∈ {φ_m1, φ_h} and
//! `τ_f ← a·τ_f + (1−a)·τ[k−1]`. Then φ_f = (φ_m1 − φ_m1f)/κ + φ_hf and
//! φ_f Θ = τ_f (eq. 24). W and N (eq. 25–26) use the same first-order hold
//! with a_W = e^{−kFF·T}, c_W = 1 − (1−a_W)/(kFF·T).

use armada_plant::Regressors;

use crate::math::{Matrix, Real, Vector};

/// How Θ̂ is stepped (eq. 29).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Discretisation {
    /// Θ̂ ← Θ̂ − TΓ(ω1 ϱ/‖ϱ‖ + ω2 ϱ); stable for T·Γ·ω2·λ_max(W) < 2.
    Explicit,
    /// Θ̂ ← (I + TΓω2W)⁻¹(Θ̂ − TΓω1 ϱ/‖ϱ‖ + TΓω2 N); for large ω2.
    SemiImplicit,
}

/// Estimator parameters of one agent.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EstimatorParams<const N: usize> {
    /// Filter time constant κ, s.
    pub kappa: Real,
    /// Forgetting factor kFF, 1/s.
    pub kff: Real,
    /// W(0) = w·I.
    pub w0: Real,
    /// Diagonal of Γ.
    pub gamma: Vector<N>,
    /// ω1 (finite-time term).
    pub omega1: Real,
    /// ω2 (linear term).
    pub omega2: Real,
    /// Θ̂(0), kg.
    pub theta0: Vector<N>,
    /// Update form.
    pub discretisation: Discretisation,
}

/// Why estimator parameters were rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EstimatorError {
    #[error("estimator.{field} must be finite and > 0, got {value}")]
    NotPositive { field: &'static str, value: Real },
    #[error("estimator.{field}[{index}] must be finite and > 0, got {value}")]
    NotPositiveAt {
        field: &'static str,
        index: usize,
        value: Real,
    },
    #[error("period must be finite and > 0, got {0}")]
    Period(Real),
}

/// The estimator's full state: everything needed to resume it exactly.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EstimatorState<const N: usize> {
    pub theta: Vector<N>,
    pub phi_m1f: Matrix<N>,
    pub phi_hf: Matrix<N>,
    pub tau_f: Vector<N>,
    pub w: Matrix<N>,
    pub n: Vector<N>,
    pub prev_phi_m1: Matrix<N>,
    pub prev_phi_h: Matrix<N>,
    pub prev_ww: Matrix<N>,
    pub prev_wn: Vector<N>,
    /// Whether the tick-0 initialisation has happened.
    pub started: bool,
}

/// The finite-time estimator of one agent.
#[derive(Debug, Clone)]
pub struct Estimator<const N: usize> {
    params: EstimatorParams<N>,
    period: Real,
    a: Real,
    c: Real,
    a_w: Real,
    c_w: Real,
    state: EstimatorState<N>,
}

impl<const N: usize> Estimator<N> {
    /// Validates the parameters for a tick period `period` (s).
    pub fn new(params: EstimatorParams<N>, period: Real) -> Result<Self, EstimatorError> {
        let positive = |field, value: Real| {
            if value.is_finite() && value > 0.0 {
                Ok(())
            } else {
                Err(EstimatorError::NotPositive { field, value })
            }
        };
        if !(period.is_finite() && period > 0.0) {
            return Err(EstimatorError::Period(period));
        }
        positive("kappa", params.kappa)?;
        positive("kff", params.kff)?;
        positive("w", params.w0)?;
        positive("omega1", params.omega1)?;
        positive("omega2", params.omega2)?;
        for (index, &value) in params.gamma.iter().enumerate() {
            if !(value.is_finite() && value > 0.0) {
                return Err(EstimatorError::NotPositiveAt {
                    field: "gamma",
                    index,
                    value,
                });
            }
        }
        for (index, &value) in params.theta0.iter().enumerate() {
            if !(value.is_finite() && value > 0.0) {
                return Err(EstimatorError::NotPositiveAt {
                    field: "theta0",
                    index,
                    value,
                });
            }
        }
        let a = (-period / params.kappa).exp();
        let a_w = (-params.kff * period).exp();
        Ok(Self {
            params,
            period,
            a,
            c: 1.0 - params.kappa * (1.0 - a) / period,
            a_w,
            c_w: 1.0 - (1.0 - a_w) / (params.kff * period),
            state: EstimatorState {
                theta: params.theta0,
                phi_m1f: Matrix::<N>::zeros(),
                phi_hf: Matrix::<N>::zeros(),
                tau_f: Vector::<N>::zeros(),
                w: Matrix::<N>::identity() * params.w0,
                n: Vector::<N>::zeros(),
                prev_phi_m1: Matrix::<N>::zeros(),
                prev_phi_h: Matrix::<N>::zeros(),
                prev_ww: Matrix::<N>::zeros(),
                prev_wn: Vector::<N>::zeros(),
                started: false,
            },
        })
    }

    /// Current estimate Θ̂, kg.
    pub fn theta(&self) -> &Vector<N> {
        &self.state.theta
    }

    /// ϱ = WΘ̂ − N (eq. 30's argument).
    pub fn residual(&self) -> Vector<N> {
        self.state.w * self.state.theta - self.state.n
    }

    /// The full state, for publishing and for resuming after a restart.
    pub fn state(&self) -> &EstimatorState<N> {
        &self.state
    }

    /// Resumes from a published state.
    pub fn restore(&mut self, state: EstimatorState<N>) {
        self.state = state;
    }

    /// The parameters.
    pub fn params(&self) -> &EstimatorParams<N> {
        &self.params
    }

    /// One tick. `regs` are the regressors at the new sample (q[k], q̇[k]);
    /// `tau_prev` is the torque held over [t_{k−1}, t_k), `None` at k = 0,
    /// where the filters take their initial values and Θ̂ stays Θ̂(0).
    pub fn update(&mut self, regs: &Regressors<N>, tau_prev: Option<&Vector<N>>) {
        self.update_after(regs, tau_prev, 1);
    }

    /// [`Estimator::update`] when `gap` ticks passed since the last update
    /// (1 normally; more after samples were lost). The filters of eq. 24
    /// need every interval's torque and the regressors at both ends, so
    /// after a gap they restart from this sample — φ_fΘ = τ_f holds from
    /// any start with those initial values — while W and N keep their data,
    /// forgotten over the gap (a_W^gap), and Θ̂ is not stepped this tick.
    pub fn update_after(&mut self, regs: &Regressors<N>, tau_prev: Option<&Vector<N>>, gap: u64) {
        if gap > 1 && self.state.started && tau_prev.is_some() {
            let s = &mut self.state;
            let forget = self.a_w.powi(i32::try_from(gap).unwrap_or(i32::MAX));
            s.phi_m1f = regs.m1;
            s.phi_hf = Matrix::<N>::zeros();
            s.tau_f = Vector::<N>::zeros();
            s.w *= forget;
            s.n *= forget;
            s.prev_phi_m1 = regs.m1;
            s.prev_phi_h = regs.h();
            s.prev_ww = Matrix::<N>::zeros();
            s.prev_wn = Vector::<N>::zeros();
            return;
        }
        let s = &mut self.state;
        let phi_h = regs.h();
        let Some(tau_prev) = tau_prev.filter(|_| s.started) else {
            s.phi_m1f = regs.m1;
            s.phi_hf = Matrix::<N>::zeros();
            s.tau_f = Vector::<N>::zeros();
            s.w = Matrix::<N>::identity() * self.params.w0;
            s.n = Vector::<N>::zeros();
            s.prev_phi_m1 = regs.m1;
            s.prev_phi_h = phi_h;
            s.prev_ww = Matrix::<N>::zeros();
            s.prev_wn = Vector::<N>::zeros();
            s.theta = self.params.theta0;
            s.started = true;
            return;
        };
        let (a, c) = (self.a, self.c);
        s.phi_m1f = s.phi_m1f * a + s.prev_phi_m1 * (1.0 - a) + (regs.m1 - s.prev_phi_m1) * c;
        s.phi_hf = s.phi_hf * a + s.prev_phi_h * (1.0 - a) + (phi_h - s.prev_phi_h) * c;
        s.tau_f = s.tau_f * a + tau_prev * (1.0 - a);
        s.prev_phi_m1 = regs.m1;
        s.prev_phi_h = phi_h;

        // φ_f (eq. 24) and the integrands of eq. 25–26.
        let phi_f = (regs.m1 - s.phi_m1f) / self.params.kappa + s.phi_hf;
        let ww = phi_f.transpose() * phi_f;
        let wn = phi_f.transpose() * s.tau_f;
        let (aw, cw) = (self.a_w, self.c_w);
        s.w = s.w * aw + s.prev_ww * (1.0 - aw) + (ww - s.prev_ww) * cw;
        s.n = s.n * aw + s.prev_wn * (1.0 - aw) + (wn - s.prev_wn) * cw;
        s.prev_ww = ww;
        s.prev_wn = wn;

        // eq. 29–30.
        let rho = s.w * s.theta - s.n;
        let norm = rho.norm();
        let unit = if norm > 0.0 {
            rho / norm
        } else {
            Vector::<N>::zeros()
        };
        let tg = self.params.gamma * self.period;
        let (w1, w2) = (self.params.omega1, self.params.omega2);
        match self.params.discretisation {
            Discretisation::Explicit => {
                s.theta -= tg.component_mul(&(unit * w1 + rho * w2));
            }
            Discretisation::SemiImplicit => {
                let mut lhs = Matrix::<N>::identity();
                for i in 0..N {
                    for j in 0..N {
                        lhs[(i, j)] += tg[i] * w2 * s.w[(i, j)];
                    }
                }
                let rhs = s.theta - tg.component_mul(&(unit * w1 - s.n * w2));
                // (I + TΓω2W) is I plus a PSD-scaled matrix: invertible for
                // Γ, ω2 > 0; `try_inverse` is nalgebra's pivoted LU, allocation-free.
                match lhs.try_inverse() {
                    Some(inv) => s.theta = inv * rhs,
                    None => s.theta -= tg.component_mul(&(unit * w1 + rho * w2)),
                }
            }
        }
    }
}
