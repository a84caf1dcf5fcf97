//! Local polish of the swarm's best point: the Nelder–Mead simplex method with the
//! dimension-adaptive coefficients of Gao and Han (2012), in a box (trial points are clamped
//! into it). Rejected points have value `+∞` and are never accepted.

/// Polish settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PolishSettings {
    /// Edge length of the initial simplex per coordinate, as a fraction of the box width.
    pub initial_step: f64,
    /// Stop when the simplex diameter (max coordinate distance to the best vertex) is below
    /// this and the values agree to `f_tol`.
    pub x_tol: f64,
    /// Relative spread of the vertex values accepted as converged.
    pub f_tol: f64,
    /// Evaluation cap.
    pub max_evaluations: usize,
}

impl Default for PolishSettings {
    fn default() -> Self {
        PolishSettings {
            initial_step: 0.02,
            x_tol: 1e-6,
            f_tol: 1e-10,
            max_evaluations: 400,
        }
    }
}

/// Result of a polish.
#[derive(Debug, Clone, PartialEq)]
pub struct PolishResult {
    /// Best point.
    pub x: Vec<f64>,
    /// Its value.
    pub value: f64,
    /// Objective evaluations.
    pub evaluations: usize,
    /// Whether the tolerances were met (false: evaluation cap or interruption).
    pub converged: bool,
    /// Whether the objective reported an interruption.
    pub interrupted: bool,
}

/// Minimises `f` from `x0` (value `f0`) in the box `[lo, hi]`. `f` returns `None` to stop
/// (interruption), `Some(+∞)` for a rejected point.
pub fn nelder_mead(
    x0: &[f64],
    f0: f64,
    lo: &[f64],
    hi: &[f64],
    settings: &PolishSettings,
    mut f: impl FnMut(&[f64]) -> Option<f64>,
) -> PolishResult {
    let d = x0.len();
    let nd = d as f64;
    let (alpha, beta, gamma, delta) = if d <= 2 {
        (1.0, 2.0, 0.5, 0.5)
    } else {
        (1.0, 1.0 + 2.0 / nd, 0.75 - 1.0 / (2.0 * nd), 1.0 - 1.0 / nd)
    };
    let clamp = |x: &mut Vec<f64>| {
        for j in 0..d {
            x[j] = x[j].max(lo[j]).min(hi[j]);
        }
    };
    let mut evaluations = 0;
    let mut eval = |x: &[f64], evaluations: &mut usize| -> Option<f64> {
        *evaluations += 1;
        f(x).map(|v| if v.is_nan() { f64::INFINITY } else { v })
    };
    let stopped = |x: Vec<f64>, value: f64, evaluations: usize| PolishResult {
        x,
        value,
        evaluations,
        converged: false,
        interrupted: true,
    };
    // Initial simplex: x0 and one step along each axis (towards the inside of the box).
    let mut simplex: Vec<(Vec<f64>, f64)> = vec![(x0.to_vec(), f0)];
    for j in 0..d {
        let mut x = x0.to_vec();
        let h = settings.initial_step * (hi[j] - lo[j]);
        x[j] = if x[j] + h <= hi[j] {
            x[j] + h
        } else {
            x[j] - h
        };
        clamp(&mut x);
        let Some(v) = eval(&x, &mut evaluations) else {
            return stopped(x0.to_vec(), f0, evaluations);
        };
        simplex.push((x, v));
    }
    let order = |s: &mut Vec<(Vec<f64>, f64)>| s.sort_by(|a, b| a.1.total_cmp(&b.1));
    order(&mut simplex);
    let converged = |s: &[(Vec<f64>, f64)]| {
        let best = &s[0];
        let worst = &s[d];
        let diam = s
            .iter()
            .flat_map(|(x, _)| x.iter().zip(&best.0).map(|(a, b)| (a - b).abs()))
            .fold(0.0, f64::max);
        let spread = worst.1 - best.1;
        diam <= settings.x_tol && spread <= settings.f_tol * best.1.abs().max(1e-300)
    };
    while evaluations < settings.max_evaluations {
        if converged(&simplex) {
            let (x, value) = simplex.swap_remove(0);
            return PolishResult {
                x,
                value,
                evaluations,
                converged: true,
                interrupted: false,
            };
        }
        let centroid: Vec<f64> = (0..d)
            .map(|j| simplex[..d].iter().map(|(x, _)| x[j]).sum::<f64>() / nd)
            .collect();
        let along = |t: f64| -> Vec<f64> {
            let mut x: Vec<f64> = (0..d)
                .map(|j| centroid[j] + t * (simplex[d].0[j] - centroid[j]))
                .collect();
            clamp(&mut x);
            x
        };
        let best = simplex[0].1;
        let second_worst = simplex[d - 1].1;
        let worst = simplex[d].1;
        let xr = along(-alpha);
        let Some(fr) = eval(&xr, &mut evaluations) else {
            let (x, v) = simplex.swap_remove(0);
            return stopped(x, v, evaluations);
        };
        let mut accept: Option<(Vec<f64>, f64)> = None;
        if fr < best {
            let xe = along(-alpha * beta);
            let Some(fe) = eval(&xe, &mut evaluations) else {
                let (x, v) = simplex.swap_remove(0);
                return stopped(x, v, evaluations);
            };
            accept = Some(if fe < fr { (xe, fe) } else { (xr, fr) });
        } else if fr < second_worst {
            accept = Some((xr, fr));
        } else {
            // Outside contraction when the reflection beats the worst, inside otherwise.
            let (xc, limit) = if fr < worst {
                (along(-alpha * gamma), fr)
            } else {
                (along(gamma), worst)
            };
            let Some(fc) = eval(&xc, &mut evaluations) else {
                let (x, v) = simplex.swap_remove(0);
                return stopped(x, v, evaluations);
            };
            if fc.is_finite() && fc <= limit {
                accept = Some((xc, fc));
            }
        }
        match accept {
            Some(p) => simplex[d] = p,
            None => {
                // Shrink towards the best vertex.
                let x_best = simplex[0].0.clone();
                for k in 1..=d {
                    let mut x: Vec<f64> = (0..d)
                        .map(|j| x_best[j] + delta * (simplex[k].0[j] - x_best[j]))
                        .collect();
                    clamp(&mut x);
                    let Some(v) = eval(&x, &mut evaluations) else {
                        let (x, v) = simplex.swap_remove(0);
                        return stopped(x, v, evaluations);
                    };
                    simplex[k] = (x, v);
                }
            }
        }
        order(&mut simplex);
    }
    let conv = converged(&simplex);
    let (x, value) = simplex.swap_remove(0);
    PolishResult {
        x,
        value,
        evaluations,
        converged: conv,
        interrupted: false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Settings with the given initial step, tolerances and evaluation cap.
    fn settings(
        initial_step: f64,
        x_tol: f64,
        f_tol: f64,
        max_evaluations: usize,
    ) -> PolishSettings {
        PolishSettings {
            initial_step,
            x_tol,
            f_tol,
            max_evaluations,
        }
    }

    /// Polishes `f` from `x0` within ±`bound` on every coordinate.
    fn polish(
        x0: &[f64],
        bound: f64,
        settings: PolishSettings,
        f: impl Fn(&[f64]) -> Option<f64>,
    ) -> PolishResult {
        let d = x0.len();
        nelder_mead(
            x0,
            f(x0).unwrap(),
            &vec![-bound; d],
            &vec![bound; d],
            &settings,
            f,
        )
    }

    #[test]
    fn minimises_rosenbrock() {
        let f = |x: &[f64]| Some(100.0 * (x[1] - x[0] * x[0]).powi(2) + (1.0 - x[0]).powi(2));
        let x0 = [-1.2, 1.0];
        let r = polish(&x0, 3.0, settings(0.05, 1e-8, 1e-12, 2000), f);
        assert!(r.converged);
        assert!(
            (r.x[0] - 1.0).abs() < 1e-5 && (r.x[1] - 1.0).abs() < 1e-5,
            "{:?}",
            r.x
        );
    }

    #[test]
    fn twelve_dimensional_quadratic_with_an_active_bound() {
        // Minimum of Σ (j+1)(x_j − c_j)² with c_0 = 2 outside the box x_0 ≤ 1: x_0 → 1.
        let c: Vec<f64> = (0..12)
            .map(|j| if j == 0 { 2.0 } else { 0.1 * j as f64 - 0.5 })
            .collect();
        let f = |x: &[f64]| {
            Some(
                x.iter()
                    .enumerate()
                    .map(|(j, v)| (j as f64 + 1.0) * (v - c[j]).powi(2))
                    .sum(),
            )
        };
        let x0 = vec![0.0; 12];
        let r = polish(&x0, 1.0, settings(0.1, 1e-7, 1e-14, 20_000), f);
        assert!((r.x[0] - 1.0).abs() < 1e-5, "{:?}", r.x);
        for (j, cj) in c.iter().enumerate().skip(1) {
            assert!((r.x[j] - cj).abs() < 1e-4, "{j}: {:?}", r.x);
        }
        assert!(r.x.iter().all(|v| (-1.0..=1.0).contains(v)));
    }

    #[test]
    fn never_accepts_rejected_points_and_never_gets_worse() {
        // Rejected for x_0 > 0.5; unconstrained minimum at x_0 = 1.
        let f = |x: &[f64]| {
            Some(if x[0] > 0.5 {
                f64::INFINITY
            } else {
                (x[0] - 1.0).powi(2) + x[1] * x[1]
            })
        };
        let x0 = [0.0, 0.3];
        let f0 = f(&x0).unwrap();
        let r = polish(&x0, 1.0, PolishSettings::default(), f);
        assert!(r.value <= f0 && r.value.is_finite());
        assert!(r.x[0] <= 0.5);
        assert!(r.x[0] > 0.45, "{:?}", r.x);
        let mut n = 0;
        let r = nelder_mead(
            &x0,
            f0,
            &[-1.0; 2],
            &[1.0; 2],
            &PolishSettings::default(),
            |x| {
                n += 1;
                (n < 5).then(|| x[0] * x[0])
            },
        );
        assert!(r.interrupted && !r.converged);
    }
}
