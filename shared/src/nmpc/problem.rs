//! Problem data of the Cayley-map NMPC (5.9), (5.15) and its section-5.3 variant.

use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};

use super::NmpcError;
use crate::lie::twist::TwistMap;

/// A 6×6 weight, stored diagonally when its off-diagonal entries are exactly zero.
#[derive(Debug, Clone, Copy, PartialEq)]
#[allow(clippy::large_enum_variant)] // both variants live inline in the Copy problem data
pub(crate) enum Weight {
    Diag(Vector6<f64>),
    Full(Matrix6<f64>),
}

impl Weight {
    fn new(m: &Matrix6<f64>) -> Result<Self, NmpcError> {
        if !m.iter().all(|c| c.is_finite()) {
            return Err(NmpcError::InvalidWeight);
        }
        let scale = 1.0 + m.amax();
        if (m - m.transpose()).amax() > 1e-12 * scale {
            return Err(NmpcError::InvalidWeight);
        }
        // Positive semidefinite: a Cholesky factor of m + εI must exist.
        let shifted = m + Matrix6::identity() * (1e-12 * scale);
        if shifted.cholesky().is_none() {
            return Err(NmpcError::InvalidWeight);
        }
        let mut off = 0.0f64;
        for r in 0..6 {
            for c in 0..6 {
                if r != c {
                    off = off.max(libm::fabs(m[(r, c)]));
                }
            }
        }
        Ok(if off == 0.0 {
            Weight::Diag(m.diagonal())
        } else {
            Weight::Full(*m)
        })
    }

    /// `W x`.
    #[inline]
    pub(crate) fn apply(&self, x: &Vector6<f64>) -> Vector6<f64> {
        match self {
            Weight::Diag(d) => d.component_mul(x),
            Weight::Full(m) => m * x,
        }
    }

    /// `xᵀ W x`.
    #[inline]
    pub(crate) fn quad(&self, x: &Vector6<f64>) -> f64 {
        match self {
            Weight::Diag(d) => d.component_mul(x).dot(x),
            Weight::Full(m) => (m * x).dot(x),
        }
    }

    /// As a matrix.
    pub(crate) fn matrix(&self) -> Matrix6<f64> {
        match self {
            Weight::Diag(d) => Matrix6::from_diagonal(d),
            Weight::Full(m) => *m,
        }
    }

    /// The diagonal entries.
    pub(crate) fn diagonal(&self) -> Vector6<f64> {
        match self {
            Weight::Diag(d) => *d,
            Weight::Full(m) => m.diagonal(),
        }
    }
}

/// What the input cost is measured against.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum InputCost {
    /// `½‖u⊙ − u_term⊙‖²_{Q_u}` with the hover input `u_term⊙` (5.9).
    HoverOffset,
    /// `½‖u⊙‖²_M` on the raw input (section 5.3, `M = μ(ΓΓᵀ)⁻¹`): hovering costs energy.
    Raw,
}

/// The problem a cache was computed for, or none: an `Option<Problem>` whose empty state is
/// all zero bytes, so that a workspace built at compile time can live in zero-initialised
/// memory (`.bss`) rather than be copied from flash.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct ProblemKey {
    set: bool,
    problem: Problem,
}

impl ProblemKey {
    /// No problem.
    pub(crate) const NONE: Self = {
        const Z6: Vector6<f64> = Vector6::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        const Z3: Vector3<f64> = Vector3::new(0.0, 0.0, 0.0);
        ProblemKey {
            set: false,
            problem: Problem {
                period: 0.0,
                gravity: 0.0,
                q_pose: Weight::Diag(Z6),
                q_twist: Weight::Diag(Z6),
                q_input: Weight::Diag(Z6),
                input_cost: InputCost::HoverOffset,
                lower: Z6,
                upper: Z6,
                r_ref: Matrix3::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
                gravity_ref: Z3,
                input_ref: Z6,
                ext_accel: Z3,
            },
        }
    };

    /// The key of `p`.
    pub(crate) fn new(p: Problem) -> Self {
        ProblemKey {
            set: true,
            problem: p,
        }
    }

    /// The problem, when one is set.
    pub(crate) fn get(&self) -> Option<Problem> {
        self.set.then_some(self.problem)
    }

    /// Whether the key is `p`.
    pub(crate) fn is(&self, p: &Problem) -> bool {
        self.set && self.problem == *p
    }
}

/// NMPC problem data: period, gravity, weights, input bounds and the reference attitude.
///
/// The controlled state is the error pose `g_ref⁻¹g` in Cayley parameters and the Cayley body
/// twist; gravity enters through the world attitude `R_ref·R(η⊙)` (docs/design.md).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Problem {
    pub(crate) period: f64,
    pub(crate) gravity: f64,
    pub(crate) q_pose: Weight,
    pub(crate) q_twist: Weight,
    pub(crate) q_input: Weight,
    pub(crate) input_cost: InputCost,
    pub(crate) lower: Vector6<f64>,
    pub(crate) upper: Vector6<f64>,
    pub(crate) r_ref: Matrix3<f64>,
    /// `R_refᵀ(0, 0, −G)`: gravity in the reference frame (m/s²).
    pub(crate) gravity_ref: Vector3<f64>,
    /// The input the cost is measured from (`u_term⊙` or zero).
    pub(crate) input_ref: Vector6<f64>,
    /// Unmodelled acceleration `d` acting on the vehicle, world frame (m/s²): it enters the
    /// dynamics with gravity, `V̇ = u + [Rᵀ((0, 0, −G) + d); 0]`.
    pub(crate) ext_accel: Vector3<f64>,
}

impl Problem {
    /// The problem (5.9): period `period_s` (s), gravitational acceleration `gravity_m_s2`
    /// (m/s², 0 for a spacecraft), weights `Q_p`, `Q_v`, `Q_u` (symmetric positive
    /// semidefinite), input cost measured from the hover input `u_term⊙ = (0, 0, G/2, 0, 0, 0)`,
    /// unbounded inputs, reference attitude `I`.
    pub fn new(
        period_s: f64,
        gravity_m_s2: f64,
        q_pose: &Matrix6<f64>,
        q_twist: &Matrix6<f64>,
        q_input: &Matrix6<f64>,
    ) -> Result<Self, NmpcError> {
        if !(period_s > 0.0 && period_s.is_finite()) {
            return Err(NmpcError::InvalidPeriod);
        }
        if !gravity_m_s2.is_finite() {
            return Err(NmpcError::InvalidGravity);
        }
        let mut p = Problem {
            period: period_s,
            gravity: gravity_m_s2,
            q_pose: Weight::new(q_pose)?,
            q_twist: Weight::new(q_twist)?,
            q_input: Weight::new(q_input)?,
            input_cost: InputCost::HoverOffset,
            lower: Vector6::repeat(f64::NEG_INFINITY),
            upper: Vector6::repeat(f64::INFINITY),
            r_ref: Matrix3::identity(),
            gravity_ref: Vector3::zeros(),
            input_ref: Vector6::zeros(),
            ext_accel: Vector3::zeros(),
        };
        p.update_gravity();
        Ok(p)
    }

    /// The section-5.3 problem: unit pose and twist weights replaced by the given ones, input
    /// weight `m` (e.g. `μ(ΓΓᵀ)⁻¹`) on the raw Cayley input (no hover offset).
    pub fn energy(
        period_s: f64,
        gravity_m_s2: f64,
        q_pose: &Matrix6<f64>,
        q_twist: &Matrix6<f64>,
        m: &Matrix6<f64>,
    ) -> Result<Self, NmpcError> {
        let mut p = Self::new(period_s, gravity_m_s2, q_pose, q_twist, m)?;
        p.input_cost = InputCost::Raw;
        p.update_gravity();
        Ok(p)
    }

    /// Box bounds on the Cayley input, per axis (section 5.1.4): `±inf` leaves an axis
    /// unbounded, `lower = upper` fixes it. Errors on NaN or `lower > upper`.
    pub fn with_bounds(
        mut self,
        lower: &Vector6<f64>,
        upper: &Vector6<f64>,
    ) -> Result<Self, NmpcError> {
        for i in 0..6 {
            if lower[i].is_nan() || upper[i].is_nan() || lower[i] > upper[i] {
                return Err(NmpcError::InvalidBounds);
            }
            if lower[i] == f64::INFINITY || upper[i] == f64::NEG_INFINITY {
                return Err(NmpcError::InvalidBounds);
            }
        }
        self.lower = *lower;
        self.upper = *upper;
        Ok(self)
    }

    /// Regulate to a reference pose with attitude `r_ref` (world from reference frame): the
    /// state is then the error pose `g_ref⁻¹g`, gravity is rotated by `r_refᵀ` and the hover
    /// input becomes `½[r_refᵀ(0, 0, G); 0]`. Errors unless `r_ref` is a rotation (to 1e-9).
    pub fn with_reference_attitude(mut self, r_ref: &Matrix3<f64>) -> Result<Self, NmpcError> {
        if !r_ref.iter().all(|c| c.is_finite())
            || (r_ref.transpose() * r_ref - Matrix3::identity()).amax() > 1e-9
            || r_ref.determinant() < 0.0
        {
            return Err(NmpcError::InvalidReference);
        }
        self.r_ref = *r_ref;
        self.update_gravity();
        Ok(self)
    }

    /// An unmodelled acceleration `d` (world frame, m/s², e.g. a force observer's estimate:
    /// external force over mass, mass error included) in the prediction: gravity becomes
    /// `(0, 0, −G) + d` and the hover input the one that holds the vehicle against both, so the
    /// steady state sits on the reference whatever constant `d` acts. Errors on a non-finite `d`.
    pub fn with_external_acceleration(mut self, d: &Vector3<f64>) -> Result<Self, NmpcError> {
        self.set_external_acceleration(d)?;
        Ok(self)
    }

    /// [`Self::with_external_acceleration`] in place (once per control period). A non-finite
    /// `d` is refused and leaves the problem as it was.
    pub fn set_external_acceleration(&mut self, d: &Vector3<f64>) -> Result<(), NmpcError> {
        if !d.iter().all(|c| c.is_finite()) {
            return Err(NmpcError::InvalidDisturbance);
        }
        self.ext_accel = *d;
        self.update_gravity();
        Ok(())
    }

    /// The unmodelled acceleration in the prediction (world frame, m/s²).
    pub fn external_acceleration(&self) -> Vector3<f64> {
        self.ext_accel
    }

    /// The problem without its external acceleration: what the cached linear-quadratic
    /// models are built and compared for, so that an estimate that moves every period does not
    /// make them all new (they stay exact for `d = 0` and good preconditioners near it).
    pub(crate) fn model_key(&self) -> Problem {
        if self.ext_accel == Vector3::zeros() {
            return *self;
        }
        let mut k = *self;
        k.ext_accel = Vector3::zeros();
        k.update_gravity();
        k
    }

    /// Whether the gravity term (gravity plus external acceleration) is not identically zero.
    #[inline]
    pub(crate) fn has_gravity_term(&self) -> bool {
        self.gravity_ref != Vector3::zeros()
    }

    fn update_gravity(&mut self) {
        self.gravity_ref =
            self.r_ref.transpose() * (Vector3::new(0.0, 0.0, -self.gravity) + self.ext_accel);
        self.input_ref = match self.input_cost {
            InputCost::HoverOffset => {
                let h = -self.gravity_ref * 0.5;
                Vector6::new(h.x, h.y, h.z, 0.0, 0.0, 0.0)
            }
            InputCost::Raw => Vector6::zeros(),
        };
    }

    /// The sampling and control period `T` (s).
    pub fn period(&self) -> f64 {
        self.period
    }

    /// The gravitational acceleration `G` (m/s²).
    pub fn gravity(&self) -> f64 {
        self.gravity
    }

    /// The hover input `u_term⊙ = ½[R_refᵀ((0, 0, G) − d); 0]` (the equilibrium Cayley input at
    /// the reference pose, `d` the external acceleration), whatever the input cost.
    pub fn hover_input(&self) -> Vector6<f64> {
        let h = -self.gravity_ref * 0.5;
        Vector6::new(h.x, h.y, h.z, 0.0, 0.0, 0.0)
    }

    /// The input the cost is measured from: `u_term⊙` for (5.9), zero for section 5.3.
    pub fn input_reference(&self) -> Vector6<f64> {
        self.input_ref
    }

    /// Lower input bounds.
    pub fn lower(&self) -> Vector6<f64> {
        self.lower
    }

    /// Upper input bounds.
    pub fn upper(&self) -> Vector6<f64> {
        self.upper
    }

    /// The reference attitude `R_ref`.
    pub fn reference_attitude(&self) -> Matrix3<f64> {
        self.r_ref
    }

    /// The input cost variant.
    pub fn input_cost(&self) -> InputCost {
        self.input_cost
    }

    /// Whether some input can move onto or off a bound: an axis with a finite bound that is not
    /// fixed (`lower < upper`). Without one the free set of every solve is the same.
    pub fn has_movable_bounds(&self) -> bool {
        (0..6).any(|i| {
            self.lower[i] < self.upper[i]
                && (self.lower[i].is_finite() || self.upper[i].is_finite())
        })
    }

    /// Clamp `u` into the bounds.
    #[inline]
    pub fn project(&self, u: &Vector6<f64>) -> Vector6<f64> {
        let mut out = *u;
        for i in 0..6 {
            out[i] = out[i].max(self.lower[i]).min(self.upper[i]);
        }
        out
    }

    /// The gravity term `u_grav⊙ = J(V)[R(η⊙)ᵀR_refᵀ(0, 0, −G); 0]` (5.8) at the error pose
    /// `psi` and Cayley twist `twist`, with the twist map at that twist.
    #[inline]
    pub(crate) fn gravity_term(
        &self,
        psi: &Vector6<f64>,
        map: &TwistMap,
    ) -> (Vector3<f64>, Vector6<f64>) {
        let eta = Vector3::new(psi[3], psi[4], psi[5]);
        let r = rot_t_act(&eta, &self.gravity_ref);
        let a = map.linear_apply(&r);
        (r, Vector6::new(a.x, a.y, a.z, 0.0, 0.0, 0.0))
    }
}

/// `R(η)ᵀ c` with `R(η) = I + 2(η̂ + η̂²)/(1 + ‖η‖²)` (value only; see
/// [`crate::lie::cay_so3_transpose_act`] for the Jacobian).
#[inline]
pub(crate) fn rot_t_act(eta: &Vector3<f64>, c: &Vector3<f64>) -> Vector3<f64> {
    let n2 = eta.norm_squared();
    let h = c.cross(eta) + eta * eta.dot(c) - c * n2;
    c + h * (2.0 / (1.0 + n2))
}

/// `(∂(R(η)ᵀ c)/∂η)ᵀ x` without forming the Jacobian.
#[inline]
pub(crate) fn rot_t_act_vjp(
    eta: &Vector3<f64>,
    c: &Vector3<f64>,
    x: &Vector3<f64>,
) -> Vector3<f64> {
    // ∂/∂η = (2/s)(ĉ + (ηᵀc) I + η cᵀ − 2 c ηᵀ) − (4/s²) h ηᵀ, transposed and applied to x.
    let n2 = eta.norm_squared();
    let s = 1.0 + n2;
    let ec = eta.dot(c);
    let h = c.cross(eta) + eta * ec - c * n2;
    let lin = -c.cross(x) + x * ec + c * eta.dot(x) - eta * (2.0 * c.dot(x));
    lin * (2.0 / s) - eta * (4.0 / (s * s) * h.dot(x))
}

/// The NMPC state: Cayley parameter of the (error) pose and Cayley body twist.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct State {
    /// `ψ⊙ = Cay⁻¹(g_ref⁻¹g)∨ = [ξ⊙; η⊙]`.
    pub psi: Vector6<f64>,
    /// `V⊙ = Cay⁻¹(exp(V̂T))∨/T = [v⊙; ω⊙]`.
    pub twist: Vector6<f64>,
}

impl State {
    /// True if every component is finite.
    pub fn is_finite(&self) -> bool {
        self.psi
            .iter()
            .chain(self.twist.iter())
            .all(|c| c.is_finite())
    }
}
