//! A projected limited-memory BFGS method for box constraints (L-BFGS-B class), on sequences
//! `[Vector6; N]`, heap-free, with memory `M` as a const generic.
//!
//! Each iteration: the active set is the bounds that hold with the gradient pushing outward
//! (and fixed axes); the quasi-Newton direction comes from the two-loop recursion restricted
//! to the free variables (pairs whose restricted curvature is not positive are skipped), on top
//! of an initial inverse Hessian that is either the caller's [`Preconditioner`] (masked to the
//! free variables, kept up to date by the caller) or a scaled diagonal estimate; the step is a
//! projected backtracking (Armijo) search along the projection arc `P(x + αd)`, its first
//! trial limited so that no bounded variable moves by more than its box width; curvature pairs
//! with `sᵀy ≤ ε‖s‖‖y‖` are not stored. It knows nothing of the NMPC problem.

use nalgebra::Vector6;

/// Relative cost change below which a failed line search is taken as having reached the
/// rounding floor of the cost (the iterate is then reported converged).
pub const ROUNDING_FLOOR: f64 = 1e-15;

/// The objective seen by the solver: a cost and, at the last costed point, its gradient.
pub(crate) trait Objective<const N: usize> {
    /// Cost at `x`, `None` when it is undefined (treated as `+∞`).
    fn cost(&mut self, x: &[Vector6<f64>; N]) -> Option<f64>;
    /// Gradient at the point of the last successful `cost` call; `false` on non-finite values.
    fn gradient(&mut self, x: &[Vector6<f64>; N], g: &mut [Vector6<f64>; N]) -> bool;
}

/// An initial inverse Hessian `H₀` of the two-loop recursion that the caller keeps up to date
/// for the objective `O` (it may rebuild itself at the iterate the objective last costed).
pub(crate) trait Preconditioner<const N: usize, O> {
    /// Before the direction of iteration `iteration` (from 0): follow the iterate and the free
    /// mask `free` (1: free, 0: active or fixed); `scratch` is free for use. `false` when `H₀`
    /// is no longer usable: the run goes on with the scaled diagonal.
    fn update(
        &mut self,
        obj: &mut O,
        free: &[Vector6<f64>; N],
        iteration: u32,
        scratch: &mut [Vector6<f64>; N],
    ) -> bool;
    /// `x ← free ⊙ H₀ (free ⊙ x)`; `scratch` is free for use.
    fn apply(
        &self,
        free: &[Vector6<f64>; N],
        x: &mut [Vector6<f64>; N],
        scratch: &mut [Vector6<f64>; N],
    );
}

/// The settings of one run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct RunSettings {
    /// Stop when `‖x − P(x − ∇J)‖_∞` is at most this.
    pub tolerance: f64,
    /// Iteration cap.
    pub max_iterations: u32,
    /// Armijo constant of the sufficient-decrease test.
    pub armijo: f64,
    /// Maximum backtracking steps per line search.
    pub max_backtracks: u32,
    /// Keep the stored curvature pairs (else cleared at the start).
    pub reuse_pairs: bool,
    /// Release variables from their bounds only once the current face is nearly optimal
    /// ([`FACE_FIRST_RATIO`]).
    pub face_first: bool,
}

/// Why the iteration stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SolveStatus {
    /// The projected-gradient norm reached the tolerance, or the cost can no longer resolve a
    /// decrease (the predicted decrease of a full step, or three accepted steps in a row, below
    /// `ROUNDING_FLOOR` relative to the cost): optimal to working precision.
    Converged,
    /// The iteration cap was reached.
    MaxIterations,
    /// The deadline callback asked to stop.
    Deadline,
    /// No finite decrease could be found (or the warm start was not evaluable); the returned
    /// inputs are the best finite iterate or the (projected) warm start.
    NumericalFailure,
}

/// With [`RunSettings::face_first`]: variables at a bound whose gradient points into the box
/// are released once the projected gradient on the free variables is at most this fraction of
/// theirs.
const FACE_FIRST_RATIO: f64 = 0.1;

/// Outcome of one run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LbfgsOutcome {
    pub status: SolveStatus,
    pub iterations: u32,
    pub cost: f64,
    pub pg_norm: f64,
    pub evaluations: u32,
    /// Whether the last cost evaluation was at the returned iterate (the objective's cache,
    /// e.g. the rollout, then describes it).
    pub cache_at_x: bool,
}

/// The solver's memory: iterate, gradient, trial point, direction and `M` curvature pairs.
#[derive(Debug, Clone, Copy)]
pub struct LbfgsMemory<const N: usize, const M: usize> {
    pub(crate) x: [Vector6<f64>; N],
    g: [Vector6<f64>; N],
    xt: [Vector6<f64>; N],
    gt: [Vector6<f64>; N],
    d: [Vector6<f64>; N],
    free: [Vector6<f64>; N],
    /// Diagonal initial inverse Hessian `D` (per stage and axis), scaled by
    /// `γ = sᵀy / yᵀDy` of the newest usable pair.
    pub(crate) precond: [Vector6<f64>; N],
    s: [[Vector6<f64>; N]; M],
    y: [[Vector6<f64>; N]; M],
    alpha: [f64; M],
    rho: [f64; M],
    /// `(sᵀy, yᵀy, sᵀs)` of each stored pair over all variables.
    pair_dots: [(f64, f64, f64); M],
    /// Whether no variable was active at the last [`Self::update_free`] (the mask is all ones).
    all_free: bool,
    /// [`RunSettings::face_first`] of the run in progress.
    face_first: bool,
    /// Index of the oldest pair and number of stored pairs.
    head: usize,
    len: usize,
}

impl<const N: usize, const M: usize> LbfgsMemory<N, M> {
    /// Empty memory built at compile time: as [`Default`] but with a zero diagonal
    /// preconditioner, which every solve computes before its first use.
    pub(crate) const EMPTY: Self = {
        const Z6: Vector6<f64> = Vector6::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        LbfgsMemory {
            x: [Z6; N],
            g: [Z6; N],
            xt: [Z6; N],
            gt: [Z6; N],
            d: [Z6; N],
            free: [Z6; N],
            precond: [Z6; N],
            s: [[Z6; N]; M],
            y: [[Z6; N]; M],
            alpha: [0.0; M],
            rho: [0.0; M],
            pair_dots: [(0.0, 0.0, 0.0); M],
            all_free: false,
            face_first: false,
            head: 0,
            len: 0,
        }
    };
}

impl<const N: usize, const M: usize> Default for LbfgsMemory<N, M> {
    fn default() -> Self {
        let z = [Vector6::zeros(); N];
        LbfgsMemory {
            x: z,
            g: z,
            xt: z,
            gt: z,
            d: z,
            free: z,
            precond: [Vector6::repeat(1.0); N],
            s: [z; M],
            y: [z; M],
            alpha: [0.0; M],
            rho: [0.0; M],
            pair_dots: [(0.0, 0.0, 0.0); M],
            all_free: false,
            face_first: false,
            head: 0,
            len: 0,
        }
    }
}

#[inline]
fn dot<const N: usize>(a: &[Vector6<f64>; N], b: &[Vector6<f64>; N]) -> f64 {
    a.iter().zip(b.iter()).map(|(x, y)| x.dot(y)).sum()
}

/// `Σ mask ⊙ a ⊙ b`.
#[inline]
fn mdot<const N: usize>(
    m: &[Vector6<f64>; N],
    a: &[Vector6<f64>; N],
    b: &[Vector6<f64>; N],
) -> f64 {
    let mut acc = 0.0;
    for k in 0..N {
        acc += m[k].component_mul(&a[k]).dot(&b[k]);
    }
    acc
}

#[inline]
fn clamp6(x: &Vector6<f64>, lo: &Vector6<f64>, hi: &Vector6<f64>) -> Vector6<f64> {
    let mut o = *x;
    for i in 0..6 {
        o[i] = o[i].max(lo[i]).min(hi[i]);
    }
    o
}

/// `‖x − P(x − g)‖_∞`.
pub(crate) fn projected_gradient_norm<const N: usize>(
    x: &[Vector6<f64>; N],
    g: &[Vector6<f64>; N],
    lo: &Vector6<f64>,
    hi: &Vector6<f64>,
) -> f64 {
    let mut m = 0.0f64;
    for i in 0..6 {
        if lo[i] == f64::NEG_INFINITY && hi[i] == f64::INFINITY {
            // Unbounded axis: the projected gradient is the gradient.
            for gk in g.iter() {
                m = max_of(m, libm::fabs(gk[i]));
            }
        } else {
            for (xk, gk) in x.iter().zip(g.iter()) {
                let step = (xk[i] - gk[i]).max(lo[i]).min(hi[i]);
                m = max_of(m, libm::fabs(xk[i] - step));
            }
        }
    }
    m
}

/// `max(a, b)` as one comparison (a NaN `b` leaves `a`).
#[inline(always)]
fn max_of(a: f64, b: f64) -> f64 {
    if b > a {
        b
    } else {
        a
    }
}

impl<const N: usize, const M: usize> LbfgsMemory<N, M> {
    /// Forget the curvature pairs.
    pub(crate) fn clear_pairs(&mut self) {
        self.head = 0;
        self.len = 0;
    }

    /// Shift every stored pair by one stage (stage k takes stage k+1, the last becomes zero),
    /// matching the warm-start shift of the inputs.
    pub(crate) fn shift_pairs(&mut self) {
        if N == 0 {
            return;
        }
        for j in 0..self.len {
            let idx = (self.head + j) % M;
            for k in 0..N - 1 {
                self.s[idx][k] = self.s[idx][k + 1];
                self.y[idx][k] = self.y[idx][k + 1];
            }
            self.s[idx][N - 1] = Vector6::zeros();
            self.y[idx][N - 1] = Vector6::zeros();
            let (s, y) = (&self.s[idx], &self.y[idx]);
            self.pair_dots[idx] = (dot(s, y), dot(y, y), dot(s, s));
        }
    }

    /// Store `(x_t − x, g_t − g)` with its dot products `(sᵀy, yᵀy, sᵀs)`.
    fn push_pair(&mut self, dots: (f64, f64, f64)) {
        if M == 0 {
            return;
        }
        let slot = if self.len < M {
            (self.head + self.len) % M
        } else {
            let s = self.head;
            self.head = (self.head + 1) % M;
            s
        };
        for k in 0..N {
            self.s[slot][k] = self.xt[k] - self.x[k];
            self.y[slot][k] = self.gt[k] - self.g[k];
        }
        self.pair_dots[slot] = dots;
        if self.len < M {
            self.len += 1;
        }
    }

    /// Mark free variables (1) and active/fixed ones (0) at the current iterate (a variable at a
    /// bound is active when its gradient points out of the box; with [`Self::face_first`] also
    /// when it points in while the rest is still far from optimal); records in
    /// [`Self::all_free`] whether nothing is active. Returns whether any variable is free.
    fn update_free(&mut self, lo: &Vector6<f64>, hi: &Vector6<f64>) -> bool {
        // With `face_first`: projected-gradient magnitudes on the current face (variables off
        // their bounds) and of the variables at a bound whose gradient points into the box.
        let mut face = 0.0f64;
        let mut binding = 0.0f64;
        if self.face_first {
            for i in 0..6 {
                if lo[i] == f64::NEG_INFINITY && hi[i] == f64::INFINITY {
                    for gk in self.g.iter() {
                        face = max_of(face, libm::fabs(gk[i]));
                    }
                } else if lo[i] < hi[i] {
                    for k in 0..N {
                        let x = self.x[k][i];
                        let g = self.g[k][i];
                        let m = libm::fabs(x - (x - g).max(lo[i]).min(hi[i]));
                        if (x <= lo[i] && g < 0.0) || (x >= hi[i] && g > 0.0) {
                            binding = max_of(binding, m);
                        } else if x > lo[i] && x < hi[i] {
                            face = max_of(face, m);
                        }
                    }
                }
            }
        }
        // With `face_first`, stay on the face (keep those variables at their bounds) until its
        // own projected gradient is small against theirs (Moré–Toraldo): the Newton steps then
        // converge on a fixed free set instead of trading variables in and out every iteration.
        let release = !self.face_first || face <= FACE_FIRST_RATIO * binding;
        let mut free_count = 0usize;
        for i in 0..6 {
            if lo[i] == f64::NEG_INFINITY && hi[i] == f64::INFINITY {
                for fk in self.free.iter_mut() {
                    fk[i] = 1.0;
                }
                free_count += N;
            } else if lo[i] == hi[i] {
                for fk in self.free.iter_mut() {
                    fk[i] = 0.0;
                }
            } else {
                for k in 0..N {
                    let x = self.x[k][i];
                    let g = self.g[k][i];
                    let at_lo = x <= lo[i];
                    let at_hi = x >= hi[i];
                    let active =
                        (at_lo && (g > 0.0 || !release)) || (at_hi && (g < 0.0 || !release));
                    self.free[k][i] = if active { 0.0 } else { 1.0 };
                    free_count += usize::from(!active);
                }
            }
        }
        self.all_free = free_count == 6 * N;
        free_count > 0
    }

    /// `d = −H g` on the free variables by the two-loop recursion over the pairs restricted
    /// to the free variables. The initial inverse Hessian is the preconditioner when given
    /// (unscaled: it carries the model's curvature), else `γD` ([`Self::precond`]).
    fn direction<O, P: Preconditioner<N, O>>(&mut self, lq: Option<&P>) {
        // `d` holds q, then r; negated at the end. With nothing active the mask is all ones
        // and is not applied.
        let masked = !self.all_free;
        if masked {
            for k in 0..N {
                self.d[k] = self.free[k].component_mul(&self.g[k]);
            }
        } else {
            self.d = self.g;
        }
        let mut gamma = 0.0;
        let mut have_pair = false;
        for j in (0..self.len).rev() {
            let idx = (self.head + j) % M;
            let (sy, yy, ss) = if self.all_free {
                self.pair_dots[idx]
            } else {
                (
                    mdot(&self.free, &self.s[idx], &self.y[idx]),
                    mdot(&self.free, &self.y[idx], &self.y[idx]),
                    mdot(&self.free, &self.s[idx], &self.s[idx]),
                )
            };
            if sy.is_nan() || sy <= 1e-10 * libm::sqrt(ss * yy) {
                self.rho[idx] = 0.0;
                continue;
            }
            self.rho[idx] = 1.0 / sy;
            if !have_pair && lq.is_none() {
                let mut ydy = 0.0;
                for k in 0..N {
                    let yk = self.free[k].component_mul(&self.y[idx][k]);
                    ydy += yk.component_mul(&self.precond[k]).dot(&yk);
                }
                gamma = sy / ydy;
                have_pair = ydy > 0.0 && gamma.is_finite();
            }
            let a = self.rho[idx] * dot(&self.s[idx], &self.d);
            self.alpha[idx] = a;
            if masked {
                for k in 0..N {
                    self.d[k] -= self.free[k].component_mul(&self.y[idx][k]) * a;
                }
            } else {
                for (dk, yk) in self.d.iter_mut().zip(self.y[idx].iter()) {
                    *dk -= yk * a;
                }
            }
        }
        if let Some(lq) = lq {
            lq.apply(&self.free, &mut self.d, &mut self.xt);
        } else {
            let scale = if have_pair { gamma } else { 1.0 };
            for k in 0..N {
                self.d[k] = self.d[k].component_mul(&self.precond[k]) * scale;
            }
        }
        for j in 0..self.len {
            let idx = (self.head + j) % M;
            if self.rho[idx] == 0.0 {
                continue;
            }
            let b = self.rho[idx] * dot(&self.y[idx], &self.d);
            let c = self.alpha[idx] - b;
            if masked {
                for k in 0..N {
                    self.d[k] += self.free[k].component_mul(&self.s[idx][k]) * c;
                }
            } else {
                for (dk, sk) in self.d.iter_mut().zip(self.s[idx].iter()) {
                    *dk += sk * c;
                }
            }
        }
        for dk in self.d.iter_mut() {
            *dk = -*dk;
        }
    }

    /// The largest `α ≤ 1` with `|α·d_i| ≤ hi_i − lo_i` on every axis with a finite, non-zero
    /// box width.
    fn box_step_limit(&self, lo: &Vector6<f64>, hi: &Vector6<f64>) -> f64 {
        let mut reach = 0.0f64;
        for i in 0..6 {
            let width = hi[i] - lo[i];
            if width.is_finite() && width > 0.0 {
                let inv = 1.0 / width;
                for dk in self.d.iter() {
                    reach = reach.max(libm::fabs(dk[i]) * inv);
                }
            }
        }
        if reach > 1.0 {
            1.0 / reach
        } else {
            1.0
        }
    }

    /// Minimise `obj` over the box `[lo, hi]` from `self.x` (projected first).
    pub(crate) fn run<O: Objective<N>, P: Preconditioner<N, O>>(
        &mut self,
        obj: &mut O,
        lo: &Vector6<f64>,
        hi: &Vector6<f64>,
        settings: &RunSettings,
        mut lq: Option<&mut P>,
        deadline: &mut Option<&mut dyn FnMut() -> bool>,
    ) -> LbfgsOutcome {
        let mut evaluations = 0u32;
        let mut cache_at_x = true;
        self.face_first = settings.face_first;
        for xk in self.x.iter_mut() {
            *xk = clamp6(xk, lo, hi);
        }
        if !settings.reuse_pairs {
            self.clear_pairs();
        }
        evaluations += 1;
        let Some(mut f) = obj.cost(&self.x) else {
            return LbfgsOutcome {
                status: SolveStatus::NumericalFailure,
                iterations: 0,
                cost: f64::INFINITY,
                pg_norm: f64::INFINITY,
                evaluations,
                cache_at_x,
            };
        };
        if !obj.gradient(&self.x, &mut self.g) {
            return LbfgsOutcome {
                status: SolveStatus::NumericalFailure,
                iterations: 0,
                cost: f,
                pg_norm: f64::INFINITY,
                evaluations,
                cache_at_x,
            };
        }
        let mut iterations = 0u32;
        // Consecutive accepted steps whose cost change was at the rounding level.
        let mut flat_steps = 0u32;
        loop {
            let pg = projected_gradient_norm(&self.x, &self.g, lo, hi);
            macro_rules! done {
                ($status:expr) => {
                    LbfgsOutcome {
                        status: $status,
                        iterations,
                        cost: f,
                        pg_norm: pg,
                        evaluations,
                        cache_at_x,
                    }
                };
            }
            if pg <= settings.tolerance {
                return done!(SolveStatus::Converged);
            }
            if iterations >= settings.max_iterations {
                return done!(SolveStatus::MaxIterations);
            }
            if let Some(cb) = deadline.as_mut() {
                if cb() {
                    return done!(SolveStatus::Deadline);
                }
            }
            if !self.update_free(lo, hi) {
                // Every variable is at an active bound: x is a KKT point up to the tolerance
                // test above, which failed only through fixed axes; report convergence.
                return done!(SolveStatus::Converged);
            }
            if let Some(l) = lq.as_deref_mut() {
                // The preconditioner follows the iterate and the free set (`xt` is scratch
                // here); when it cannot, no preconditioner rather than stale gains.
                if !l.update(obj, &self.free, iterations, &mut self.xt) {
                    lq = None;
                }
            }
            self.direction::<O, P>(lq.as_deref());
            let mut slope = dot(&self.g, &self.d);
            if slope.is_nan() || slope >= 0.0 {
                self.clear_pairs();
                self.direction::<O, P>(lq.as_deref());
                slope = dot(&self.g, &self.d);
                if slope.is_nan() || slope >= 0.0 {
                    return done!(SolveStatus::NumericalFailure);
                }
            }
            // At the rounding floor the predicted decrease of a full step is below what the
            // cost can resolve: the iterate is optimal to working precision.
            if -slope <= ROUNDING_FLOOR * (1.0 + libm::fabs(f)) {
                return done!(SolveStatus::Converged);
            }
            // Projected backtracking along P(x + αd), from the full step shortened so that no
            // bounded variable moves by more than the width of its box: beyond that the
            // quadratic model extrapolates far outside the feasible set and the projection
            // would clip the step into an arbitrary corner (with a Newton-like initial Hessian
            // on a cold start this can land in a worse basin).
            let mut alpha = self.box_step_limit(lo, hi);
            let mut accepted = None;
            // Largest cost change seen among the trials (to detect the rounding floor).
            let mut max_change = 0.0f64;
            for _ in 0..settings.max_backtracks {
                let mut lin = 0.0;
                for k in 0..N {
                    self.xt[k] = clamp6(&(self.x[k] + self.d[k] * alpha), lo, hi);
                    lin += self.g[k].dot(&(self.xt[k] - self.x[k]));
                }
                evaluations += 1;
                cache_at_x = false;
                let trial = obj.cost(&self.xt);
                if let Some(ft) = trial {
                    max_change = max_change.max(libm::fabs(ft - f));
                }
                match trial {
                    Some(ft) if ft <= f + settings.armijo * lin => {
                        accepted = Some(ft);
                        break;
                    }
                    Some(ft) if lin < 0.0 => {
                        // Safeguarded quadratic interpolation along the arc.
                        let denom = 2.0 * (ft - f - lin);
                        let a_q = if denom > 0.0 { -lin / denom } else { 0.5 };
                        alpha *= a_q.clamp(0.1, 0.5);
                    }
                    _ => {
                        max_change = f64::INFINITY;
                        alpha *= 0.25;
                    }
                }
            }
            let Some(ft) = accepted else {
                // No sufficient decrease. If no trial changed the cost by more than its rounding
                // level, the iterate is optimal to the precision the cost can resolve.
                if max_change <= ROUNDING_FLOOR * (1.0 + libm::fabs(f)) {
                    return done!(SolveStatus::Converged);
                }
                if self.len > 0 {
                    self.clear_pairs();
                    iterations += 1;
                    continue;
                }
                return done!(SolveStatus::NumericalFailure);
            };
            if !obj.gradient(&self.xt, &mut self.gt) {
                return done!(SolveStatus::NumericalFailure);
            }
            // Curvature pair.
            let mut sy = 0.0;
            let mut ss = 0.0;
            let mut yy = 0.0;
            for k in 0..N {
                let s = self.xt[k] - self.x[k];
                let y = self.gt[k] - self.g[k];
                sy += s.dot(&y);
                ss += s.dot(&s);
                yy += y.dot(&y);
            }
            if sy > 1e-10 * libm::sqrt(ss * yy) {
                self.push_pair((sy, yy, ss));
            }
            core::mem::swap(&mut self.x, &mut self.xt);
            cache_at_x = true;
            core::mem::swap(&mut self.g, &mut self.gt);
            let flat = libm::fabs(f - ft) <= ROUNDING_FLOOR * (1.0 + libm::fabs(f));
            f = ft;
            iterations += 1;
            flat_steps = if flat { flat_steps + 1 } else { 0 };
            if flat_steps >= 3 {
                // Three accepted steps in a row left the cost unchanged to working precision:
                // the iterate is optimal to the precision the cost resolves.
                let pg = projected_gradient_norm(&self.x, &self.g, lo, hi);
                return LbfgsOutcome {
                    status: SolveStatus::Converged,
                    iterations,
                    cost: f,
                    pg_norm: pg,
                    evaluations,
                    cache_at_x,
                };
            }
        }
    }
}
