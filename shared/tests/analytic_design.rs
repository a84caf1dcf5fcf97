//! Section 4.3.2: maximising w_d over the tilt angles under the hover constraint, checked
//! against a fine grid, the Lagrange condition of synthetic objectives, and the seed's optimum.

use fahex_core::analytic::{maximize, AnalyticError, DesignOptions, HoverConstraint};
use proptest::prelude::*;

mod analytic_common;
use analytic_common::{ggt_at_zq, w_d, Class, F_MAX, G, MASS};

#[test]
fn hover_constraint_values_and_errors() {
    let h = HoverConstraint::new(MASS, G, F_MAX).unwrap();
    assert!((h.cos_min() - 0.686).abs() < 1e-15);
    assert!((h.max_tilt() - 0.686f64.acos()).abs() < 1e-15);
    assert!(h.is_feasible(0.0, 0.0));
    assert!(!h.is_feasible(0.0, 0.82));
    assert_eq!(
        HoverConstraint::new(3.0, G, F_MAX),
        Err(AnalyticError::Infeasible)
    );
    assert_eq!(
        HoverConstraint::new(-1.0, G, F_MAX),
        Err(AnalyticError::NotPositive)
    );
    assert_eq!(
        HoverConstraint::new(MASS, f64::NAN, F_MAX),
        Err(AnalyticError::NonFinite)
    );
    assert_eq!(
        HoverConstraint::from_cos_min(1.0),
        Err(AnalyticError::Infeasible)
    );
}

proptest! {
    #[test]
    fn boundary_points_lie_on_the_boundary(c in 0.05..0.99f64, phi in -7.0..7.0f64) {
        let h = HoverConstraint::from_cos_min(c).unwrap();
        let (b, g) = h.boundary_point(phi);
        prop_assert!(h.slack(b, g) >= 0.0);
        prop_assert!(h.slack(b, g) < 1e-14);
        // Direction preserved.
        let rho = (b * b + g * g).sqrt();
        prop_assert!((b - rho * phi.cos()).abs() < 1e-12 && (g - rho * phi.sin()).abs() < 1e-12);
    }

    #[test]
    fn linear_objective_meets_the_lagrange_condition(c in 0.2..0.95f64, a in 0.2..3.0f64, d in -3.0..3.0f64) {
        // max a·β + d·γ on cos β cos γ ≥ c: on the boundary with ∇f ∥ ∇h, i.e.
        // a·cos β sin γ = d·sin β cos γ, and ∇f pointing outward.
        let h = HoverConstraint::from_cos_min(c).unwrap();
        let o = maximize(|b, g| a * b + d * g, &h, &DesignOptions::default()).unwrap();
        prop_assert!(o.on_boundary);
        let lagrange = a * o.beta.cos() * o.gamma.sin() - d * o.beta.sin() * o.gamma.cos();
        // A search on function values resolves a smooth maximum to ~√ε ≈ 1e-8 rad.
        prop_assert!(lagrange.abs() < 1e-6, "{lagrange}");
        prop_assert!(o.beta * a > 0.0 || a == 0.0);
        prop_assert!((o.value - (a * o.beta + d * o.gamma)).abs() < 1e-15);
    }
}

#[test]
fn interior_maximum_is_found() {
    let h = HoverConstraint::from_cos_min(0.5).unwrap();
    let o = maximize(
        |b, g| -(b - 0.1).powi(2) - 2.0 * (g + 0.2).powi(2),
        &h,
        &DesignOptions::default(),
    )
    .unwrap();
    assert!(!o.on_boundary);
    assert!(
        (o.beta - 0.1).abs() < 1e-6 && (o.gamma + 0.2).abs() < 1e-6,
        "{o:?}"
    );
}

#[test]
fn nan_objective_is_refused_and_options_checked() {
    let h = HoverConstraint::from_cos_min(0.5).unwrap();
    assert_eq!(
        maximize(|_, _| f64::NAN, &h, &DesignOptions::default()),
        Err(AnalyticError::NonFinite)
    );
    let bad = DesignOptions {
        grid: 0,
        ..DesignOptions::default()
    };
    assert_eq!(
        maximize(|b, _| b, &h, &bad),
        Err(AnalyticError::NotPositive)
    );
}

fn fine_grid_max(class: Class, h: &HoverConstraint, step: f64) -> (f64, f64, f64) {
    let lim = h.max_tilt();
    let n = (2.0 * lim / step).ceil() as i32;
    let mut best = (0.0, 0.0, 0.0);
    for i in 0..=n {
        let b = -lim + i as f64 * step;
        for j in 0..=n {
            let g = -lim + j as f64 * step;
            if h.is_feasible(b, g) {
                let w = w_d(class, b, g);
                if w > best.0 {
                    best = (w, b, g);
                }
            }
        }
    }
    best
}

#[test]
fn table_3_2_optimum_for_both_classes() {
    let h = HoverConstraint::new(MASS, G, F_MAX).unwrap();
    let gamma_star = h.max_tilt(); // β = 0 on the boundary: γ = acos(mG/(3 f_max)) = 0.81482
    assert!((gamma_star - 0.8148).abs() < 1e-4);
    for class in [Class::Sctr, Class::Pctr] {
        let o = maximize(|b, g| w_d(class, b, g), &h, &DesignOptions::default()).unwrap();
        assert!(o.on_boundary);
        assert!(o.beta.abs() < 1e-4, "{class:?}: {o:?}");
        assert!((o.gamma - gamma_star).abs() < 1e-4, "{class:?}: {o:?}");
        assert!((o.value - 1.43e6).abs() < 0.005e6, "{class:?}: {o:?}");
        // (ΓΓᵀ)^½ = diag(2.0, 2.0, 2.667, 60.35, 60.35, 36.77) at the optimum.
        let s = ggt_at_zq(class, o.beta, o.gamma).diagonal().map(f64::sqrt);
        let expect = [2.0, 2.0, 2.667, 60.35, 60.35, 36.77];
        for i in 0..6 {
            assert!(
                (s[i] - expect[i]).abs() < 0.005 * expect[i],
                "{class:?} σ{i} = {}",
                s[i]
            );
        }
        // No point of a fine grid beats it, and the grid's best is next to it.
        let step = 0.004;
        let (gw, gb, gg) = fine_grid_max(class, &h, step);
        assert!(
            gw <= o.value * (1.0 + 1e-12),
            "{class:?}: grid {gw} at ({gb}, {gg}) beats {o:?}"
        );
        assert!((gb - o.beta).abs() <= 2.0 * step && (gg - o.gamma).abs() <= 2.0 * step);
    }
}
