//! The hexarotor form (4.14) built from the model's structures, checked against Γ rebuilt here
//! from Definitions 3.2/3.3, and the DMM design of Section 4.3.2 through the model.

use std::f64::consts::PI;

use fahex_core::analytic::{
    optimize_dmm, structure_dmm, AnalyticError, DesignOptions, ErrorCoords, HexarotorLaw,
    TiltFamily,
};
use fahex_core::model::{Structure, Vehicle};
use nalgebra::{Rotation3, Vector3, Vector6};

mod analytic_common;
use analytic_common::{ggt_at_zq, w_d, Class};

fn sim4_state() -> (nalgebra::Matrix3<f64>, Vector3<f64>, Vector6<f64>) {
    let r = Rotation3::from_axis_angle(&Vector3::x_axis(), PI / 8.0)
        * Rotation3::from_axis_angle(&Vector3::y_axis(), PI / 10.0);
    (
        *r.matrix(),
        Vector3::new(1.0, 2.0, -0.5),
        Vector6::new(2.0, 0.0, 0.5, 0.0, 0.0, 0.0),
    )
}

#[test]
fn law_matches_the_independent_gamma() {
    let v = Vehicle::table_3_2();
    for (family, class, b, g) in [
        (TiltFamily::Sctr, Class::Sctr, 0.0, 0.8148),
        (TiltFamily::Pctr, Class::Pctr, PI / 10.0, 0.0),
        (TiltFamily::Sctr, Class::Sctr, 0.3, 0.5),
        (TiltFamily::Pctr, Class::Pctr, -0.4, 0.2),
    ] {
        let s = family.structure(&v, b, g).unwrap();
        let h = HexarotorLaw::new(&s, 0.1).unwrap();
        let want = ggt_at_zq(class, b, g);
        let got = h.gamma_gamma_t();
        assert!(
            (got - want).norm() < 1e-9 * want.norm(),
            "{family:?} {b} {g}"
        );
        assert!((structure_dmm(&s).unwrap() - w_d(class, b, g)).abs() < 1e-9 * w_d(class, b, g));
        // Γ⁻¹ really inverts Γ.
        let u = Vector6::new(0.3, -0.2, 1.0, 5.0, -3.0, 2.0);
        assert!((h.gamma() * h.thrusts(&u) - u).norm() < 1e-9 * u.norm());
        if family == TiltFamily::Pctr || b == 0.0 {
            assert!(h.special_point().norm() < 1e-12);
        } else {
            assert!(h.special_point().z.abs() > 1e-4);
        }
    }
}

#[test]
fn simulation_4a_4b_values_through_the_model() {
    let v = Vehicle::table_3_2();
    let (r, p, tw) = sim4_state();
    for (s, expect) in [
        (Structure::sctr(&v, 0.0, 0.8148).unwrap(), 5.75),
        (Structure::pctr(&v, PI / 10.0, 0.0).unwrap(), 6.99),
    ] {
        let h = HexarotorLaw::new(&s, 0.1).unwrap();
        let (pq, twq) = h.to_special_point(&r, &p, &tw);
        let u = h.law().evaluate(&r, &pq, &twq).unwrap().value;
        assert!((u - expect).abs() < 0.005, "U = {u}, want {expect}");
    }
}

#[test]
fn special_point_frame_conversions_are_consistent() {
    // Moving the origin by a constant body offset: v_q = v + ω × p_cq, and accelerations map
    // by the same constant matrix, so accel_to_com inverts the forward map.
    let v = Vehicle::table_3_2();
    let h = HexarotorLaw::new(&TiltFamily::Sctr.structure(&v, 0.35, 0.6).unwrap(), 0.1).unwrap();
    let d = h.special_point();
    let (r, p, tw) = sim4_state();
    let (pq, twq) = h.to_special_point(&r, &p, &tw);
    assert!((pq - (p + r * d)).norm() < 1e-15);
    let w = Vector3::new(tw[3], tw[4], tw[5]);
    assert!(
        (twq.fixed_rows::<3>(0) - (Vector3::new(tw[0], tw[1], tw[2]) + w.cross(&d))).norm() < 1e-15
    );
    let a_com = Vector6::new(0.1, -0.4, 0.3, 2.0, -1.0, 0.5);
    let dw = Vector3::new(a_com[3], a_com[4], a_com[5]);
    let a_q = Vector6::new(
        a_com[0] + dw.cross(&d).x,
        a_com[1] + dw.cross(&d).y,
        a_com[2] + dw.cross(&d).z,
        dw.x,
        dw.y,
        dw.z,
    );
    assert!((h.accel_to_com(&a_q) - a_com).norm() < 1e-14);
    let _ = ErrorCoords::from_pose(&r, &pq).unwrap();
}

#[test]
fn table_3_2_design_through_the_model() {
    let v = Vehicle::table_3_2();
    let gamma_star = (v.mass * v.gravity / (3.0 * v.f_max)).acos();
    for family in [TiltFamily::Sctr, TiltFamily::Pctr] {
        let o = optimize_dmm(&v, family, &DesignOptions::default()).unwrap();
        assert!(o.on_boundary);
        assert!(
            o.beta.abs() < 1e-4 && (o.gamma - gamma_star).abs() < 1e-4,
            "{o:?}"
        );
        assert!((o.gamma - 0.8148).abs() < 1e-4);
        assert!((o.w_d - 1.43e6).abs() < 0.005e6);
        let diag = o.gamma_gamma_t.diagonal().map(f64::sqrt);
        assert!(
            (diag[3] - 60.35).abs() < 0.01 && (diag[5] - 36.77).abs() < 0.01,
            "{diag}"
        );
        assert!(
            (o.gamma_gamma_t - nalgebra::Matrix6::from_diagonal(&o.gamma_gamma_t.diagonal()))
                .norm()
                < 1e-6
        );
    }
}

#[test]
fn design_errors() {
    let mut v = Vehicle::table_3_2();
    v.f_max = 1.0; // mG/3 = 2.06 N > f_max: cannot hover
    assert_eq!(
        optimize_dmm(&v, TiltFamily::Sctr, &DesignOptions::default()),
        Err(AnalyticError::Infeasible)
    );
    v.mass = -1.0;
    assert!(matches!(
        optimize_dmm(&v, TiltFamily::Sctr, &DesignOptions::default()),
        Err(AnalyticError::Structure(_))
    ));
    let s = Structure::sctr(&Vehicle::table_3_2(), 0.0, 0.0).unwrap(); // parallel rotors
    assert_eq!(
        HexarotorLaw::new(&s, 0.1),
        Err(AnalyticError::NotFullyActuated)
    );
}
