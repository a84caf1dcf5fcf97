//! The configuration reference (docs/configuration.md), written from the declaration of each
//! setting ([`super::schema`]): one table per section with each key's type, default, range,
//! unit and doc comment. `fahex-firmware --print-config-reference` prints it; a test keeps the
//! document equal to it.

use std::fmt::Write;

use fahex_core::config::schema::{resolve, unit_of, Range};
use serde_json::Value;

/// The reference as Markdown.
pub fn markdown() -> String {
    let root = super::schema();
    let defs = root.get("$defs").unwrap_or(&Value::Null);
    let mut out = String::from(
        "# Configuration reference\n\n\
         <!-- Written by `fahex-firmware --print-config-reference`; do not edit by hand. -->\n\n\
         Every key of the firmware's TOML file (`firmware/deploy/vehicle.toml` is an annotated \
         example), as declared beside its field in `firmware/src/config/` and in the core's \
         `EstimatorConfig`, `ObserverConfig`, `FailsafeConfig` and vehicle schema. A key left \
         out takes its default. A number must be finite unless its range says `±inf`; a value \
         outside its range is refused with the key's path (`field `controller.period_s`: must \
         be positive and finite`). Rules between keys (bounds that must contain the hover \
         input, a schedule in time order, references inside the limits) are listed in \
         docs/firmware.md. `fahex-firmware --print-config-schema` prints the same declaration \
         as a JSON Schema (draft 2020-12) for editors and scripts.\n",
    );
    let Some(Value::Object(sections)) = root.get("properties") else {
        return out;
    };
    for (name, prop) in sections {
        let s = resolve(defs, prop);
        let _ = write!(out, "\n## [{name}]\n\n");
        if let Some(d) = description(prop, s) {
            let _ = writeln!(out, "{d}\n");
        }
        out.push_str("| key | type | default | range | unit | description |\n");
        out.push_str("| --- | --- | --- | --- | --- | --- |\n");
        rows(defs, prop, "", &mut out);
    }
    out
}

/// The rows of a table's keys, `prefix` before each (`schedule[].` for a list of tables).
fn rows(defs: &Value, table: &Value, prefix: &str, out: &mut String) {
    let Some(Value::Object(props)) = resolve(defs, table).get("properties") else {
        return;
    };
    for (key, prop) in props {
        let s = resolve(defs, prop);
        let numbers = number_schema(defs, s);
        let _ = writeln!(
            out,
            "| `{prefix}{key}` | {} | {} | {} | {} | {} |",
            type_name(defs, s),
            prop.get("default")
                .map(|d| format!("`{}`", toml_text(d)))
                .unwrap_or_else(|| "—".into()),
            numbers.map(range_text).unwrap_or_default(),
            unit_of(prop, None).unwrap_or_default(),
            description(prop, s).unwrap_or_default(),
        );
        if let Some(items) = s.get("items") {
            if resolve(defs, items).get("properties").is_some() {
                rows(defs, items, &format!("{prefix}{key}[]."), out);
            }
        }
    }
}

/// The doc comment on one line, Markdown table-safe.
fn description(prop: &Value, s: &Value) -> Option<String> {
    let d = prop
        .get("description")
        .or_else(|| s.get("description"))?
        .as_str()?;
    Some(d.replace('\n', " ").replace('|', "\\|"))
}

fn types(s: &Value) -> Vec<&str> {
    match s.get("type") {
        Some(Value::String(t)) => vec![t.as_str()],
        Some(Value::Array(ts)) => ts.iter().filter_map(Value::as_str).collect(),
        _ => Vec::new(),
    }
}

fn type_name(defs: &Value, s: &Value) -> String {
    let s = resolve(defs, s);
    let choices = s.get("oneOf").or_else(|| s.get("anyOf"));
    if let Some(Value::Array(bs)) = choices {
        let consts: Vec<String> = bs
            .iter()
            .filter_map(|b| b.get("const").and_then(Value::as_str))
            .map(|c| format!("`\"{c}\"`"))
            .collect();
        if !consts.is_empty() {
            return consts.join(" or ");
        }
        let named: Vec<String> = bs
            .iter()
            .filter(|b| !types(b).contains(&"null"))
            .map(|b| type_name(defs, b))
            .collect();
        let optional = bs.iter().any(|b| types(b).contains(&"null"));
        return format!(
            "{}{}",
            named.join(" or "),
            if optional { " (optional)" } else { "" }
        );
    }
    if let Some(Value::Array(values)) = s.get("enum") {
        return values
            .iter()
            .map(|v| format!("`{}`", toml_text(v)))
            .collect::<Vec<_>>()
            .join(", ");
    }
    let ts = types(s);
    let optional = if ts.contains(&"null") {
        " (optional)"
    } else {
        ""
    };
    let base = match ts.iter().find(|t| **t != "null") {
        Some(&"number") => "float".to_string(),
        Some(&"integer") => "integer".to_string(),
        Some(&"boolean") => "bool".to_string(),
        Some(&"string") => "string".to_string(),
        Some(&"array") => {
            let item = s
                .get("items")
                .map(|i| {
                    if resolve(defs, i).get("properties").is_some() {
                        "table".to_string()
                    } else {
                        type_name(defs, i)
                    }
                })
                .unwrap_or_default();
            match (s.get("minItems"), s.get("maxItems")) {
                (Some(a), Some(b)) if a == b => format!("[{item}; {a}]"),
                _ => format!("list of {item}"),
            }
        }
        Some(&"object") => "table".to_string(),
        _ => String::new(),
    };
    format!("{base}{optional}")
}

/// The schema that holds a number's bounds: the field's, or its elements'.
fn number_schema<'a>(defs: &'a Value, s: &'a Value) -> Option<&'a Value> {
    let s = resolve(defs, s);
    let ts = types(s);
    if ts.contains(&"number") || ts.contains(&"integer") {
        Some(s)
    } else if ts.contains(&"array") {
        number_schema(defs, s.get("items")?)
    } else {
        None
    }
}

fn range_text(s: &Value) -> String {
    if s.get("enum").is_some() {
        // The values are the type column's.
        return String::new();
    }
    let range = Range::of(s);
    let mut t = range.interval();
    if range.infinite {
        t.push_str(if t.is_empty() { "±inf" } else { ", ±inf" });
    }
    t
}

/// A JSON value written as TOML would (infinities bare).
fn toml_text(v: &Value) -> String {
    match v {
        Value::String(s) if ["inf", "-inf", "nan"].contains(&s.as_str()) => s.clone(),
        Value::String(s) => format!("\"{s}\""),
        Value::Array(a) => format!(
            "[{}]",
            a.iter().map(toml_text).collect::<Vec<_>>().join(", ")
        ),
        Value::Object(_) => "(table)".into(),
        Value::Null => "none".into(),
        other => other.to_string(),
    }
}
