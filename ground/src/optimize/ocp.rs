//! The open-loop optimal-control solve behind a design value, run to tight tolerances.
//!
//! The condensed problem (states eliminated) and its exact gradient come from the NMPC
//! ([`fahex_core::nmpc::Rollout`]: rollout of (5.7), (5.8) with the cost (5.9), and its O(N)
//! adjoint sweep). The NMPC's own solver is a projected L-BFGS tuned for real-time warm-started
//! control periods; on the section-5.3 problems (cold starts, horizons of 10 s with T = 1 s,
//! inputs unconstrained) its condensed Hessian is badly conditioned (κ ≳ 1e5) and it stalls
//! with projected gradients of 1e-3..1 after thousands of iterations, so the costs of two
//! designs would not be comparable. This solver keeps the NMPC's model, cost and gradient and
//! changes only the iteration: limited-memory BFGS preconditioned by the Gauss–Newton Hessian
//! of the cost.
//!
//! With `x_k = (ψ⊙_k, V⊙_k)`, `x_{k+1} = f(x_k) + B u_k`, `B = [0; T·I]`, the cost is
//! `J = ½ Σ_{k=1..N} ‖x_k‖² + ½ Σ_k ‖u_k‖²_M` (unit state weights), so its Gauss–Newton Hessian
//! is `H = blockdiag(M) + Σ_k S_kᵀ S_k` with the sensitivities `S_{k,j} = ∂x_k/∂u_j`
//! (`S_{j+1,j} = B`, `S_{k+1,j} = A_k S_{k,j}`, `A_k = ∂f/∂x` at `x_k`). `H ⪰ M ≻ 0`, so its
//! Cholesky factor always exists; it is the initial inverse-Hessian approximation of the
//! L-BFGS two-loop recursion and is refreshed every few iterations.

use fahex_core::lie::cay_so3_transpose_act;
use fahex_core::lie::step::cay_step_jacobians;
use fahex_core::lie::twist::TwistMap;
use fahex_core::nmpc::{Problem, Rollout, SolveStatus, State};
use fahex_core::{Matrix6, Vector3, Vector6};

/// Settings of the optimal-control solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OcpSettings {
    /// Stop when `‖∇J‖_∞` is at most this.
    pub tolerance: f64,
    /// Or when the predicted decrease of the quasi-Newton step, `−½∇Jᵀd`, is at most this
    /// times `max(1, |J|)`: the cost is then converged to about that relative precision even
    /// where stiff directions keep a gradient the cost can no longer resolve.
    pub cost_tolerance: f64,
    /// Iteration cap.
    pub max_iterations: u32,
    /// Curvature pairs kept.
    pub memory: usize,
    /// Recompute the Gauss–Newton preconditioner (and drop the pairs) every this many
    /// iterations.
    pub refresh: u32,
}

impl Default for OcpSettings {
    fn default() -> Self {
        OcpSettings {
            tolerance: 1e-8,
            cost_tolerance: 1e-13,
            max_iterations: 500,
            memory: 12,
            refresh: 16,
        }
    }
}

/// Result of one solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OcpReport {
    /// `Converged`, `MaxIterations` or `NumericalFailure` (no decrease possible away from a
    /// stationary point).
    pub status: SolveStatus,
    /// Cost (5.9) at the returned inputs.
    pub cost: f64,
    /// Quasi-Newton iterations.
    pub iterations: u32,
    /// `‖∇J‖_∞` at the returned inputs.
    pub gradient_norm: f64,
    /// Rollouts (cost evaluations).
    pub rollouts: u32,
}

/// `(∂f/∂ψ, ∂f/∂V)` of one model step at `(psi, twist)`, as the four 6×6 blocks
/// `[[∂ψ'/∂ψ, ∂ψ'/∂V], [∂V'/∂ψ, ∂V'/∂V]]`; gravity `g_ref = R_refᵀ(0, 0, −G)`.
pub fn step_jacobian(
    psi: &Vector6<f64>,
    twist: &Vector6<f64>,
    period: f64,
    g_ref: &Vector3<f64>,
) -> Option<[Matrix6<f64>; 4]> {
    let (_, fp, fv) = cay_step_jacobians(psi, twist, period).ok()?;
    let mut gp = Matrix6::zeros();
    let mut gv = Matrix6::identity();
    if g_ref.norm_squared() > 0.0 {
        let map = TwistMap::from_cayley(twist, period).ok()?;
        let eta = Vector3::new(psi[3], psi[4], psi[5]);
        let (r, dr) = cay_so3_transpose_act(&eta, g_ref);
        // u_grav⊙ = [A(ωT) R(η)ᵀ g; 0]: ∂/∂η = A dR, ∂/∂ω⊙ = T G(η, r) W⁻¹.
        let d_eta = map.linear_matrix() * dr * period;
        let d_w = map.linear_accel_dir_matrix(&r) * map.angular_inv_matrix() * period;
        gp.fixed_view_mut::<3, 3>(0, 3).copy_from(&d_eta);
        let mut block = gv.fixed_view::<3, 3>(0, 3).into_owned();
        block += d_w;
        gv.fixed_view_mut::<3, 3>(0, 3).copy_from(&block);
    }
    let all = [fp, fv, gp, gv];
    all.iter()
        .all(|m| m.iter().all(|c| c.is_finite()))
        .then_some(all)
}

/// Dense lower Cholesky factor of an `n × n` symmetric matrix (row-major); `None` unless
/// positive definite.
fn cholesky(a: &mut [f64], n: usize) -> Option<()> {
    for j in 0..n {
        let mut d = a[j * n + j];
        for k in 0..j {
            d -= a[j * n + k] * a[j * n + k];
        }
        if !(d > 0.0 && d.is_finite()) {
            return None;
        }
        let d = d.sqrt();
        a[j * n + j] = d;
        for i in j + 1..n {
            let mut s = a[i * n + j];
            for k in 0..j {
                s -= a[i * n + k] * a[j * n + k];
            }
            a[i * n + j] = s / d;
        }
    }
    Some(())
}

/// Solves `L Lᵀ x = b` in place.
fn cholesky_solve(l: &[f64], n: usize, b: &mut [f64]) {
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= l[i * n + k] * b[k];
        }
        b[i] = s / l[i * n + i];
    }
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in i + 1..n {
            s -= l[k * n + i] * b[k];
        }
        b[i] = s / l[i * n + i];
    }
}

fn flat<const N: usize>(u: &[Vector6<f64>; N], out: &mut [f64]) {
    for (k, v) in u.iter().enumerate() {
        out[6 * k..6 * k + 6].copy_from_slice(v.as_slice());
    }
}

fn unflat<const N: usize>(x: &[f64], u: &mut [Vector6<f64>; N]) {
    for (k, v) in u.iter_mut().enumerate() {
        *v = Vector6::from_column_slice(&x[6 * k..6 * k + 6]);
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn inf_norm(a: &[f64]) -> f64 {
    a.iter().fold(0.0, |m, x| m.max(x.abs()))
}

/// The Gauss–Newton Hessian at the trajectory of the last `rollout.run` (inputs `N`), with
/// input weight `m`, into `h` (row-major `6N × 6N`). `None` if a linearization fails.
fn gauss_newton_hessian<const N: usize>(
    rollout: &Rollout<N>,
    p: &Problem,
    m: &Matrix6<f64>,
    h: &mut [f64],
) -> Option<()> {
    let n = 6 * N;
    let t = p.period();
    let g_ref = p.reference_attitude().transpose() * Vector3::new(0.0, 0.0, -p.gravity());
    // A_k for k = 1..N−1 (the state x_k is predicted(k)).
    let mut a: Vec<[Matrix6<f64>; 4]> = Vec::with_capacity(N);
    for k in 1..N {
        let x = rollout.predicted(k)?;
        a.push(step_jacobian(&x.psi, &x.twist, t, &g_ref)?);
    }
    h.iter_mut().for_each(|c| *c = 0.0);
    // S_{k,j} for one j at a time: (Sp, Sv) blocks; accumulate H_{ij} += S_{k,i}ᵀ S_{k,j} for
    // i ≤ j using the stored columns of earlier j.
    // cols[j][k − j − 1] = S_{k,j}, k = j+1..N.
    let mut cols: Vec<Vec<(Matrix6<f64>, Matrix6<f64>)>> = Vec::with_capacity(N);
    for j in 0..N {
        let mut list = Vec::with_capacity(N - j);
        let mut sp = Matrix6::<f64>::zeros();
        let mut sv = Matrix6::<f64>::identity() * t;
        list.push((sp, sv));
        for ak in a.iter().take(N - 1).skip(j) {
            let [fp, fv, gp, gv] = ak;
            let np = fp * sp + fv * sv;
            let nv = gp * sp + gv * sv;
            sp = np;
            sv = nv;
            list.push((sp, sv));
        }
        cols.push(list);
    }
    for j in 0..N {
        for i in 0..=j {
            let mut blk = if i == j { *m } else { Matrix6::zeros() };
            // k from j+1 to N: S_{k,i} = cols[i][k−i−1], S_{k,j} = cols[j][k−j−1].
            for k in j + 1..=N {
                let (ap, av) = &cols[i][k - i - 1];
                let (bp, bv) = &cols[j][k - j - 1];
                blk += ap.transpose() * bp + av.transpose() * bv;
            }
            for r in 0..6 {
                for c in 0..6 {
                    h[(6 * i + r) * n + 6 * j + c] = blk[(r, c)];
                    h[(6 * j + c) * n + 6 * i + r] = blk[(r, c)];
                }
            }
        }
    }
    Some(())
}

/// Minimises the cost of `p` from `x0` over `u` (in: the start, out: the minimiser). `m` is the
/// problem's input weight (for the preconditioner). The rollout is left at the returned `u`.
pub fn solve<const N: usize>(
    p: &Problem,
    m: &Matrix6<f64>,
    x0: &State,
    u: &mut [Vector6<f64>; N],
    rollout: &mut Rollout<N>,
    settings: &OcpSettings,
) -> OcpReport {
    let n = 6 * N;
    let mut report = OcpReport {
        status: SolveStatus::NumericalFailure,
        cost: f64::INFINITY,
        iterations: 0,
        gradient_norm: f64::INFINITY,
        rollouts: 0,
    };
    let mut garr = [Vector6::zeros(); N];
    let Some(mut f) = rollout.run(p, x0, u) else {
        return report;
    };
    report.rollouts = 1;
    if !rollout.adjoint_gradient(p, u, &mut garr) {
        return report;
    }
    let mut x = vec![0.0; n];
    let mut g = vec![0.0; n];
    flat(u, &mut x);
    flat(&garr, &mut g);
    let mut l = vec![0.0; n * n];
    let mut have_l = false;
    let mut pairs: std::collections::VecDeque<(Vec<f64>, Vec<f64>, f64)> =
        std::collections::VecDeque::new();
    let mut d = vec![0.0; n];
    let mut xt = vec![0.0; n];
    let mut ut = [Vector6::zeros(); N];
    let mut since_refresh = 0;
    let mut alpha_buf = vec![0.0; settings.memory.max(1)];
    loop {
        report.cost = f;
        report.gradient_norm = inf_norm(&g);
        if report.gradient_norm <= settings.tolerance {
            report.status = SolveStatus::Converged;
            break;
        }
        if report.iterations >= settings.max_iterations {
            report.status = SolveStatus::MaxIterations;
            break;
        }
        if !have_l || since_refresh >= settings.refresh {
            // The rollout holds the current iterate (the last accepted run).
            if gauss_newton_hessian(rollout, p, m, &mut l).is_none()
                || cholesky(&mut l, n).is_none()
            {
                report.status = SolveStatus::NumericalFailure;
                break;
            }
            have_l = true;
            pairs.clear();
            since_refresh = 0;
        }
        // Two-loop recursion with H₀ = H_GN⁻¹.
        d.copy_from_slice(&g);
        for (idx, (s, y, rho)) in pairs.iter().enumerate().rev() {
            let a = rho * dot(s, &d);
            alpha_buf[idx] = a;
            for (di, yi) in d.iter_mut().zip(y) {
                *di -= a * yi;
            }
        }
        cholesky_solve(&l, n, &mut d);
        for (idx, (s, y, rho)) in pairs.iter().enumerate() {
            let b = rho * dot(y, &d);
            let a = alpha_buf[idx];
            for (di, si) in d.iter_mut().zip(s) {
                *di += (a - b) * si;
            }
        }
        d.iter_mut().for_each(|c| *c = -*c);
        let mut slope = dot(&g, &d);
        if slope < 0.0 && -0.5 * slope <= settings.cost_tolerance * f.abs().max(1.0) {
            report.status = SolveStatus::Converged;
            break;
        }
        if slope.is_nan() || slope >= 0.0 {
            // Not a descent direction: restart from the Gauss–Newton step.
            pairs.clear();
            d.copy_from_slice(&g);
            cholesky_solve(&l, n, &mut d);
            d.iter_mut().for_each(|c| *c = -*c);
            slope = dot(&g, &d);
            if slope.is_nan() || slope >= 0.0 {
                break;
            }
            if -0.5 * slope <= settings.cost_tolerance * f.abs().max(1.0) {
                report.status = SolveStatus::Converged;
                break;
            }
        }
        // Backtracking line search (Armijo) along d from the full step.
        let mut step = 1.0;
        let mut accepted = None;
        for _ in 0..50 {
            for i in 0..n {
                xt[i] = x[i] + step * d[i];
            }
            unflat(&xt, &mut ut);
            report.rollouts += 1;
            if let Some(ft) = rollout.run(p, x0, &ut) {
                if ft <= f + 1e-4 * step * slope {
                    accepted = Some(ft);
                    break;
                }
            }
            step *= 0.5;
        }
        let Some(ft) = accepted else {
            // No decrease along a descent direction: the rounding floor of the cost. Leave
            // the rollout at the current iterate.
            unflat(&x, u);
            let _ = rollout.run(p, x0, u);
            report.status = if report.gradient_norm <= 1e3 * settings.tolerance {
                SolveStatus::Converged
            } else {
                SolveStatus::NumericalFailure
            };
            return report;
        };
        if !rollout.adjoint_gradient(p, &ut, &mut garr) {
            unflat(&x, u);
            let _ = rollout.run(p, x0, u);
            report.status = SolveStatus::NumericalFailure;
            return report;
        }
        let mut gt = vec![0.0; n];
        flat(&garr, &mut gt);
        let s: Vec<f64> = (0..n).map(|i| xt[i] - x[i]).collect();
        let y: Vec<f64> = (0..n).map(|i| gt[i] - g[i]).collect();
        let sy = dot(&s, &y);
        if sy > 1e-12 * dot(&s, &s).sqrt() * dot(&y, &y).sqrt() {
            if pairs.len() == settings.memory.max(1) {
                pairs.pop_front();
            }
            pairs.push_back((s, y, 1.0 / sy));
        }
        x.copy_from_slice(&xt);
        g = gt;
        f = ft;
        report.iterations += 1;
        since_refresh += 1;
    }
    unflat(&x, u);
    // Leave the rollout at the returned inputs.
    match rollout.run(p, x0, u) {
        Some(c) => report.cost = c,
        None => report.status = SolveStatus::NumericalFailure,
    }
    report
}

#[cfg(test)]
mod tests {
    use super::*;
    use fahex_core::nmpc::model_step;

    #[test]
    fn step_jacobian_matches_central_differences_of_the_model() {
        let i = Matrix6::identity();
        let p = Problem::energy(0.7, 9.8, &i, &i, &i).unwrap();
        let x = State {
            psi: Vector6::new(0.4, -0.3, 1.1, 0.2, -0.35, 0.15),
            twist: Vector6::new(0.5, 0.2, -0.4, 0.6, -0.3, 0.8),
        };
        let u = Vector6::new(0.1, 0.2, 4.9, -0.3, 0.1, 0.05);
        let g_ref = Vector3::new(0.0, 0.0, -9.8);
        let [fp, fv, gp, gv] = step_jacobian(&x.psi, &x.twist, 0.7, &g_ref).unwrap();
        let h = 1e-6;
        for c in 0..12 {
            let mut a = x;
            let mut b = x;
            if c < 6 {
                a.psi[c] += h;
                b.psi[c] -= h;
            } else {
                a.twist[c - 6] += h;
                b.twist[c - 6] -= h;
            }
            let xa = model_step(&p, &a, &u).unwrap();
            let xb = model_step(&p, &b, &u).unwrap();
            let dpsi = (xa.psi - xb.psi) / (2.0 * h);
            let dtw = (xa.twist - xb.twist) / (2.0 * h);
            let (jp, jv) = if c < 6 {
                (fp.column(c).into_owned(), gp.column(c).into_owned())
            } else {
                (fv.column(c - 6).into_owned(), gv.column(c - 6).into_owned())
            };
            assert!((dpsi - jp).amax() < 1e-7, "psi column {c}: {dpsi} vs {jp}");
            assert!((dtw - jv).amax() < 1e-7, "twist column {c}: {dtw} vs {jv}");
        }
    }

    #[test]
    fn cholesky_solves_a_spd_system() {
        let n = 4;
        let a0 = [
            4.0, 1.0, 0.5, 0.0, 1.0, 3.0, 0.2, 0.1, 0.5, 0.2, 2.0, 0.3, 0.0, 0.1, 0.3, 1.5,
        ];
        let mut l = a0.to_vec();
        cholesky(&mut l, n).unwrap();
        let b = [1.0, -2.0, 0.5, 3.0];
        let mut x = b.to_vec();
        cholesky_solve(&l, n, &mut x);
        for i in 0..n {
            let r: f64 = (0..n).map(|j| a0[i * n + j] * x[j]).sum();
            assert!((r - b[i]).abs() < 1e-12);
        }
        let mut bad = vec![1.0, 2.0, 2.0, 1.0];
        assert!(cholesky(&mut bad, 2).is_none());
    }
}
