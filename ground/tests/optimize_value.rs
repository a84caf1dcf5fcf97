//! The section-5.3 design value against independent truths, and the optimizer on the lift task.

use std::sync::atomic::AtomicBool;

use fahex_core::model::{Structure, Vehicle};
use fahex_core::Matrix3;
use fahex_ground::optimize::design::DesignClass;
use fahex_ground::optimize::value::{Evaluator, ValueSettings};
use fahex_ground::optimize::{optimize, Config, Progress};
use fahex_ground::optimize::{polish::PolishSettings, pso::PsoSettings};
use fahex_ground::task::Task;

/// The lift task's value by hand. From p = (0, 0, z) at rest with level attitude the motion
/// stays on the z axis, where the Cayley model is linear: ξ_{k+1} = ξ_k + T v_k,
/// v_{k+1} = v_k + T(u_k − G/2) (ξ = z/2, v = ż/2). The z row of ΓΓᵀ is decoupled for the
/// symmetric classes (every rotor has vertical thrust share c = cos β cos γ, and the hover
/// torques cancel), so M_zz = μ m² / (6 c²). The value is then a finite-horizon LQ problem,
/// solved here by a Riccati sweep on the affine state (ξ, v, 1).
fn lift_value_by_hand(v: &Vehicle, c: f64, n: usize, t: f64, mu: f64) -> f64 {
    let r = mu * v.mass * v.mass / (6.0 * c * c);
    let a = Matrix3::new(1.0, t, 0.0, 0.0, 1.0, -t * v.gravity / 2.0, 0.0, 0.0, 1.0);
    let b = fahex_core::Vector3::new(0.0, t, 0.0);
    let q = Matrix3::from_diagonal(&fahex_core::Vector3::new(1.0, 1.0, 0.0));
    let mut p = Matrix3::zeros();
    for _ in 0..n {
        let s = q + p;
        let sb = s * b;
        let denom = r + b.dot(&sb);
        let k = (a.transpose() * sb) / denom;
        p = a.transpose() * s * a - k * (sb.transpose() * a);
    }
    let mut sum = 0.0;
    for z in -10..=10 {
        let x = fahex_core::Vector3::new(f64::from(z) / 2.0, 0.0, 1.0);
        sum += 0.5 * (p * x).dot(&x);
    }
    sum / 21.0
}

#[test]
fn lift_value_matches_the_lq_solution_and_depends_only_on_cos_beta_cos_gamma() {
    let v = Vehicle::table_3_2();
    let stop = AtomicBool::new(false);
    for (n, t) in [(10, 1.0), (20, 0.2)] {
        let settings = ValueSettings::new(n, t, 1.0);
        let ev = Evaluator::new(settings, Task::lift().nmpc_states(t).unwrap()).unwrap();
        for (s, c) in [
            (
                Structure::pctr(&v, 0.3, 0.2).unwrap(),
                0.3f64.cos() * 0.2f64.cos(),
            ),
            (
                Structure::sctr(&v, 0.1, -0.4).unwrap(),
                0.1f64.cos() * 0.4f64.cos(),
            ),
            (Structure::sctr(&v, 0.0, 0.05).unwrap(), 0.05f64.cos()),
        ] {
            let got = ev.evaluate(&s, &stop).unwrap();
            let want = lift_value_by_hand(&v, c, n, t, 1.0);
            assert!(
                (got.mean - want).abs() < 1e-7 * want,
                "N={n}: {} vs {want}",
                got.mean
            );
            assert_eq!(got.not_converged, 0);
            // On this linear problem the Gauss–Newton preconditioner is the exact Hessian, so
            // one quasi-Newton step solves it.
            assert!(got.iterations <= 2 * 21, "{} iterations", got.iterations);
        }
    }
}

#[test]
fn solutions_cannot_be_improved_along_finite_difference_gradients() {
    // Independent of the adjoint gradient the solver uses: central differences of the NMPC
    // rollout cost at the returned inputs are a millionth of those at the start, and stepping
    // along them gains nothing (nonlinear cases: transport and manipulation).
    use fahex_core::nmpc::Rollout;
    use fahex_ground::optimize::value::{optimal_trajectory, problem};
    let v = Vehicle::table_3_2();
    let set = ValueSettings::new(10, 1.0, 1.0);
    let cases = [
        (
            Structure::pctr(&v, 0.19, 0.02).unwrap(),
            Task::transport().states[40],
        ),
        (
            Structure::sctr(&v, 0.0, 0.55).unwrap(),
            Task::manipulation().states[3],
        ),
    ];
    for (s, x) in cases {
        let p = problem(&s, &set).unwrap();
        let x0 = x.nmpc_state(1.0).unwrap();
        let (out, traj) = optimal_trajectory(&p, &x0, &set).unwrap();
        let mut u: [fahex_core::Vector6<f64>; 10] = core::array::from_fn(|k| traj[k].1);
        let mut r = Rollout::<10>::default();
        let j0 = r.run(&p.problem, &x0, &u).unwrap();
        assert!((j0 - out.cost).abs() < 1e-12 * j0);
        let fd = |u: &mut [fahex_core::Vector6<f64>; 10], r: &mut Rollout<10>| {
            let h = 1e-5;
            let mut g = [fahex_core::Vector6::zeros(); 10];
            for k in 0..10 {
                for c in 0..6 {
                    let keep = u[k][c];
                    u[k][c] = keep + h;
                    let jp = r.run(&p.problem, &x0, u).unwrap();
                    u[k][c] = keep - h;
                    let jm = r.run(&p.problem, &x0, u).unwrap();
                    u[k][c] = keep;
                    g[k][c] = (jp - jm) / (2.0 * h);
                }
            }
            g
        };
        let norm =
            |g: &[fahex_core::Vector6<f64>; 10]| g.iter().map(|v| v.amax()).fold(0.0, f64::max);
        let g = fd(&mut u, &mut r);
        let mut hover = [p.problem.hover_input(); 10];
        let g_start = fd(&mut hover, &mut r);
        assert!(
            norm(&g) < 1e-6 * norm(&g_start),
            "{} vs {}",
            norm(&g),
            norm(&g_start)
        );
        // No step along the finite-difference descent direction improves the cost by more
        // than 1e-10 of it: the value is converged far below design-to-design differences.
        for e in 1..12 {
            let t = 10f64.powi(-e);
            let trial: [fahex_core::Vector6<f64>; 10] = core::array::from_fn(|k| u[k] - g[k] * t);
            let jt = r.run(&p.problem, &x0, &trial).unwrap();
            assert!(jt > j0 - 1e-10 * j0, "step {t}: {jt} < {j0}");
        }
        // And the solution beats the hover start by a wide margin.
        assert!(out.cost < 0.9 * r.run(&p.problem, &x0, &hover).unwrap());
    }
}

#[test]
fn tilting_costs_energy_in_every_task() {
    // M = μ(ΓΓᵀ)⁻¹ penalises the hover thrust more the more the rotors are tilted, so a
    // strongly tilted design is worse than a mildly tilted one for all three tasks.
    let v = Vehicle::table_3_2();
    let stop = AtomicBool::new(false);
    let settings = ValueSettings::new(10, 1.0, 1.0);
    for task in [Task::lift(), Task::transport(), Task::manipulation()] {
        let mut states = task.nmpc_states(1.0).unwrap();
        states.truncate(30);
        let ev = Evaluator::new(settings, states).unwrap();
        let mild = ev
            .evaluate(&Structure::pctr(&v, 0.2, 0.1).unwrap(), &stop)
            .unwrap();
        let steep = ev
            .evaluate(&Structure::pctr(&v, 0.9, 0.6).unwrap(), &stop)
            .unwrap();
        assert!(
            mild.mean < steep.mean,
            "{}: {} vs {}",
            task.name,
            mild.mean,
            steep.mean
        );
    }
}

fn small_config(class: DesignClass, task: Task, particles: usize, iterations: usize) -> Config {
    Config {
        class,
        task_spec: task.name.clone(),
        task,
        vehicle: Vehicle::table_3_2(),
        vehicle_spec: "table-3.2".into(),
        value: ValueSettings::new(10, 1.0, 1.0),
        pso: PsoSettings {
            particles,
            iterations,
            seed: 4,
            ..PsoSettings::default()
        },
        beta_range: (-1.0, 1.0),
        gamma_range: (-1.0, 1.0),
        starts: Vec::new(),
        polish: Some(PolishSettings {
            max_evaluations: 150,
            ..PolishSettings::default()
        }),
    }
}

#[test]
fn lift_optimum_is_the_untilted_hexarotor() {
    let stop = AtomicBool::new(false);
    let config = small_config(DesignClass::Pctr, Task::lift(), 6, 6);
    let mut iterations = 0;
    let out = optimize(&config, None, &stop, |p| {
        if let Progress::Iteration { .. } = p {
            iterations += 1
        }
    })
    .unwrap();
    let o = &out.optimum;
    assert_eq!(iterations, 7);
    let (b, g) = (o.beta.unwrap(), o.gamma.unwrap());
    assert!(b.abs() < 1e-3 && g.abs() < 1e-3, "({b}, {g})");
    // The value there is the LQ value of c → 1, and no design beats that bound.
    let bound = lift_value_by_hand(&config.vehicle, 1.0, 10, 1.0, 1.0);
    assert!(o.cost >= bound * (1.0 - 1e-9));
    assert!(o.cost - bound < 1e-5 * bound, "{} vs {bound}", o.cost);
    assert_eq!(o.status, "complete");
    assert_eq!(o.per_state_costs.len(), 21);
    assert_eq!(o.solves as usize, 21 * (o.evaluations - o.rejected));
}

#[test]
fn same_seed_same_optimum() {
    let stop = AtomicBool::new(false);
    let mut config = small_config(DesignClass::Sctr, Task::manipulation(), 4, 2);
    config.polish = None;
    config.task.states.truncate(5);
    let a = optimize(&config, None, &stop, |_| {}).unwrap();
    let b = optimize(&config, None, &stop, |_| {}).unwrap();
    assert_eq!(a.optimum.beta, b.optimum.beta);
    assert_eq!(a.optimum.gamma, b.optimum.gamma);
    assert_eq!(a.optimum.per_state_costs, b.optimum.per_state_costs);
    assert_eq!(a.history.iterations, b.history.iterations);
    config.pso.seed = 5;
    let c = optimize(&config, None, &stop, |_| {}).unwrap();
    assert_ne!(
        a.history.iterations[0].positions,
        c.history.iterations[0].positions
    );
}

#[test]
fn gtr_from_a_symmetric_start_is_at_least_as_good_as_the_start() {
    let v = Vehicle::table_3_2();
    let stop = AtomicBool::new(false);
    let mut task = Task::manipulation();
    task.states.truncate(4);
    let settings = ValueSettings::new(10, 1.0, 1.0);
    let ev = Evaluator::new(settings, task.nmpc_states(1.0).unwrap()).unwrap();
    // The GTR form of a symmetric design is the same structure, hence the same value.
    let sym = DesignClass::Pctr;
    let x = [0.4487, 0.1404];
    let s_sym = sym.structure(&v, &x).unwrap();
    let s_gtr = DesignClass::Gtr.structure(&v, &sym.to_gtr(&x)).unwrap();
    let f_sym = ev.evaluate(&s_sym, &stop).unwrap().mean;
    assert_eq!(f_sym, ev.evaluate(&s_gtr, &stop).unwrap().mean);
    let mut config = small_config(DesignClass::Gtr, task, 4, 2);
    config.starts = vec![sym.to_gtr(&x)];
    config.polish = Some(PolishSettings {
        max_evaluations: 30,
        ..PolishSettings::default()
    });
    let out = optimize(&config, None, &stop, |_| {}).unwrap();
    assert!(out.optimum.cost <= f_sym, "{} > {f_sym}", out.optimum.cost);
    assert!(out.optimum.betas.is_some() && out.optimum.beta.is_none());
}

#[test]
fn interruption_keeps_the_best_so_far() {
    let stop = AtomicBool::new(false);
    let mut config = small_config(DesignClass::Pctr, Task::lift(), 4, 50);
    config.task.states.truncate(3);
    let dir = std::env::temp_dir().join(format!("fahex-opt-int-{}", std::process::id()));
    let out = optimize(&config, Some(&dir), &stop, |p| {
        if let Progress::Iteration { iteration: 2, .. } = p {
            stop.store(true, std::sync::atomic::Ordering::SeqCst);
        }
    })
    .unwrap();
    assert_eq!(out.optimum.status, "interrupted");
    assert_eq!(out.optimum.iterations, 2);
    assert!(out.optimum.cost.is_finite());
    let written: fahex_ground::optimize::Optimum =
        serde_json::from_str(&std::fs::read_to_string(dir.join("optimum.json")).unwrap()).unwrap();
    assert_eq!(written.status, "interrupted");
    assert_eq!(written.cost, out.optimum.cost);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn nmpc_solver_and_gauss_newton_solver_agree() {
    // Two different iterations on the same model and cost: the NMPC's LQ-preconditioned
    // L-BFGS and the dense Gauss–Newton-preconditioned L-BFGS must find the same minima.
    use fahex_ground::optimize::ocp::OcpSettings;
    use fahex_ground::optimize::value::InnerSolver;
    let v = Vehicle::table_3_2();
    let stop = AtomicBool::new(false);
    for (n, t) in [(10, 1.0), (20, 0.2)] {
        for (task, s) in [
            (Task::transport(), Structure::pctr(&v, 0.19, 0.02).unwrap()),
            (
                Task::manipulation(),
                Structure::sctr(&v, 0.0, 0.55).unwrap(),
            ),
        ] {
            let states: Vec<_> = task
                .nmpc_states(t)
                .unwrap()
                .into_iter()
                .step_by(7)
                .collect();
            let a = ValueSettings::new(n, t, 1.0);
            let b = ValueSettings {
                solver: InnerSolver::GaussNewton(OcpSettings::default()),
                ..a
            };
            let va = Evaluator::new(a, states.clone())
                .unwrap()
                .evaluate(&s, &stop)
                .unwrap();
            let vb = Evaluator::new(b, states)
                .unwrap()
                .evaluate(&s, &stop)
                .unwrap();
            assert_eq!((va.not_converged, vb.not_converged), (0, 0));
            for (x, y) in va.per_state.iter().zip(&vb.per_state) {
                assert!(
                    (x - y).abs() < 1e-10 * x,
                    "{}, N = {n}: {x} vs {y}",
                    task.name
                );
            }
        }
    }
}
