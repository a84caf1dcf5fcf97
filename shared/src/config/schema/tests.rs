//! The declaration read back: units, ranges and paths of a small declared file.

use super::*;
use proptest::prelude::*;
use serde::{Deserialize, Serialize};
use std::vec;

#[derive(Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
struct Inner {
    /// A share.
    #[schemars(transform = fraction)]
    share: f64,
    /// An angle without a suffix.
    #[schemars(extend("unit" = "rad"))]
    tilt: f64,
}

#[derive(Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
struct Demo {
    /// A period.
    #[schemars(transform = positive)]
    period_s: f64,
    /// Bounds that may be off.
    #[schemars(transform = infinite, extend("unit" = ["m/s²", "rad/s²"]))]
    bound: [f64; 2],
    /// A closed range.
    #[schemars(range(min = -1, max = 1))]
    gain_per_s: f64,
    /// An optional array of non-negative values.
    #[schemars(transform = non_negative)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    weights: Option<[f64; 2]>,
    /// One of a few values.
    #[schemars(extend("enum" = [10, 20]))]
    horizon: u32,
    /// A table.
    inner: Inner,
    /// A list of tables.
    list: Vec<Inner>,
}

fn demo() -> toml::Value {
    toml::Value::try_from(Demo {
        period_s: 0.05,
        bound: [-0.5, f64::INFINITY],
        gain_per_s: 0.5,
        weights: Some([1.0, 0.0]),
        horizon: 20,
        inner: Inner {
            share: 0.5,
            tilt: 0.1,
        },
        list: vec![
            Inner {
                share: 1.0,
                tilt: 0.0,
            },
            Inner {
                share: 0.2,
                tilt: 0.0,
            },
        ],
    })
    .unwrap()
}

fn root() -> Value {
    declared::<Demo>(&demo())
}

/// `demo()` with the number at `path` replaced.
fn with(path: &str, x: toml::Value) -> toml::Value {
    let mut v = demo();
    let mut slot = &mut v;
    for (key, index) in path_parts(path) {
        slot = slot.get_mut(key).unwrap();
        if let Some(i) = index {
            slot = slot.get_mut(i).unwrap();
        }
    }
    *slot = x;
    v
}

fn refusal(path: &str, x: f64) -> RangeError {
    check(&root(), &with(path, toml::Value::Float(x))).unwrap_err()
}

#[test]
fn suffixes_name_units_longest_first() {
    assert_eq!(suffix_unit("max_rate_rad_s"), Some("rad/s"));
    assert_eq!(suffix_unit("max_angular_accel_rad_s2"), Some("rad/s²"));
    assert_eq!(suffix_unit("takeoff_ramp_m_s3"), Some("m/s³"));
    assert_eq!(suffix_unit("land_speed_m_s"), Some("m/s"));
    assert_eq!(suffix_unit("inertia_kg_m2"), Some("kg·m²"));
    assert_eq!(suffix_unit("attitude_gain_per_s"), Some("1/s"));
    assert_eq!(suffix_unit("rate_hz"), Some("Hz"));
    assert_eq!(suffix_unit("f_max_n"), Some("N"));
    assert_eq!(suffix_unit("mu"), None);
}

#[test]
fn units_come_from_suffix_or_declaration() {
    let r = root();
    assert_eq!(unit_at(&r, "period_s").as_deref(), Some("s"));
    assert_eq!(unit_at(&r, "gain_per_s").as_deref(), Some("1/s"));
    assert_eq!(unit_at(&r, "bound[0]").as_deref(), Some("m/s²"));
    assert_eq!(unit_at(&r, "bound[1]").as_deref(), Some("rad/s²"));
    assert_eq!(unit_at(&r, "bound").as_deref(), Some("m/s², rad/s²"));
    assert_eq!(unit_at(&r, "inner.tilt").as_deref(), Some("rad"));
    assert_eq!(unit_at(&r, "inner.share").as_deref(), Some("1"));
    assert_eq!(unit_at(&r, "nothing"), None);
    assert!(infinite_ok(&r, "bound[1]"));
    assert!(!infinite_ok(&r, "period_s"));
    // The defaults are this file's, infinities spelled as TOML does.
    assert_eq!(
        property(&r, "inner").unwrap()["properties"]["share"]["default"],
        0.5
    );
    assert_eq!(r["properties"]["bound"]["default"][1], "inf");
}

#[test]
fn refusals_name_the_path_and_the_range() {
    assert!(check(&root(), &demo()).is_ok());
    let e = refusal("period_s", 0.0);
    assert_eq!(
        (e.field.as_str(), e.reason.as_str()),
        ("period_s", "must be positive and finite")
    );
    assert_eq!(refusal("period_s", f64::INFINITY).field, "period_s");
    let e = refusal("gain_per_s", 1.5);
    assert_eq!(e.reason, "must be in [-1, 1] 1/s");
    let e = refusal("bound[0]", f64::NAN);
    assert_eq!(
        (e.field.as_str(), e.reason.as_str()),
        ("bound[0]", "must be a number, not NaN")
    );
    let e = refusal("weights[1]", -1.0);
    assert_eq!(
        (e.field.as_str(), e.reason.as_str()),
        ("weights[1]", "must be non-negative and finite")
    );
    let e = refusal("list[1].share", 0.0);
    assert_eq!(
        (e.field.as_str(), e.reason.as_str()),
        ("list[1].share", "must be in (0, 1]")
    );
    assert_eq!(refusal("inner.tilt", f64::NEG_INFINITY).field, "inner.tilt");
    let e = check(&root(), &with("horizon", toml::Value::Integer(15))).unwrap_err();
    assert_eq!(
        (e.field.as_str(), e.reason.as_str()),
        ("horizon", "must be one of 10, 20")
    );
    // An infinity is a value of the bounds; NaN is not a value of anything.
    assert!(check(
        &root(),
        &with("bound[0]", toml::Value::Float(f64::NEG_INFINITY))
    )
    .is_ok());
}

proptest! {
    /// The check is the closed-form predicate of each declared range.
    #[test]
    fn the_check_is_the_declared_predicate(
        x in prop_oneof![
            -10.0..10.0f64,
            Just(0.0), Just(1.0), Just(-1.0),
            Just(f64::NAN), Just(f64::INFINITY), Just(f64::NEG_INFINITY),
        ],
    ) {
        let r = root();
        let ok = |path: &str| check(&r, &with(path, toml::Value::Float(x))).is_ok();
        prop_assert_eq!(ok("period_s"), x > 0.0 && x.is_finite());
        prop_assert_eq!(ok("gain_per_s"), (-1.0..=1.0).contains(&x));
        prop_assert_eq!(ok("inner.share"), x > 0.0 && x <= 1.0);
        prop_assert_eq!(ok("weights[0]"), x >= 0.0 && x.is_finite());
        prop_assert_eq!(ok("bound[1]"), !x.is_nan());
        prop_assert_eq!(ok("inner.tilt"), x.is_finite());
    }
}
