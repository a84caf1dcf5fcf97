//! The declaration of a configuration file: each setting is a Rust field whose type, default,
//! doc comment, range and unit make one JSON Schema (draft 2020-12, by `schemars`). The same
//! schema checks a file's values ([`check`]), names each setting's unit ([`unit_at`]) and is
//! printed for editors and scripts, so that a setting is declared in one place.
//!
//! - **Range**: `#[schemars(transform = positive)]`, `non_negative`, `fraction` (in (0, 1]),
//!   or `#[schemars(range(min = a, max = b))]` (`inner(range(..))` for an array's elements).
//!   An array field's transform applies to its elements.
//! - **Infinity**: a number must be finite unless its field is marked
//!   `#[schemars(transform = infinite)]` (an input bound that is off).
//! - **Unit**: the key's suffix (`_s` s, `_m_s2` m/s², `_rad_s` rad/s, …, [`SUFFIX_UNITS`]),
//!   else `#[schemars(extend("unit" = "rad"))]`; an array whose elements differ gives one unit
//!   per element. A number without either is dimensionless ("1").

use std::borrow::ToOwned;
use std::format;
use std::string::{String, ToString};
use std::vec::Vec;

use schemars::Schema;
use serde_json::Value;

/// Unit of a key by its suffix, longest first (a key matches the first suffix it ends with).
pub const SUFFIX_UNITS: &[(&str, &str)] = &[
    ("_kg_m2", "kg·m²"),
    ("_rad_s2", "rad/s²"),
    ("_rad_s", "rad/s"),
    ("_m_s3", "m/s³"),
    ("_m_s2", "m/s²"),
    ("_m_s", "m/s"),
    ("_per_s", "1/s"),
    ("_deg", "°"),
    ("_rad", "rad"),
    ("_hz", "Hz"),
    ("_kg", "kg"),
    ("_m", "m"),
    ("_n", "N"),
    ("_s", "s"),
];

/// The unit a key's suffix names, if it has one.
pub fn suffix_unit(key: &str) -> Option<&'static str> {
    SUFFIX_UNITS
        .iter()
        .find(|(suffix, _)| key.ends_with(suffix))
        .map(|(_, unit)| *unit)
}

/// Applies `f` to the number schema of a field: the field's own, or its elements' when it is
/// an array (of arrays).
fn on_numbers(s: &mut Schema, f: &dyn Fn(&mut serde_json::Map<String, Value>)) {
    fn walk(
        o: &mut serde_json::Map<String, Value>,
        f: &dyn Fn(&mut serde_json::Map<String, Value>),
    ) {
        if let Some(items) = o.get_mut("items").and_then(Value::as_object_mut) {
            walk(items, f);
            return;
        }
        f(o);
    }
    if let Some(o) = s.as_object_mut() {
        walk(o, f);
    }
}

/// Range: greater than 0 (and finite).
pub fn positive(s: &mut Schema) {
    on_numbers(s, &|o| {
        o.insert("exclusiveMinimum".into(), 0.into());
    });
}

/// Range: at least 0 (and finite).
pub fn non_negative(s: &mut Schema) {
    on_numbers(s, &|o| {
        o.insert("minimum".into(), 0.into());
    });
}

/// Range: a share in (0, 1].
pub fn fraction(s: &mut Schema) {
    on_numbers(s, &|o| {
        o.insert("exclusiveMinimum".into(), 0.into());
        o.insert("maximum".into(), 1.into());
    });
}

/// `inf` and `-inf` are values of this field.
pub fn infinite(s: &mut Schema) {
    on_numbers(s, &|o| {
        o.insert("infinite".into(), true.into());
    });
}

/// A TOML value as JSON, infinities as the strings `"inf"` / `"-inf"` (JSON has none).
pub fn toml_to_json(v: &toml::Value) -> Value {
    match v {
        toml::Value::String(s) => Value::String(s.clone()),
        toml::Value::Integer(i) => Value::from(*i),
        toml::Value::Float(x) if x.is_finite() => Value::from(*x),
        toml::Value::Float(x) if x.is_nan() => Value::String("nan".into()),
        toml::Value::Float(x) => Value::String(if *x > 0.0 { "inf" } else { "-inf" }.into()),
        toml::Value::Boolean(b) => Value::Bool(*b),
        toml::Value::Datetime(d) => Value::String(d.to_string()),
        toml::Value::Array(a) => Value::Array(a.iter().map(toml_to_json).collect()),
        toml::Value::Table(t) => Value::Object(
            t.iter()
                .map(|(k, v)| (k.clone(), toml_to_json(v)))
                .collect(),
        ),
    }
}

/// The schema of `T`, with each property's unit written out (from its suffix, [`SUFFIX_UNITS`],
/// where it declares none) and its default taken from `defaults` (the configuration's
/// `Default`, serialized: per use, so a table with its own default in one file shows it).
pub fn declared<T: schemars::JsonSchema>(defaults: &toml::Value) -> Value {
    let mut root = schemars::schema_for!(T).to_value();
    let defs = root.get("$defs").cloned().unwrap_or(Value::Null);
    annotate(&defs, &mut root, Some(defaults));
    if let Some(Value::Object(defs)) = root.get_mut("$defs") {
        for (_, d) in defs.iter_mut() {
            annotate(&Value::Null, d, None);
        }
    }
    root
}

fn is_number(defs: &Value, s: &Value) -> bool {
    let s = resolve(defs, s);
    let ty = |t: &str| match s.get("type") {
        Some(Value::String(x)) => x == t,
        Some(Value::Array(xs)) => xs.iter().any(|x| x == t),
        _ => false,
    };
    if let Some(Value::Array(branches)) = s.get("anyOf").or_else(|| s.get("oneOf")) {
        return branches.iter().all(|b| is_number(defs, b));
    }
    ty("number") || (ty("array") && s.get("items").is_some_and(|i| is_number(defs, i)))
}

/// Writes unit and default into every property of an object schema (recursively into the
/// properties that are tables, following `$ref` only to read).
fn annotate(defs: &Value, schema: &mut Value, defaults: Option<&toml::Value>) {
    let Some(props) = schema.get_mut("properties").and_then(Value::as_object_mut) else {
        return;
    };
    for (key, prop) in props.iter_mut() {
        let default = defaults.and_then(|d| d.get(key));
        if let Some(d) = default {
            if let Some(o) = prop.as_object_mut() {
                o.insert("default".into(), toml_to_json(d));
            }
        }
        if is_number(defs, prop) && prop.get("unit").is_none() {
            let unit = suffix_unit(key).unwrap_or("1");
            if let Some(o) = prop.as_object_mut() {
                o.insert("unit".into(), unit.into());
            }
        }
        if let Some(r) = prop.get("$ref").and_then(Value::as_str) {
            // A table: inlined, so that its properties carry this use's defaults.
            if let (Some(d), Some(target)) = (default, def_of(defs, r)) {
                if d.is_table() {
                    let mut t = target.clone();
                    annotate(defs, &mut t, Some(d));
                    if let (Some(o), Some(own)) = (t.as_object_mut(), prop.as_object()) {
                        for (k, v) in own.iter().filter(|(k, _)| *k != "$ref") {
                            o.insert(k.clone(), v.clone());
                        }
                    }
                    *prop = t;
                }
            }
        }
    }
}

fn def_of<'a>(defs: &'a Value, reference: &str) -> Option<&'a Value> {
    defs.get(reference.strip_prefix("#/$defs/")?)
}

/// `s` itself, or the definition its `$ref` names (`defs`: the root's `$defs`).
pub fn resolve<'a>(defs: &'a Value, s: &'a Value) -> &'a Value {
    match s.get("$ref").and_then(Value::as_str) {
        Some(r) => def_of(defs, r).unwrap_or(s),
        None => s,
    }
}

/// The steps of a setting's path: `a.b[2]` is `("a", None), ("b", Some(2))` (an index that is
/// not a number is `Some(usize::MAX)`, which names no element).
pub fn path_parts(path: &str) -> impl Iterator<Item = (&str, Option<usize>)> {
    path.split('.').map(|part| match part.split_once('[') {
        Some((k, i)) => (
            k,
            Some(i.trim_end_matches(']').parse().unwrap_or(usize::MAX)),
        ),
        None => (part, None),
    })
}

/// The schema of the setting at `path` (`section.key`, `key[i]` for an element), with its
/// `$ref`s followed.
pub fn property<'a>(root: &'a Value, path: &str) -> Option<&'a Value> {
    let defs = root.get("$defs").unwrap_or(&Value::Null);
    let mut s = root;
    for (key, index) in path_parts(path) {
        s = resolve(defs, s).get("properties")?.get(key)?;
        if index.is_some() {
            s = items(defs, s)?;
        }
    }
    Some(resolve(defs, s))
}

/// The element schema of an array (of an option's or a choice's first array branch).
fn items<'a>(defs: &'a Value, s: &'a Value) -> Option<&'a Value> {
    let s = resolve(defs, s);
    match s.get("anyOf").or_else(|| s.get("oneOf")) {
        Some(Value::Array(branches)) => branches.iter().find_map(|b| items(defs, b)),
        _ => s.get("items"),
    }
}

/// The unit of the setting at `path` ("1": dimensionless); an element's own where the
/// elements' units differ.
pub fn unit_at(root: &Value, path: &str) -> Option<String> {
    let (base, index) = match path.rsplit_once('[') {
        Some((b, i)) if path.ends_with(']') => (b, i.trim_end_matches(']').parse::<usize>().ok()),
        _ => (path, None),
    };
    let defs = root.get("$defs").unwrap_or(&Value::Null);
    // The unit stands on the property (beside a `$ref`), so look it up before resolving.
    let (parent, key) = match base.rsplit_once('.') {
        Some((p, k)) => (property(root, p)?, k),
        None => (root, base),
    };
    let prop = resolve(defs, parent).get("properties")?.get(key)?;
    unit_of(prop, index)
}

/// The unit a property declares: element `index`'s where the elements' units differ, else
/// the distinct units joined (`m/s², rad/s²`).
pub fn unit_of(prop: &Value, index: Option<usize>) -> Option<String> {
    match (prop.get("unit")?, index) {
        (Value::String(u), _) => Some(u.clone()),
        (Value::Array(us), Some(i)) => us.get(i)?.as_str().map(ToOwned::to_owned),
        (Value::Array(us), None) => {
            let mut seen: Vec<&str> = Vec::new();
            for u in us.iter().filter_map(Value::as_str) {
                if !seen.contains(&u) {
                    seen.push(u);
                }
            }
            Some(seen.join(", "))
        }
        _ => None,
    }
}

/// Whether the setting at `path` may be infinite.
pub fn infinite_ok(root: &Value, path: &str) -> bool {
    property(root, path).is_some_and(|s| s.get("infinite") == Some(&Value::Bool(true)))
}

/// A value outside its declared range: the setting's path and why.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RangeError {
    pub field: String,
    pub reason: String,
}

/// Checks every number of `value` (a whole file, as TOML) against the ranges declared in
/// `root`; the error names the first setting out of range by its path. Types and keys are
/// serde's to check (the value has been deserialized already).
pub fn check(root: &Value, value: &toml::Value) -> Result<(), RangeError> {
    let defs = root.get("$defs").unwrap_or(&Value::Null);
    walk(defs, root, value, String::new(), None)
}

fn walk(
    defs: &Value,
    schema: &Value,
    value: &toml::Value,
    path: String,
    unit: Option<&Value>,
) -> Result<(), RangeError> {
    let unit = schema.get("unit").or(unit);
    let s = resolve(defs, schema);
    // An option (`[T, null]`) or an untagged choice: the branch whose type the value has.
    if let Some(Value::Array(branches)) = s.get("anyOf").or_else(|| s.get("oneOf")) {
        return match branches.iter().find(|b| fits(defs, b, value)) {
            Some(b) => walk(defs, b, value, path, unit),
            None => Ok(()),
        };
    }
    match value {
        toml::Value::Table(t) => {
            let Some(props) = s.get("properties") else {
                return Ok(());
            };
            for (k, v) in t {
                if let Some(p) = props.get(k) {
                    let sub = if path.is_empty() {
                        k.clone()
                    } else {
                        format!("{path}.{k}")
                    };
                    walk(defs, p, v, sub, None)?;
                }
            }
            Ok(())
        }
        toml::Value::Array(a) => {
            let Some(items) = s.get("items") else {
                return Ok(());
            };
            for (i, v) in a.iter().enumerate() {
                let u = match unit {
                    Some(Value::Array(us)) => us.get(i),
                    u => u,
                };
                walk(defs, items, v, format!("{path}[{i}]"), u)?;
            }
            Ok(())
        }
        toml::Value::Float(x) => number(s, *x, unit.and_then(Value::as_str), path),
        toml::Value::Integer(i) => number(s, *i as f64, None, path),
        _ => Ok(()),
    }
}

fn fits(defs: &Value, branch: &Value, value: &toml::Value) -> bool {
    let b = resolve(defs, branch);
    let t = match b.get("type") {
        Some(Value::String(t)) => t.as_str(),
        _ => return b.get("properties").is_some() && value.is_table(),
    };
    match value {
        toml::Value::Table(_) => t == "object",
        toml::Value::Array(a) => {
            t == "array"
                && match (b.get("items"), a.first()) {
                    (Some(items), Some(first)) => {
                        !matches!(first, toml::Value::Array(_))
                            || resolve(defs, items).get("type") == Some(&Value::from("array"))
                    }
                    _ => true,
                }
        }
        toml::Value::Float(_) => t == "number",
        toml::Value::Integer(_) => t == "integer" || t == "number",
        _ => true,
    }
}

/// The declared range of a number: each bound with whether it is open, and whether an
/// infinity is a value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Range {
    /// Lower bound and whether it is exclusive.
    pub lo: Option<(f64, bool)>,
    /// Upper bound and whether it is exclusive.
    pub hi: Option<(f64, bool)>,
    pub infinite: bool,
}

impl Range {
    /// The range a number schema declares.
    pub fn of(s: &Value) -> Self {
        let bound = |open: &str, closed: &str| {
            let b = |k: &str| s.get(k).and_then(Value::as_f64);
            b(open).map(|x| (x, true)).or(b(closed).map(|x| (x, false)))
        };
        Self {
            lo: bound("exclusiveMinimum", "minimum"),
            hi: bound("exclusiveMaximum", "maximum"),
            infinite: s.get("infinite") == Some(&Value::Bool(true)),
        }
    }

    /// Whether `x` is a value of the range (never NaN; infinite only where declared).
    pub fn contains(&self, x: f64) -> bool {
        !x.is_nan()
            && (x.is_finite() || self.infinite)
            && self
                .lo
                .is_none_or(|(l, open)| if open { x > l } else { x >= l })
            && self
                .hi
                .is_none_or(|(h, open)| if open { x < h } else { x <= h })
    }

    /// The range in mathematical notation: `(0, 1]`, `> 0`, `≥ 1` (empty: any finite value).
    pub fn interval(&self) -> String {
        match (self.lo, self.hi) {
            (Some((l, lo_open)), Some((h, hi_open))) => format!(
                "{}{l}, {h}{}",
                if lo_open { '(' } else { '[' },
                if hi_open { ')' } else { ']' }
            ),
            (Some((l, true)), None) => format!("> {l}"),
            (Some((l, false)), None) => format!("≥ {l}"),
            (None, Some((h, true))) => format!("< {h}"),
            (None, Some((h, false))) => format!("≤ {h}"),
            (None, None) => String::new(),
        }
    }
}

fn number(s: &Value, x: f64, unit: Option<&str>, field: String) -> Result<(), RangeError> {
    if let Some(Value::Array(allowed)) = s.get("enum") {
        if !allowed.iter().any(|v| v.as_f64() == Some(x)) {
            let list: Vec<String> = allowed.iter().map(Value::to_string).collect();
            return Err(RangeError {
                field,
                reason: format!("must be one of {}", list.join(", ")),
            });
        }
    }
    let range = Range::of(s);
    if range.contains(x) {
        return Ok(());
    }
    let unit = match unit {
        Some(u) if u != "1" => format!(" {u}"),
        _ => String::new(),
    };
    let reason = match (range.lo, range.hi) {
        _ if x.is_nan() => "must be a number, not NaN".to_string(),
        (Some((0.0, true)), None) => "must be positive and finite".to_string(),
        (Some((0.0, false)), None) => "must be non-negative and finite".to_string(),
        (Some((l, true)), None) => format!("must be above {l}{unit}"),
        (Some((l, false)), None) => format!("must be at least {l}{unit}"),
        (None, Some((h, true))) => format!("must be below {h}{unit}"),
        (None, Some((h, false))) => format!("must be at most {h}{unit}"),
        (Some(_), Some(_)) => format!("must be in {}{unit}", range.interval()),
        (None, None) => "must be finite".to_string(),
    };
    Err(RangeError { field, reason })
}

#[cfg(test)]
mod tests;
