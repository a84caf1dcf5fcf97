//! Chapter 3 reproduction targets (docs/reproduction.md) and hover feasibility.

use core::f64::consts::PI;

use fahex_core::alloc::{seed_hover_margin, Allocator};
use fahex_core::manipulability::{dme_axes, dmm, gamma, gamma_gamma_t_sqrt};
use fahex_core::model::{planarize, Structure, Vehicle};
use fahex_core::Vector3;

fn w_d(s: &Structure) -> f64 {
    dmm(&gamma(s, &Vector3::zeros()).unwrap()).unwrap().w_d
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs()
}

#[test]
fn kaufman_unit_w_d() {
    let w = w_d(&Structure::kaufman(&Vehicle::unit()).unwrap());
    assert!((w - 5.7768).abs() < 5e-5, "w_d = {w}");
}

#[test]
fn okuma_unit_w_d_and_its_planar_equivalent() {
    let s = Structure::okuma(&Vehicle::unit()).unwrap();
    let w = w_d(&s);
    assert!((w - 2.8284).abs() < 5e-5, "w_d = {w}");
    let p = planarize(&s).unwrap();
    assert!(rel(w_d(&p.structure), w) < 1e-12);
    // Isotropic: three equal translational and three nearly equal rotational semi-axes.
    let axes = dme_axes(&gamma(&s, &Vector3::zeros()).unwrap()).unwrap();
    let mut l: [f64; 6] = core::array::from_fn(|i| axes[i].length);
    l.sort_by(f64::total_cmp);
    assert!(rel(l[0], l[2]) < 0.03 && rel(l[3], l[5]) < 0.03, "{l:?}");
}

#[test]
fn table_3_2_optimum() {
    let v = Vehicle::table_3_2();
    let s = Structure::sctr(&v, 0.0, 0.8148).unwrap();
    let g = gamma(&s, &Vector3::zeros()).unwrap();
    let w = dmm(&g).unwrap().w_d;
    assert!(rel(w, 1.43e6) < 3.5e-3, "w_d = {w}");
    let root = gamma_gamma_t_sqrt(&g).unwrap();
    // Printed as 2.0, 2.0, 2.667, 60.35, 60.35, 36.77: half a unit of the last digit.
    let want = [
        (2.0, 0.05),
        (2.0, 0.05),
        (2.667, 5e-4),
        (60.35, 5e-3),
        (60.35, 5e-3),
        (36.77, 5e-3),
    ];
    for i in 0..6 {
        for j in 0..6 {
            if i == j {
                let (x, tol) = want[i];
                assert!(
                    (root[(i, i)] - x).abs() < tol,
                    "({i},{i}) = {}",
                    root[(i, i)]
                );
            } else {
                assert!(root[(i, j)].abs() < 1e-9, "({i},{j}) = {}", root[(i, j)]);
            }
        }
    }
}

#[test]
fn table_3_2_optimum_is_the_constrained_maximum() {
    // Over both classes and a grid of tilt angles, no structure satisfying the seed's hover
    // constraint beats β = 0 with γ on the constraint boundary, and that γ is 0.8148.
    let v = Vehicle::table_3_2();
    let gamma_star = libm::acos(v.mass * v.gravity / (3.0 * v.f_max));
    assert!((gamma_star - 0.8148).abs() < 5e-5, "gamma* = {gamma_star}");
    let best = w_d(&Structure::sctr(&v, 0.0, gamma_star).unwrap());
    let n = 48;
    for pctr in [false, true] {
        for i in 0..=n {
            for j in 0..=n {
                let b = -1.2 + 2.4 * i as f64 / n as f64;
                let g = -1.2 + 2.4 * j as f64 / n as f64;
                if seed_hover_margin(&v, b, g).unwrap() < 0.0 {
                    continue;
                }
                let s = if pctr {
                    Structure::pctr(&v, b, g)
                } else {
                    Structure::sctr(&v, b, g)
                };
                let w = w_d(&s.unwrap());
                assert!(
                    w <= best * (1.0 + 1e-12),
                    "({b}, {g}, pctr {pctr}): {w} > {best}"
                );
            }
        }
    }
    // The constraint is active: just beyond the boundary w_d keeps growing.
    assert!(w_d(&Structure::sctr(&v, 0.0, gamma_star + 0.01).unwrap()) > best);
}

#[test]
fn simulation_4b_w_d() {
    let w = w_d(&Structure::pctr(&Vehicle::table_3_2(), PI / 10.0, 0.0).unwrap());
    assert!(rel(w, 1.14e5) < 5e-3, "w_d = {w}");
}

#[test]
fn hover_constraint_active_at_the_optimum() {
    let v = Vehicle::table_3_2();
    let lift = v.mass * v.gravity / (3.0 * libm::cos(0.8148));
    assert!(rel(lift, v.f_max) < 1e-4, "mG/(3 cos γ) = {lift}");
    let m = seed_hover_margin(&v, 0.0, 0.8148).unwrap();
    assert!(m.abs() < 1e-4);
    // The general test: equal hover thrusts f_max/2, well inside [0, f_max].
    let h = Allocator::new(&Structure::sctr(&v, 0.0, 0.8148).unwrap())
        .unwrap()
        .hover();
    assert!(h.feasible());
    for f in h.thrusts {
        assert!(rel(f, lift / 2.0) < 1e-12);
    }
    assert!(rel(h.margin, lift / 2.0) < 1e-12);
}
