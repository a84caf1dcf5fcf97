//! Particle swarm optimization (Kennedy and Eberhart 1995) in a box, global-best topology, with
//! the constriction coefficients of Clerc and Kennedy (inertia 0.7298, acceleration 1.49618)
//! and a velocity clamp.
//!
//! Rejected points have value `+∞`: a particle there never becomes a personal or global best,
//! so infeasible regions are avoided without a penalty scale. The objective evaluates a whole
//! iteration at once, so the caller decides how to spread the work over cores.

use super::rng::Pcg32;

/// Swarm settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PsoSettings {
    /// Number of particles.
    pub particles: usize,
    /// Iterations after the initial evaluation.
    pub iterations: usize,
    /// Inertia weight w.
    pub inertia: f64,
    /// Acceleration towards the personal best c₁.
    pub cognitive: f64,
    /// Acceleration towards the global best c₂.
    pub social: f64,
    /// Speed limit per coordinate as a fraction of the box width.
    pub max_speed: f64,
    /// Stop when the global best improved by less than `stall_tolerance` (relative) during
    /// this many iterations; `None` runs every iteration.
    pub stall_iterations: Option<usize>,
    /// Relative improvement that resets the stall count.
    pub stall_tolerance: f64,
    /// Random seed.
    pub seed: u64,
}

impl Default for PsoSettings {
    fn default() -> Self {
        PsoSettings {
            particles: 30,
            iterations: 100,
            inertia: 0.7298,
            cognitive: 1.49618,
            social: 1.49618,
            max_speed: 0.2,
            stall_iterations: None,
            stall_tolerance: 1e-9,
            seed: 1,
        }
    }
}

/// One particle.
#[derive(Debug, Clone, PartialEq)]
pub struct Particle {
    /// Position.
    pub x: Vec<f64>,
    /// Velocity.
    pub v: Vec<f64>,
    /// Value at `x` (`+∞` when rejected).
    pub value: f64,
    /// Best position visited.
    pub best_x: Vec<f64>,
    /// Value at `best_x`.
    pub best_value: f64,
}

/// The state of the swarm after one iteration (the initial evaluation is iteration 0).
#[derive(Debug, Clone, PartialEq)]
pub struct IterationRecord {
    /// 0 for the initial swarm.
    pub iteration: usize,
    /// Global best value so far.
    pub best_value: f64,
    /// Global best position so far.
    pub best_x: Vec<f64>,
    /// Mean of the finite particle values of this iteration.
    pub mean_value: f64,
    /// Particles rejected in this iteration.
    pub rejected: usize,
    /// Particle positions of this iteration.
    pub positions: Vec<Vec<f64>>,
    /// Particle values of this iteration (`+∞` when rejected).
    pub values: Vec<f64>,
}

/// Why the swarm stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PsoStop {
    /// All iterations ran.
    Iterations,
    /// The global best stalled.
    Stalled,
    /// The objective reported an interruption.
    Interrupted,
}

/// Result of a swarm run.
#[derive(Debug, Clone, PartialEq)]
pub struct PsoResult {
    /// Best position found (`None` when every evaluated point was rejected).
    pub best_x: Option<Vec<f64>>,
    /// Its value (`+∞` when none).
    pub best_value: f64,
    /// Iterations completed after the initial one.
    pub iterations: usize,
    /// Points evaluated.
    pub evaluations: usize,
    /// Why it stopped.
    pub stop: PsoStop,
}

/// Runs the swarm in the box `[lo, hi]`. Particle `k < starts.len()` starts at `starts[k]`
/// (clamped into the box), the others uniformly at random; initial velocities are uniform in
/// ±`max_speed`·width/2. `objective` evaluates all positions of one iteration and returns their
/// values, or `None` to stop (interruption); `record` sees every iteration.
pub fn run(
    lo: &[f64],
    hi: &[f64],
    settings: &PsoSettings,
    starts: &[Vec<f64>],
    mut objective: impl FnMut(&[Vec<f64>]) -> Option<Vec<f64>>,
    mut record: impl FnMut(&IterationRecord),
) -> PsoResult {
    let d = lo.len();
    let n = settings.particles.max(1);
    let mut rng = Pcg32::new(settings.seed, 0x5eed);
    let width: Vec<f64> = (0..d).map(|j| hi[j] - lo[j]).collect();
    let vmax: Vec<f64> = width.iter().map(|w| w * settings.max_speed).collect();
    let clamp = |j: usize, x: f64| x.max(lo[j]).min(hi[j]);
    let mut swarm: Vec<Particle> = (0..n)
        .map(|k| {
            let x: Vec<f64> = match starts.get(k) {
                Some(s) => (0..d).map(|j| clamp(j, s[j])).collect(),
                None => (0..d).map(|j| rng.uniform(lo[j], hi[j])).collect(),
            };
            let v = (0..d)
                .map(|j| rng.uniform(-0.5 * vmax[j], 0.5 * vmax[j]))
                .collect();
            Particle {
                best_x: x.clone(),
                x,
                v,
                value: f64::INFINITY,
                best_value: f64::INFINITY,
            }
        })
        .collect();
    let mut best_x: Option<Vec<f64>> = None;
    let mut best_value = f64::INFINITY;
    let mut evaluations = 0;
    let mut stall = 0;
    let mut completed = 0;
    for it in 0..=settings.iterations {
        if it > 0 {
            for p in swarm.iter_mut() {
                for j in 0..d {
                    let r1 = rng.next_f64();
                    let r2 = rng.next_f64();
                    // Until some point is accepted the swarm only follows its own bests.
                    let g = best_x.as_ref().map_or(p.best_x[j], |b| b[j]);
                    let mut v = settings.inertia * p.v[j]
                        + settings.cognitive * r1 * (p.best_x[j] - p.x[j])
                        + settings.social * r2 * (g - p.x[j]);
                    v = v.clamp(-vmax[j], vmax[j]);
                    let mut x = p.x[j] + v;
                    if x < lo[j] || x > hi[j] {
                        // Absorbing walls: stop at the wall, lose the outward speed.
                        x = clamp(j, x);
                        v = 0.0;
                    }
                    p.x[j] = x;
                    p.v[j] = v;
                }
            }
        }
        let positions: Vec<Vec<f64>> = swarm.iter().map(|p| p.x.clone()).collect();
        let Some(values) = objective(&positions) else {
            return PsoResult {
                best_x,
                best_value,
                iterations: completed,
                evaluations,
                stop: PsoStop::Interrupted,
            };
        };
        evaluations += positions.len();
        let previous = best_value;
        for (p, &f) in swarm.iter_mut().zip(&values) {
            let f = if f.is_nan() { f64::INFINITY } else { f };
            p.value = f;
            if f < p.best_value {
                p.best_value = f;
                p.best_x = p.x.clone();
            }
            if f < best_value {
                best_value = f;
                best_x = Some(p.x.clone());
            }
        }
        completed = it;
        let finite: Vec<f64> = values.iter().copied().filter(|f| f.is_finite()).collect();
        let mean_value = if finite.is_empty() {
            f64::INFINITY
        } else {
            finite.iter().sum::<f64>() / finite.len() as f64
        };
        record(&IterationRecord {
            iteration: it,
            best_value,
            best_x: best_x.clone().unwrap_or_default(),
            mean_value,
            rejected: values.len() - finite.len(),
            positions,
            values,
        });
        if it > 0 {
            let improved = previous.is_infinite()
                || previous - best_value > settings.stall_tolerance * previous.abs().max(1e-300);
            stall = if improved { 0 } else { stall + 1 };
            if settings.stall_iterations.is_some_and(|s| stall >= s) {
                return PsoResult {
                    best_x,
                    best_value,
                    iterations: completed,
                    evaluations,
                    stop: PsoStop::Stalled,
                };
            }
        }
    }
    PsoResult {
        best_x,
        best_value,
        iterations: completed,
        evaluations,
        stop: PsoStop::Iterations,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rastrigin(x: &[f64]) -> f64 {
        use std::f64::consts::PI;
        10.0 * x.len() as f64
            + x.iter()
                .map(|v| v * v - 10.0 * (2.0 * PI * v).cos())
                .sum::<f64>()
    }

    fn batch(f: fn(&[f64]) -> f64) -> impl FnMut(&[Vec<f64>]) -> Option<Vec<f64>> {
        move |xs| Some(xs.iter().map(|x| f(x)).collect())
    }

    #[test]
    fn finds_the_global_minimum_of_a_multimodal_function() {
        // Rastrigin in 2-D has its global minimum 0 at the origin among ~120 local minima in
        // the box; the shifted variant moves it off the box centre.
        fn shifted(x: &[f64]) -> f64 {
            rastrigin(&[x[0] - 1.0, x[1] + 2.0])
        }
        let s = PsoSettings {
            particles: 30,
            iterations: 150,
            seed: 3,
            ..PsoSettings::default()
        };
        let r = run(&[-5.0, -5.0], &[5.0, 5.0], &s, &[], batch(shifted), |_| {});
        let b = r.best_x.unwrap();
        assert!(r.best_value < 1e-6, "{}", r.best_value);
        assert!(
            (b[0] - 1.0).abs() < 1e-3 && (b[1] + 2.0).abs() < 1e-3,
            "{b:?}"
        );
        assert_eq!(r.evaluations, 30 * 151);
        assert_eq!(r.stop, PsoStop::Iterations);
    }

    #[test]
    fn same_seed_same_run_other_seed_other_run() {
        let s = PsoSettings {
            particles: 8,
            iterations: 10,
            seed: 11,
            ..PsoSettings::default()
        };
        let go = |s: &PsoSettings| {
            let mut hist = Vec::new();
            run(&[-5.0; 3], &[5.0; 3], s, &[], batch(rastrigin), |r| {
                hist.push(r.positions.clone())
            });
            hist
        };
        assert_eq!(go(&s), go(&s));
        let other = PsoSettings { seed: 12, ..s };
        assert_ne!(go(&s), go(&other));
    }

    #[test]
    fn stays_in_the_box_never_picks_rejected_points_and_keeps_the_best_monotone() {
        // Reject the half-plane x + y > 0, where the unconstrained minimum (2, 2) lies: the
        // best must be feasible, on the boundary x + y = 0 near (0, 0).
        fn f(x: &[f64]) -> f64 {
            if x[0] + x[1] > 0.0 {
                f64::INFINITY
            } else {
                (x[0] - 2.0).powi(2) + (x[1] - 2.0).powi(2)
            }
        }
        let s = PsoSettings {
            particles: 20,
            iterations: 80,
            seed: 5,
            ..PsoSettings::default()
        };
        let mut last = f64::INFINITY;
        let r = run(&[-3.0, -1.0], &[1.0, 4.0], &s, &[], batch(f), |rec| {
            assert!(rec.best_value <= last);
            last = rec.best_value;
            for p in &rec.positions {
                assert!((-3.0..=1.0).contains(&p[0]) && (-1.0..=4.0).contains(&p[1]));
            }
        });
        let b = r.best_x.unwrap();
        assert!(b[0] + b[1] <= 0.0);
        assert!(b[0].abs() < 1e-2 && b[1].abs() < 1e-2, "{b:?}");
    }

    #[test]
    fn a_start_point_is_kept_when_nothing_beats_it() {
        // The start is the optimum: the swarm can never report anything worse.
        fn f(x: &[f64]) -> f64 {
            (x[0] - 0.3).powi(2) + (x[1] + 0.7).powi(2)
        }
        let s = PsoSettings {
            particles: 5,
            iterations: 3,
            seed: 9,
            ..PsoSettings::default()
        };
        let r = run(
            &[-1.0; 2],
            &[1.0; 2],
            &s,
            &[vec![0.3, -0.7]],
            batch(f),
            |_| {},
        );
        assert_eq!(r.best_value, 0.0);
        assert_eq!(r.best_x.unwrap(), vec![0.3, -0.7]);
    }

    #[test]
    fn interruption_and_stall_stop_the_run() {
        let s = PsoSettings {
            particles: 4,
            iterations: 50,
            stall_iterations: Some(3),
            ..PsoSettings::default()
        };
        let r = run(
            &[-1.0],
            &[1.0],
            &s,
            &[],
            |xs| Some(vec![1.0; xs.len()]),
            |_| {},
        );
        assert_eq!(r.stop, PsoStop::Stalled);
        assert_eq!(r.iterations, 3);
        let mut calls = 0;
        let r = run(
            &[-1.0],
            &[1.0],
            &PsoSettings::default(),
            &[],
            |xs| {
                calls += 1;
                (calls < 3).then(|| xs.iter().map(|x| x[0] * x[0]).collect())
            },
            |_| {},
        );
        assert_eq!(r.stop, PsoStop::Interrupted);
        assert_eq!(r.iterations, 1);
        assert!(r.best_x.is_some());
    }
}
