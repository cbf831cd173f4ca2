//! Forward kinematics of the planar chain: joint origins and link centres of
//! mass with their velocities and accelerations, trig evaluated once per call.

use crate::geometry::Geometry;
use crate::math::{Real, Vec2, Vector, sin_cos};

/// Kinematic quantities of every link at one state, in the base frame.
///
/// Index j is link j (0-based). With `e_j = (cos θ_j, sin θ_j)` and
/// `θ_j = q_1 + … + q_j` the absolute angle of link j:
/// * `origin[j]` — joint j's position (m); link j's proximal end.
/// * `com[j]` — link j's centre of mass `p_j = origin[j] + α_j l_j e_j` (m).
/// * `*_vel` — their velocities (m/s): `J_v q̇`.
/// * `*_acc` — their accelerations (m/s²) for the given q̈: `J_v q̈ + J̇_v q̇`
///   (with q̈ = 0 this is the velocity-product term `J̇_v q̇`).
///
/// Link j's linear Jacobian column i (i ≤ j) is `perp(p_j − origin[i])`,
/// `perp(x, y) = (−y, x)`, and its angular Jacobian column is 1; hence
/// `J_vᵀ f` has entries `(p_j − origin[i]) × f`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Kinematics<const N: usize> {
    pub origin: [Vec2; N],
    pub origin_vel: [Vec2; N],
    pub com: [Vec2; N],
    pub com_vel: [Vec2; N],
    pub com_acc: [Vec2; N],
    /// Absolute angular velocity of link j, `θ̇_j` (rad/s).
    pub omega: [Real; N],
    /// Absolute angular acceleration of link j, `θ̈_j` (rad/s²).
    pub alpha: [Real; N],
}

impl<const N: usize> Kinematics<N> {
    /// Evaluates the chain at `q` (rad), `dq` (rad/s), `ddq` (rad/s²).
    pub fn new(geometry: &Geometry<N>, q: &Vector<N>, dq: &Vector<N>, ddq: &Vector<N>) -> Self {
        let zero = Vec2::zeros();
        let mut k = Self {
            origin: [zero; N],
            origin_vel: [zero; N],
            com: [zero; N],
            com_vel: [zero; N],
            com_acc: [zero; N],
            omega: [0.0; N],
            alpha: [0.0; N],
        };
        let (mut theta, mut omega, mut alpha) = (0.0, 0.0, 0.0);
        // Joint j's position, velocity and acceleration.
        let (mut o, mut v, mut a) = (zero, zero, zero);
        for j in 0..N {
            theta += q[j];
            omega += dq[j];
            alpha += ddq[j];
            let (s, c) = sin_cos(theta);
            let e = Vec2::new(c, s);
            let e_perp = Vec2::new(-s, c);
            // d/dt (r e) = r θ̇ e⊥;  d²/dt² (r e) = r (θ̈ e⊥ − θ̇² e).
            let vel_dir = e_perp * omega;
            let acc_dir = e_perp * alpha - e * (omega * omega);
            let l = geometry.length()[j];
            let r = geometry.com()[j] * l;
            k.origin[j] = o;
            k.origin_vel[j] = v;
            k.com[j] = o + e * r;
            k.com_vel[j] = v + vel_dir * r;
            k.com_acc[j] = a + acc_dir * r;
            k.omega[j] = omega;
            k.alpha[j] = alpha;
            o += e * l;
            v += vel_dir * l;
            a += acc_dir * l;
        }
        k
    }
}

/// What the forward dynamics needs of the chain at one state: joint origins,
/// link centres of mass and the velocity-product accelerations `J̇_v q̇` of
/// the centres of mass (as in [`Kinematics`] with q̈ = 0), one [`sin_cos`]
/// of the cumulative angle per link and no velocities.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Bias<const N: usize> {
    pub origin: [Vec2; N],
    pub com: [Vec2; N],
    pub com_acc: [Vec2; N],
}

impl<const N: usize> Bias<N> {
    /// Evaluates the chain at `q` (rad), `dq` (rad/s).
    #[inline]
    pub fn new(geometry: &Geometry<N>, q: &Vector<N>, dq: &Vector<N>) -> Self {
        let zero = Vec2::zeros();
        let mut k = Self {
            origin: [zero; N],
            com: [zero; N],
            com_acc: [zero; N],
        };
        let (mut theta, mut omega) = (0.0, 0.0);
        let (mut o, mut a) = (zero, zero);
        for j in 0..N {
            theta += q[j];
            omega += dq[j];
            let (s, c) = sin_cos(theta);
            let e = Vec2::new(c, s);
            // d²/dt² (r e) with θ̈ = 0: −r θ̇² e.
            let acc_dir = e * -(omega * omega);
            let l = geometry.length()[j];
            let r = geometry.com()[j] * l;
            k.origin[j] = o;
            k.com[j] = o + e * r;
            k.com_acc[j] = a + acc_dir * r;
            o += e * l;
            a += acc_dir * l;
        }
        k
    }
}
