//! Analytic structure design (Section 4.3.2): maximise an objective of the tilt angles
//! `(β, γ)` — the dynamic manipulability measure `w_d` — under the hover constraint
//! `mG/(3 cos β cos γ) ≤ f_max`.
//!
//! With `M = μ(ΓΓᵀ)⁻¹` the matrix of the value (4.13) has `det P ∝ 1/det(ΓΓᵀ)`, so minimising
//! the value over all initial states is maximising `w_d = √det(ΓΓᵀ)`. The maximum sits on the
//! constraint boundary, so [`maximize`] searches that curve in one dimension (it is star-shaped
//! about the origin: one point per direction) besides refining the best interior grid point.

use core::f64::consts::{FRAC_PI_2, PI};

use super::AnalyticError;

/// The hover constraint `mG/(3 cos β cos γ) ≤ f_max`, i.e. `cos β cos γ ≥ c` with
/// `c = mG/(3 f_max)`: tilted rotors still lift the vehicle with acceleration G to spare.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HoverConstraint {
    cos_min: f64,
}

impl HoverConstraint {
    /// From the mass `m` (kg), gravity `G` (m/s²) and the largest thrust of one rotor
    /// `f_max` (N). Errors: [`AnalyticError::Infeasible`] when `c ≥ 1` (no tilt can hover).
    pub fn new(mass: f64, gravity: f64, f_max: f64) -> Result<Self, AnalyticError> {
        if !(mass.is_finite() && gravity.is_finite() && f_max.is_finite()) {
            return Err(AnalyticError::NonFinite);
        }
        if mass <= 0.0 || gravity <= 0.0 || f_max <= 0.0 {
            return Err(AnalyticError::NotPositive);
        }
        Self::from_cos_min(mass * gravity / (3.0 * f_max))
    }

    /// From the bound `c` of `cos β cos γ ≥ c`, `0 < c < 1`.
    pub fn from_cos_min(cos_min: f64) -> Result<Self, AnalyticError> {
        if !cos_min.is_finite() {
            return Err(AnalyticError::NonFinite);
        }
        if cos_min <= 0.0 {
            return Err(AnalyticError::NotPositive);
        }
        if cos_min >= 1.0 {
            return Err(AnalyticError::Infeasible);
        }
        Ok(Self { cos_min })
    }

    /// `c = mG/(3 f_max)`.
    #[inline]
    pub fn cos_min(&self) -> f64 {
        self.cos_min
    }

    /// `cos β cos γ − c`: non-negative exactly on the feasible tilts (rad).
    #[inline]
    pub fn slack(&self, beta: f64, gamma: f64) -> f64 {
        libm::cos(beta) * libm::cos(gamma) - self.cos_min
    }

    /// Whether the tilts `(β, γ)` (rad) satisfy the constraint.
    #[inline]
    pub fn is_feasible(&self, beta: f64, gamma: f64) -> bool {
        self.slack(beta, gamma) >= 0.0
    }

    /// `acos c` (rad): the largest feasible `|β|` (at γ = 0), and `|γ|` (at β = 0).
    #[inline]
    pub fn max_tilt(&self) -> f64 {
        libm::acos(self.cos_min)
    }

    /// The point of the boundary `cos β cos γ = c` in the direction `φ` (rad) of the (β, γ)
    /// plane, `ρ(φ)(cos φ, sin φ)`, found by bisection on `ρ` to rounding. The returned point
    /// is feasible (slack ≥ 0, within a few ulps of 0).
    pub fn boundary_point(&self, phi: f64) -> (f64, f64) {
        let (s, c) = libm::sincos(phi);
        let reach = FRAC_PI_2 / libm::fabs(c).max(libm::fabs(s)).max(1e-300);
        let (mut lo, mut hi) = (0.0, reach);
        for _ in 0..80 {
            let mid = 0.5 * (lo + hi);
            if mid <= lo || mid >= hi {
                break;
            }
            if self.slack(mid * c, mid * s) >= 0.0 {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        (lo * c, lo * s)
    }
}

/// Resolution of [`maximize`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DesignOptions {
    /// Points per axis of the coarse grid over `(−π/2, π/2)²`.
    pub grid: u32,
    /// Directions sampled on the boundary before the golden-section refinement.
    pub boundary_samples: u32,
    /// Stopping width of the refinements (rad).
    pub tolerance: f64,
}

impl Default for DesignOptions {
    fn default() -> Self {
        Self {
            grid: 61,
            boundary_samples: 720,
            tolerance: 1e-10,
        }
    }
}

/// The result of [`maximize`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DesignOptimum {
    /// Optimal `β` (rad).
    pub beta: f64,
    /// Optimal `γ` (rad).
    pub gamma: f64,
    /// The objective there.
    pub value: f64,
    /// Whether the optimum lies on the hover boundary (slack below 1e-9).
    pub on_boundary: bool,
    /// Objective evaluations spent.
    pub evaluations: u32,
}

struct Counted<F> {
    f: F,
    n: u32,
}

impl<F: FnMut(f64, f64) -> f64> Counted<F> {
    /// The objective, with NaN read as −∞ so that it never wins a comparison.
    fn eval(&mut self, b: f64, g: f64) -> f64 {
        self.n = self.n.saturating_add(1);
        let v = (self.f)(b, g);
        if v.is_nan() {
            f64::NEG_INFINITY
        } else {
            v
        }
    }
}

/// Maximises `objective(β, γ)` (angles in rad) over the tilts that satisfy `hover`.
///
/// Steps: a coarse grid over the feasible part of `(−π/2, π/2)²`; a compass search from the
/// best grid point (moves stay feasible); a scan of the boundary by direction followed by a
/// golden-section search around the best direction. The better of the two refinements wins.
/// The boundary refinement assumes the objective is unimodal along the boundary between two
/// neighbouring samples.
///
/// Errors: [`AnalyticError::NotPositive`] for a zero grid or sample count or a non-positive
/// tolerance; [`AnalyticError::NonFinite`] when the objective is never finite.
pub fn maximize<F: FnMut(f64, f64) -> f64>(
    objective: F,
    hover: &HoverConstraint,
    options: &DesignOptions,
) -> Result<DesignOptimum, AnalyticError> {
    if options.grid == 0
        || options.boundary_samples < 3
        || options.tolerance.is_nan()
        || options.tolerance <= 0.0
    {
        return Err(AnalyticError::NotPositive);
    }
    let mut f = Counted { f: objective, n: 0 };

    // Coarse grid (cell centres, so the open square's edges are never evaluated).
    let n = options.grid;
    let cell = PI / n as f64;
    let mut best = (f64::NEG_INFINITY, 0.0, 0.0);
    for i in 0..n {
        let b = -FRAC_PI_2 + (i as f64 + 0.5) * cell;
        for j in 0..n {
            let g = -FRAC_PI_2 + (j as f64 + 0.5) * cell;
            if hover.is_feasible(b, g) {
                let v = f.eval(b, g);
                if v > best.0 {
                    best = (v, b, g);
                }
            }
        }
    }
    // The origin is always feasible; make sure something was evaluated.
    if best.0 == f64::NEG_INFINITY {
        best = (f.eval(0.0, 0.0), 0.0, 0.0);
    }

    // Compass search from the best grid point, staying feasible.
    let (mut iv, mut ib, mut ig) = best;
    let mut step = cell;
    let mut iters = 0u32;
    while step > options.tolerance && iters < 100_000 {
        iters += 1;
        let mut moved = false;
        for (db, dg) in [(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)] {
            let (b, g) = (ib + db * step, ig + dg * step);
            if hover.is_feasible(b, g) {
                let v = f.eval(b, g);
                if v > iv {
                    (iv, ib, ig) = (v, b, g);
                    moved = true;
                    break;
                }
            }
        }
        if !moved {
            step *= 0.5;
        }
    }

    // Boundary: scan directions, then golden section around the best one.
    let m = options.boundary_samples;
    let dphi = 2.0 * PI / m as f64;
    let mut k_best = 0u32;
    let mut v_best = f64::NEG_INFINITY;
    for k in 0..m {
        let (b, g) = hover.boundary_point(k as f64 * dphi);
        let v = f.eval(b, g);
        if v > v_best {
            v_best = v;
            k_best = k;
        }
    }
    let mut lo = (k_best as f64 - 1.0) * dphi;
    let mut hi = (k_best as f64 + 1.0) * dphi;
    const INV_PHI: f64 = 0.618_033_988_749_894_9;
    let mut x1 = hi - INV_PHI * (hi - lo);
    let mut x2 = lo + INV_PHI * (hi - lo);
    let at = |f: &mut Counted<F>, phi: f64| {
        let (b, g) = hover.boundary_point(phi);
        f.eval(b, g)
    };
    let mut f1 = at(&mut f, x1);
    let mut f2 = at(&mut f, x2);
    let mut guard = 0;
    while hi - lo > options.tolerance && guard < 200 {
        guard += 1;
        if f1 >= f2 {
            hi = x2;
            x2 = x1;
            f2 = f1;
            x1 = hi - INV_PHI * (hi - lo);
            f1 = at(&mut f, x1);
        } else {
            lo = x1;
            x1 = x2;
            f1 = f2;
            x2 = lo + INV_PHI * (hi - lo);
            f2 = at(&mut f, x2);
        }
    }
    let (mut phi_b, mut bv) = if f1 >= f2 { (x1, f1) } else { (x2, f2) };
    if v_best > bv {
        phi_b = k_best as f64 * dphi;
        bv = v_best;
    }
    let (bb, bg) = hover.boundary_point(phi_b);

    let (value, beta, gamma) = if bv >= iv { (bv, bb, bg) } else { (iv, ib, ig) };
    if !value.is_finite() {
        return Err(AnalyticError::NonFinite);
    }
    Ok(DesignOptimum {
        beta,
        gamma,
        value,
        on_boundary: hover.slack(beta, gamma) < 1e-9,
        evaluations: f.n,
    })
}
