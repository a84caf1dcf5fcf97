//! Tests of the vehicle, structure and trajectory files.

use super::*;
use crate::alloc::allocation_matrix;

const TABLE: &str = "mass_kg = 0.63\ninertia_kg_m2 = [2.5e-3, 2.5e-3, 4.6e-3]\narm_m = 0.11\n\
                     kappa_m = 0.016\nf_max_n = 3\n";

fn err_field(r: Result<impl fmt::Debug, InputError>) -> (Option<String>, String) {
    let e = r.unwrap_err();
    (e.field.clone(), e.to_string())
}

#[test]
fn trajectory_file_round_trip_and_errors() {
    let wps = [
        Waypoint::new(0.0, [0.0, 0.0, 0.8], [0.0, 0.0, 0.0]),
        Waypoint::new(1.5, [0.5, -0.25, 1.0], [0.1, -0.2, 0.3]),
        Waypoint::new(3.0, [1.0, 0.0, 0.8], [0.0, 0.0, 1e-17]),
    ];
    let text = trajectory_to_toml(&wps);
    assert_eq!(parse_trajectory(&text, "t.toml").unwrap(), wps);
    let level = "[[trajectory]]\nt_s = 0\nposition_m = [0, 0, 1]\n\
                 [[trajectory]]\nt_s = 2\nposition_m = [1, 0, 1]\n";
    assert_eq!(
        parse_trajectory(level, "t.toml").unwrap()[1].rpy_rad,
        [0.0; 3]
    );
    let cases = [
        (
            "[[trajectory]]\nt_s = 0\nposition_m = [0, 0, 1]\n",
            "trajectory",
        ),
        (
            "[[trajectory]]\nt_s = 1\nposition_m = [0, 0, 1]\n\
             [[trajectory]]\nt_s = 1\nposition_m = [0, 0, 1]\n",
            "trajectory[1].t_s",
        ),
        (
            "[[trajectory]]\nt_s = 0\nposition_m = [0, 0, 1]\n\
             [[trajectory]]\nt_s = 1\nposition_m = [0, nan, 1]\n",
            "trajectory[1].position_m",
        ),
        (
            "[[trajectory]]\nt_s = 0\nposition_m = [0, 0, 1]\nrpy_rad = [inf, 0, 0]\n\
             [[trajectory]]\nt_s = 1\nposition_m = [0, 0, 1]\n",
            "trajectory[0].rpy_rad",
        ),
    ];
    for (src, field) in cases {
        let (f, msg) = err_field(parse_trajectory(src, "t.toml"));
        assert_eq!(f.as_deref(), Some(field), "{msg}");
        assert!(msg.starts_with("t.toml: "), "{msg}");
    }
    let (_, msg) = err_field(parse_trajectory(
        "[[trajectory]]\nt_s = 0\nspeed = 1\n",
        "t.toml",
    ));
    assert!(msg.contains("speed"), "{msg}");
}

#[test]
fn vehicle_file_matches_the_preset() {
    assert_eq!(
        parse_vehicle(TABLE, "v.toml").unwrap(),
        Vehicle::table_3_2()
    );
    let full = "mass_kg = 0.63\ninertia_kg_m2 = [[2.5e-3, 0, 0], [0, 2.5e-3, 0], [0, 0, 4.6e-3]]\n\
                arm_m = 0.11\nkappa_m = 0.016\nf_max_n = 3.0\nf_min_n = 0\ngravity_m_s2 = 9.8\n";
    assert_eq!(parse_vehicle(full, "v.toml").unwrap(), Vehicle::table_3_2());
}

#[test]
fn vehicle_errors_name_the_field() {
    let cases = [
        (TABLE.replace("0.63", "-1"), "mass_kg", "must be positive"),
        (
            TABLE.replace("0.63", "\"heavy\""),
            "mass_kg",
            "invalid type",
        ),
        (TABLE.replace("arm_m = 0.11\n", ""), "arm_m", "missing"),
        (format!("{TABLE}colour = 1\n"), "colour", "unknown field"),
        (
            TABLE.replace("[2.5e-3, 2.5e-3, 4.6e-3]", "[1, 2]"),
            "inertia_kg_m2",
            "expected [I_xx, I_yy, I_zz]",
        ),
        (
            TABLE.replace("[2.5e-3, 2.5e-3, 4.6e-3]", "[1, -2, 3]"),
            "inertia_kg_m2",
            "symmetric positive definite",
        ),
        (
            format!("{TABLE}f_min_n = 5\n"),
            "f_max_n",
            "lower thrust limit",
        ),
    ];
    for (src, field, reason) in cases {
        let (f, msg) = err_field(parse_vehicle(&src, "v.toml"));
        assert_eq!(f.as_deref(), Some(field), "{msg}");
        assert!(msg.contains(reason), "{msg}");
        assert!(
            msg.starts_with(&format!("v.toml: field `{field}`: ")),
            "{msg}"
        );
        assert!(!msg.contains('\n'));
    }
}

#[test]
fn syntax_errors_give_the_line() {
    let e = parse_vehicle("mass_kg = 0.63\narm_m 0.11\n", "v.toml").unwrap_err();
    assert!(e.field.is_none());
    let msg = e.to_string();
    assert!(msg.starts_with("v.toml: line 2, column"), "{msg}");
    assert!(!msg.contains('\n'));
}

#[test]
fn class_structure_file() {
    let v = Vehicle::table_3_2();
    let s = parse_structure("class = \"pctr\"\nbeta = 0.3\ngamma = 0.1\n", &v, "s.toml").unwrap();
    assert_eq!(s, Structure::pctr(&v, 0.3, 0.1).unwrap());
    let (f, msg) = err_field(parse_structure(
        "class = \"sctr\"\nbeta = 2\ngamma = 0\n",
        &v,
        "s.toml",
    ));
    assert_eq!(f.as_deref(), Some("beta"), "{msg}");
    let (f, _) = err_field(parse_structure(
        "class = \"xctr\"\nbeta = 0\ngamma = 0\n",
        &v,
        "s.toml",
    ));
    assert_eq!(f.as_deref(), Some("class"));
    let (f, _) = err_field(parse_structure(
        "class = \"sctr\"\nbeta = 0\n",
        &v,
        "s.toml",
    ));
    assert_eq!(f.as_deref(), Some("gamma"));
}

fn rotor_file(s: &Structure, use_rot: bool) -> String {
    let mut out = String::new();
    for r in &s.rotors {
        let p = r.pos;
        out += &format!("[[rotors]]\npos = [{}, {}, {}]\n", p.x, p.y, p.z);
        if use_rot {
            let m = r.rot;
            out += "rot = [";
            for i in 0..3 {
                out += &format!("[{}, {}, {}], ", m[(i, 0)], m[(i, 1)], m[(i, 2)]);
            }
            out += "]\n";
        } else {
            let a = r.axis();
            out += &format!("axis = [{}, {}, {}]\n", a.x, a.y, a.z);
        }
        out += &format!("spin = {}\n", r.spin);
    }
    out
}

#[test]
fn rotor_structure_file_round_trips_the_allocation() {
    let v = Vehicle::table_3_2();
    let s = Structure::sctr(&v, 0.2, -0.5)
        .unwrap()
        .slid(&[0.1, 0.0, -0.1, 0.2, 0.0, 0.05]);
    for use_rot in [false, true] {
        let back = parse_structure(&rotor_file(&s, use_rot), &v, "s.toml").unwrap();
        let d = (allocation_matrix(&back) - allocation_matrix(&s)).norm();
        assert!(d < 1e-12, "{d}");
    }
}

#[test]
fn rotor_errors_name_the_rotor() {
    let v = Vehicle::table_3_2();
    let good = rotor_file(&Structure::okuma(&v).unwrap(), false);
    let mut parts: Vec<String> = good.split("[[rotors]]\n").map(str::to_owned).collect();
    // parts[0] is empty; rotor i is parts[i + 1].
    let build = |parts: &[String]| parts.join("[[rotors]]\n");
    let mut bad = parts.clone();
    bad[3] = bad[3].replace("spin = 1", "spin = 3");
    let (f, msg) = err_field(parse_structure(&build(&bad), &v, "s.toml"));
    assert_eq!(f.as_deref(), Some("rotors[2].spin"), "{msg}");
    let mut bad = parts.clone();
    bad[2] = bad[2].replace("pos = ", "colour = 1\npos = ");
    let (f, msg) = err_field(parse_structure(&build(&bad), &v, "s.toml"));
    assert_eq!(f.as_deref(), Some("rotors[1].colour"), "{msg}");
    let mut bad = parts.clone();
    bad[5] = bad[5].replace("axis = [", "axis = [0, ");
    let (f, msg) = err_field(parse_structure(&build(&bad), &v, "s.toml"));
    assert_eq!(f.as_deref(), Some("rotors[4].axis"), "{msg}");
    parts.pop();
    let (f, msg) = err_field(parse_structure(&build(&parts), &v, "s.toml"));
    assert_eq!(f.as_deref(), Some("rotors"), "{msg}");
    assert!(msg.contains("found 5"));
}

#[test]
fn specs() {
    let v = Vehicle::table_3_2();
    assert_eq!(vehicle_from_spec("unit").unwrap(), Vehicle::unit());
    assert_eq!(
        structure_from_spec("sctr:0,0.8148", &v).unwrap(),
        Structure::sctr(&v, 0.0, 0.8148).unwrap()
    );
    assert_eq!(
        structure_from_spec("pctr: 0.3 , -0.1", &v).unwrap(),
        Structure::pctr(&v, 0.3, -0.1).unwrap()
    );
    let e = structure_from_spec("sctr:abc", &v).unwrap_err();
    assert_eq!(e.origin, "--structure");
    let e = structure_from_spec("sctr:0,1.7", &v).unwrap_err();
    assert_eq!(e.field.as_deref(), Some("gamma"));
    let e = vehicle_from_spec("/nonexistent/v.toml").unwrap_err();
    assert!(e
        .to_string()
        .starts_with("/nonexistent/v.toml: cannot read"));
}

#[test]
fn renamed_keys_are_found_by_their_dotted_path() {
    const RENAMED: &[RenamedKey] = &[
        (
            "fallback.integral_limit_mps2",
            "fallback.integral_limit_m_s2",
        ),
        ("top_mps", "top_m_s"),
    ];
    let old = "[fallback]\nintegral_limit_mps2 = 2.0\n";
    assert_eq!(renamed_key(old, RENAMED), Some(RENAMED[0]));
    assert_eq!(renamed_key("top_mps = 1\n", RENAMED), Some(RENAMED[1]));
    // The new key, the old name in another table, a value where a table was, text that
    // does not parse: none.
    for text in [
        "[fallback]\nintegral_limit_m_s2 = 2.0\n",
        "[observer]\nintegral_limit_mps2 = 2.0\n",
        "fallback = 1\n",
        "not toml [",
    ] {
        assert_eq!(renamed_key(text, RENAMED), None, "{text}");
    }
    // A table under the old name is the old key too.
    assert_eq!(renamed_key("[top_mps]\ny = 1\n", RENAMED), Some(RENAMED[1]));
}

#[test]
fn toml_errors_name_the_path_serde_read() {
    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Leg {
        at_s: f64,
        position_m: [f64; 3],
    }
    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Plan {
        #[serde(default)]
        name: String,
        legs: Vec<Leg>,
    }
    let ok: Plan = from_toml("[[legs]]\nat_s = 1\nposition_m = [0, 0, 1]\n", "p.toml").unwrap();
    assert_eq!(ok.legs.len(), 1);
    let two =
        |second: &str| format!("[[legs]]\nat_s = 1.0\nposition_m = [0, 0, 1]\n[[legs]]\n{second}");
    // A wrong type inside the second table of an array: its element path and line.
    let (f, msg) = err_field(from_toml::<Plan>(
        &two("at_s = 2.0\nposition_m = [0, true, 1]\n"),
        "p.toml",
    ));
    assert_eq!(f.as_deref(), Some("legs[1].position_m[1]"), "{msg}");
    assert!(
        msg.starts_with("p.toml: field `legs[1].position_m[1]`: invalid type"),
        "{msg}"
    );
    assert!(msg.ends_with("(line 6)"), "{msg}");
    // An unknown key, by its full path.
    let (f, msg) = err_field(from_toml::<Plan>(
        &two("at_s = 2.0\nposition_m = [0, 0, 1]\nyaw = 1\n"),
        "p.toml",
    ));
    assert_eq!(f.as_deref(), Some("legs[1].yaw"), "{msg}");
    // A missing key: the table it is missing from.
    let (f, msg) = err_field(from_toml::<Plan>(&two("at_s = 2.0\n"), "p.toml"));
    assert_eq!(f.as_deref(), Some("legs[1]"), "{msg}");
    assert!(msg.contains("position_m"), "{msg}");
    // A syntax error has no field: the line and column.
    let (f, msg) = err_field(from_toml::<Plan>("name = \"a\"\nlegs = [\n", "p.toml"));
    assert_eq!(f, None, "{msg}");
    assert!(msg.starts_with("p.toml: line "), "{msg}");
}
