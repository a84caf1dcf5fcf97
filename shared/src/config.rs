//! TOML files for vehicle constants and rotor layouts, and the command-line shorthands for
//! them. Shared by every fahex program that needs a vehicle or structure.
//!
//! Vehicle file (SI units in the key names):
//! ```toml
//! mass_kg = 0.63
//! inertia_kg_m2 = [2.5e-3, 2.5e-3, 4.6e-3]   # diagonal, or a full 3×3 [[..], [..], [..]]
//! arm_m = 0.11
//! kappa_m = 0.016
//! f_max_n = 3.0
//! f_min_n = 0.0          # optional, default 0
//! gravity_m_s2 = 9.8     # optional, default 9.8
//! ```
//!
//! Structure file, either a class with its tilt angles (rad)
//! ```toml
//! class = "sctr"   # or "pctr"
//! beta = 0.0
//! gamma = 0.8148
//! ```
//! or six explicit rotors in the body frame (x forward, y left, z up; origin at the centre of
//! mass), each with `axis` (thrust direction, normalised on load) or `rot` (R_cr, rows):
//! ```toml
//! [[rotors]]
//! pos = [0.11, 0.0, 0.0]
//! axis = [0.0, 0.0, 1.0]
//! spin = 1              # +1 or -1: counter torque +κf or -κf about the thrust axis
//! f_max_n = 3.0         # optional per-rotor limits, default the vehicle's
//! ```
//! Trajectory file (docs/trajectory.md): timed waypoints, times in seconds on the clock of
//! whoever flies it (the firmware: after arming), world positions (z up) and roll, pitch, yaw
//! (body → world `R_z(yaw) R_y(pitch) R_x(roll)`):
//! ```toml
//! [[trajectory]]
//! t_s = 8.0
//! position_m = [0.0, 0.0, 0.8]
//! rpy_rad = [0.0, 0.0, 0.0]   # optional, default level with zero yaw
//! ```
//! Unknown keys are rejected. Every error names the file and the field.

use std::borrow::ToOwned;
use std::fmt;
use std::format;
use std::path::Path;
use std::string::{String, ToString};
use std::vec::Vec;

use crate::model::{Field, ModelError, Rotor, Structure, Vehicle, GRAVITY_DEFAULT};
use crate::trajectory::Waypoint;
use nalgebra::{Matrix3, Vector3};
use schemars::JsonSchema;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

/// A bad input: where it came from (a file path or a command-line option), which field, why.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct InputError {
    /// File path or option name.
    pub origin: String,
    /// The offending field (TOML key path), if one can be named.
    pub field: Option<String>,
    /// What is wrong.
    pub reason: String,
}

impl InputError {
    /// An error about `field` of `origin`.
    pub fn field(origin: &str, field: impl Into<String>, reason: impl Into<String>) -> Self {
        InputError {
            origin: origin.to_owned(),
            field: Some(field.into()),
            reason: reason.into(),
        }
    }

    /// An error about `origin` as a whole.
    pub fn whole(origin: &str, reason: impl Into<String>) -> Self {
        InputError {
            origin: origin.to_owned(),
            field: None,
            reason: reason.into(),
        }
    }
}

impl fmt::Display for InputError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.field {
            Some(field) => write!(f, "{}: field `{}`: {}", self.origin, field, self.reason),
            None => write!(f, "{}: {}", self.origin, self.reason),
        }
    }
}

impl std::error::Error for InputError {}

/// Inertia as written in a file: the diagonal or the full matrix (rows).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(
    untagged,
    expecting = "expected [I_xx, I_yy, I_zz] or a 3x3 matrix [[..], [..], [..]]"
)]
pub enum InertiaFile {
    /// `[I_xx, I_yy, I_zz]`, kg·m².
    Diagonal([f64; 3]),
    /// Row-major 3×3, kg·m².
    Full([[f64; 3]; 3]),
}

impl InertiaFile {
    /// As a matrix.
    pub fn matrix(&self) -> Matrix3<f64> {
        match self {
            InertiaFile::Diagonal(d) => Matrix3::from_diagonal(&Vector3::from(*d)),
            InertiaFile::Full(m) => Matrix3::from_fn(|i, j| m[i][j]),
        }
    }
}

/// The vehicle file (see the module notes).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct VehicleFile {
    /// Mass, kg.
    #[schemars(transform = crate::config::schema::positive)]
    pub mass_kg: f64,
    /// Inertia about the centre of mass, body frame, kg·m².
    pub inertia_kg_m2: InertiaFile,
    /// Arm radius, m.
    #[schemars(transform = crate::config::schema::positive)]
    pub arm_m: f64,
    /// Counter-torque constant κ, m.
    #[schemars(transform = crate::config::schema::non_negative)]
    pub kappa_m: f64,
    /// Upper thrust limit per rotor, N.
    #[schemars(transform = crate::config::schema::positive)]
    pub f_max_n: f64,
    /// Lower thrust limit per rotor, N (default 0).
    #[serde(default)]
    #[schemars(transform = crate::config::schema::non_negative)]
    pub f_min_n: f64,
    /// Gravitational acceleration, m/s² (default 9.8).
    #[serde(default = "default_gravity")]
    #[schemars(transform = crate::config::schema::positive)]
    pub gravity_m_s2: f64,
}

fn default_gravity() -> f64 {
    GRAVITY_DEFAULT
}

const VEHICLE_KEYS: &[&str] = &[
    "mass_kg",
    "inertia_kg_m2",
    "arm_m",
    "kappa_m",
    "f_max_n",
    "f_min_n",
    "gravity_m_s2",
];

impl VehicleFile {
    /// The vehicle, validated; errors name the file key.
    pub fn to_vehicle(&self, origin: &str) -> Result<Vehicle, InputError> {
        let v = Vehicle {
            mass: self.mass_kg,
            inertia: self.inertia_kg_m2.matrix(),
            arm: self.arm_m,
            kappa: self.kappa_m,
            f_min: self.f_min_n,
            f_max: self.f_max_n,
            gravity: self.gravity_m_s2,
        };
        v.validate().map_err(|e| model_error(origin, &e))?;
        Ok(v)
    }
}

/// One rotor as written in a structure file.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RotorFile {
    /// Position, body frame, m.
    #[schemars(extend("unit" = "m"))]
    pub pos: [f64; 3],
    /// Thrust direction, body frame (normalised on load). Give this or `rot`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub axis: Option<[f64; 3]>,
    /// Rotor orientation R_cr, rows. Give this or `axis`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rot: Option<[[f64; 3]; 3]>,
    /// Spin direction, +1 or −1.
    pub spin: i8,
    /// Lower thrust limit, N (default the vehicle's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub f_min_n: Option<f64>,
    /// Upper thrust limit, N (default the vehicle's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub f_max_n: Option<f64>,
}

const ROTOR_KEYS: &[&str] = &["pos", "axis", "rot", "spin", "f_min_n", "f_max_n"];

/// The structure file (see the module notes): `class` with `beta`/`gamma`, or `rotors`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct StructureFile {
    /// `"sctr"` or `"pctr"`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub class: Option<String>,
    /// Tilt angle β, rad.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(extend("unit" = "rad"))]
    pub beta: Option<f64>,
    /// Tilt angle γ, rad.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(extend("unit" = "rad"))]
    pub gamma: Option<f64>,
    /// Six explicit rotors.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rotors: Option<Vec<RotorFile>>,
}

const STRUCTURE_KEYS: &[&str] = &["class", "beta", "gamma", "rotors"];

impl StructureFile {
    /// The structure for `vehicle`, validated; errors name the file key.
    pub fn to_structure(&self, vehicle: &Vehicle, origin: &str) -> Result<Structure, InputError> {
        match (&self.class, &self.rotors) {
            (Some(_), Some(_)) => Err(InputError::field(
                origin,
                "rotors",
                "give either `class` (with `beta`, `gamma`) or `rotors`, not both",
            )),
            (None, None) => Err(InputError::whole(
                origin,
                "expected `class` (with `beta`, `gamma`) or `rotors`",
            )),
            (Some(class), None) => {
                let beta = self
                    .beta
                    .ok_or_else(|| InputError::field(origin, "beta", "missing (rad)"))?;
                let gamma = self
                    .gamma
                    .ok_or_else(|| InputError::field(origin, "gamma", "missing (rad)"))?;
                let s = match class.as_str() {
                    "sctr" => Structure::sctr(vehicle, beta, gamma),
                    "pctr" => Structure::pctr(vehicle, beta, gamma),
                    other => {
                        return Err(InputError::field(
                            origin,
                            "class",
                            format!("unknown class \"{other}\", expected \"sctr\" or \"pctr\""),
                        ))
                    }
                };
                s.map_err(|e| model_error(origin, &e))
            }
            (None, Some(rotors)) => {
                for key in ["beta", "gamma"] {
                    let given = if key == "beta" { self.beta } else { self.gamma };
                    if given.is_some() {
                        return Err(InputError::field(
                            origin,
                            key,
                            "only meaningful with `class`, not with `rotors`",
                        ));
                    }
                }
                rotors_to_structure(rotors, vehicle, origin)
            }
        }
    }
}

fn rotors_to_structure(
    rotors: &[RotorFile],
    vehicle: &Vehicle,
    origin: &str,
) -> Result<Structure, InputError> {
    if rotors.len() != 6 {
        return Err(InputError::field(
            origin,
            "rotors",
            format!("expected 6 rotors, found {}", rotors.len()),
        ));
    }
    vehicle.validate().map_err(|e| model_error(origin, &e))?;
    let mut out = [Rotor {
        pos: Vector3::zeros(),
        rot: Matrix3::identity(),
        spin: 1,
    }; 6];
    for (i, r) in rotors.iter().enumerate() {
        let rot = match (r.axis, r.rot) {
            (Some(_), Some(_)) => {
                return Err(InputError::field(
                    origin,
                    format!("rotors[{i}].rot"),
                    "give either `axis` or `rot`, not both",
                ))
            }
            (None, None) => {
                return Err(InputError::field(
                    origin,
                    format!("rotors[{i}].axis"),
                    "missing (give `axis` or `rot`)",
                ))
            }
            (Some(a), None) => {
                crate::model::rotation_to_axis(&Vector3::from(a)).ok_or_else(|| {
                    InputError::field(
                        origin,
                        format!("rotors[{i}].axis"),
                        "must be a finite nonzero vector",
                    )
                })?
            }
            (None, Some(m)) => Matrix3::from_fn(|a, b| m[a][b]),
        };
        out[i] = Rotor {
            pos: Vector3::from(r.pos),
            rot,
            spin: r.spin,
        };
    }
    let mut s = Structure::from_rotors(vehicle, out).map_err(|e| model_error(origin, &e))?;
    for (i, r) in rotors.iter().enumerate() {
        if let Some(x) = r.f_min_n {
            s.f_min[i] = x;
        }
        if let Some(x) = r.f_max_n {
            s.f_max[i] = x;
        }
    }
    s.validate().map_err(|e| model_error(origin, &e))?;
    Ok(s)
}

/// The file key of a model field.
pub fn field_key(f: Field) -> String {
    match f {
        Field::Mass => "mass_kg".into(),
        Field::Inertia => "inertia_kg_m2".into(),
        Field::Arm => "arm_m".into(),
        Field::Kappa => "kappa_m".into(),
        Field::FMin => "f_min_n".into(),
        Field::FMax => "f_max_n".into(),
        Field::Gravity => "gravity_m_s2".into(),
        Field::Beta => "beta".into(),
        Field::Gamma => "gamma".into(),
        Field::RotorPos(i) => format!("rotors[{i}].pos"),
        Field::RotorRot(i) => format!("rotors[{i}].rot"),
        Field::RotorSpin(i) => format!("rotors[{i}].spin"),
        Field::RotorFMin(i) => format!("rotors[{i}].f_min_n"),
        Field::RotorFMax(i) => format!("rotors[{i}].f_max_n"),
    }
}

/// A model validation error as an input error naming the file key.
pub fn model_error(origin: &str, e: &ModelError) -> InputError {
    InputError::field(origin, field_key(e.field()), e.reason())
}

/// Parses a vehicle file's text; `origin` names it in errors.
pub fn parse_vehicle(src: &str, origin: &str) -> Result<Vehicle, InputError> {
    let table = parse_table(src, origin)?;
    let file: VehicleFile = typed(&table, origin, locate_vehicle)?;
    file.to_vehicle(origin)
}

/// Parses a structure file's text for `vehicle`; `origin` names it in errors.
pub fn parse_structure(
    src: &str,
    vehicle: &Vehicle,
    origin: &str,
) -> Result<Structure, InputError> {
    let table = parse_table(src, origin)?;
    let file: StructureFile = typed(&table, origin, locate_structure)?;
    file.to_structure(vehicle, origin)
}

/// Reads and parses a vehicle file.
pub fn load_vehicle(path: &Path) -> Result<Vehicle, InputError> {
    let origin = path.display().to_string();
    parse_vehicle(&read(path, &origin)?, &origin)
}

/// Reads and parses a structure file.
pub fn load_structure(path: &Path, vehicle: &Vehicle) -> Result<Structure, InputError> {
    let origin = path.display().to_string();
    parse_structure(&read(path, &origin)?, vehicle, &origin)
}

/// `--vehicle`: `table-3.2`, `unit` or a TOML file.
pub fn vehicle_from_spec(spec: &str) -> Result<Vehicle, InputError> {
    match spec {
        "table-3.2" => Ok(Vehicle::table_3_2()),
        "unit" => Ok(Vehicle::unit()),
        path => load_vehicle(Path::new(path)),
    }
}

/// `--structure`: `sctr:BETA,GAMMA`, `pctr:BETA,GAMMA` (rad), `kaufman`, `okuma` or a TOML
/// file.
pub fn structure_from_spec(spec: &str, vehicle: &Vehicle) -> Result<Structure, InputError> {
    let origin = "--structure";
    let from_model = |r: Result<Structure, ModelError>| r.map_err(|e| model_error(origin, &e));
    match spec {
        "kaufman" => from_model(Structure::kaufman(vehicle)),
        "okuma" => from_model(Structure::okuma(vehicle)),
        _ => {
            if let Some((class, rest)) = spec.split_once(':') {
                if class == "sctr" || class == "pctr" {
                    let (beta, gamma) = parse_pair(rest).ok_or_else(|| {
                        InputError::whole(
                            origin,
                            format!("`{spec}`: expected {class}:BETA,GAMMA with angles in radians"),
                        )
                    })?;
                    return from_model(if class == "sctr" {
                        Structure::sctr(vehicle, beta, gamma)
                    } else {
                        Structure::pctr(vehicle, beta, gamma)
                    });
                }
            }
            load_structure(Path::new(spec), vehicle)
        }
    }
}

/// One `[[trajectory]]` table of a trajectory file.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct WaypointFile {
    /// Time, s.
    pub t_s: f64,
    /// World position (z up), m.
    pub position_m: [f64; 3],
    /// Roll, pitch, yaw, rad.
    #[serde(default)]
    pub rpy_rad: [f64; 3],
}

impl From<WaypointFile> for Waypoint {
    fn from(w: WaypointFile) -> Self {
        Waypoint::new(w.t_s, w.position_m, w.rpy_rad)
    }
}

impl From<Waypoint> for WaypointFile {
    fn from(w: Waypoint) -> Self {
        WaypointFile {
            t_s: w.t_s,
            position_m: w.position_m,
            rpy_rad: w.rpy_rad,
        }
    }
}

/// A trajectory file: its waypoints in time order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrajectoryFile {
    pub trajectory: Vec<WaypointFile>,
}

/// Checks waypoints as a trajectory file's (`field` names the list in errors, e.g.
/// `trajectory` or `reference.trajectory`): at least two, every value finite, times
/// increasing. Whether they make a [`Trajectory`](crate::trajectory::Trajectory) of a given
/// capacity and within limits is the flier's check.
pub fn check_waypoints(
    waypoints: &[WaypointFile],
    origin: &str,
    field: &str,
) -> Result<(), InputError> {
    if waypoints.len() < 2 {
        return Err(InputError::field(
            origin,
            field,
            format!("{} waypoints given, at least 2 needed", waypoints.len()),
        ));
    }
    for (i, w) in waypoints.iter().enumerate() {
        if !w.t_s.is_finite() || (i > 0 && w.t_s <= waypoints[i - 1].t_s) {
            return Err(InputError::field(
                origin,
                format!("{field}[{i}].t_s"),
                "must be finite and after the previous waypoint's",
            ));
        }
        if !w.position_m.iter().all(|x| x.is_finite()) {
            return Err(InputError::field(
                origin,
                format!("{field}[{i}].position_m"),
                "must be finite",
            ));
        }
        if !w.rpy_rad.iter().all(|x| x.is_finite()) {
            return Err(InputError::field(
                origin,
                format!("{field}[{i}].rpy_rad"),
                "must be finite",
            ));
        }
    }
    Ok(())
}

/// Parses a trajectory file's text; `origin` names it in errors.
pub fn parse_trajectory(src: &str, origin: &str) -> Result<Vec<Waypoint>, InputError> {
    let table = parse_table(src, origin)?;
    let file: TrajectoryFile = typed(&table, origin, |t| unknown_key(t, &["trajectory"], ""))?;
    check_waypoints(&file.trajectory, origin, "trajectory")?;
    Ok(file.trajectory.into_iter().map(Waypoint::from).collect())
}

/// Reads and parses a trajectory file.
pub fn load_trajectory(path: &Path) -> Result<Vec<Waypoint>, InputError> {
    let origin = path.display().to_string();
    parse_trajectory(&read(path, &origin)?, &origin)
}

/// The TOML text of a trajectory file holding `waypoints` (what [`parse_trajectory`] reads).
pub fn trajectory_to_toml(waypoints: &[Waypoint]) -> String {
    let file = TrajectoryFile {
        trajectory: waypoints.iter().copied().map(WaypointFile::from).collect(),
    };
    toml::to_string(&file).unwrap_or_default()
}

fn parse_pair(s: &str) -> Option<(f64, f64)> {
    let (a, b) = s.split_once(',')?;
    Some((a.trim().parse().ok()?, b.trim().parse().ok()?))
}

fn read(path: &Path, origin: &str) -> Result<String, InputError> {
    std::fs::read_to_string(path)
        .map_err(|e| InputError::whole(origin, format!("cannot read: {e}")))
}

/// Deserializes a TOML text. An error names the field at the path serde was reading
/// (`reference.schedule[2].at_s`, `controller.q_pose[4]`; an unknown key with the table it is
/// in) and the line it is on; a syntax error gives the line and column.
pub fn from_toml<T: DeserializeOwned>(src: &str, origin: &str) -> Result<T, InputError> {
    serde_path_to_error::deserialize(toml::Deserializer::new(src)).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner();
        let msg = one_line(inner.message());
        let at = inner.span().map(|s| line_col(src, s.start));
        match (path.as_str(), at) {
            ("." | "", Some((line, col))) => {
                InputError::whole(origin, format!("line {line}, column {col}: {msg}"))
            }
            ("." | "", None) => InputError::whole(origin, msg),
            (field, Some((line, _))) => {
                InputError::field(origin, field, format!("{msg} (line {line})"))
            }
            (field, None) => InputError::field(origin, field, msg),
        }
    })
}

/// TOML syntax check; errors give line and column.
fn parse_table(src: &str, origin: &str) -> Result<toml::Table, InputError> {
    src.parse::<toml::Table>().map_err(|e| {
        let msg = one_line(e.message());
        match e.span() {
            Some(span) => {
                let (line, col) = line_col(src, span.start);
                InputError::whole(origin, format!("line {line}, column {col}: {msg}"))
            }
            None => InputError::whole(origin, msg),
        }
    })
}

/// Deserializes the whole table; on failure `locate` walks the schema to name the field.
fn typed<T: DeserializeOwned>(
    table: &toml::Table,
    origin: &str,
    locate: fn(&toml::Table) -> Option<(String, String)>,
) -> Result<T, InputError> {
    toml::Value::Table(table.clone())
        .try_into::<T>()
        .map_err(|e| match locate(table) {
            Some((field, reason)) => InputError::field(origin, field, reason),
            None => InputError::whole(origin, one_line(e.message())),
        })
}

fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

fn line_col(src: &str, offset: usize) -> (usize, usize) {
    let before = &src[..offset.min(src.len())];
    let line = before.matches('\n').count() + 1;
    let col = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, col)
}

/// First unknown key of `t`, as `prefix + key`.
fn unknown_key(t: &toml::Table, allowed: &[&str], prefix: &str) -> Option<(String, String)> {
    t.keys().find(|k| !allowed.contains(&k.as_str())).map(|k| {
        (
            format!("{prefix}{k}"),
            format!("unknown field, expected one of {}", allowed.join(", ")),
        )
    })
}

/// Checks that `t[key]` deserializes as `T` (and is present when `required`).
fn probe<T: DeserializeOwned>(
    t: &toml::Table,
    key: &str,
    prefix: &str,
    required: bool,
) -> Option<(String, String)> {
    let path = format!("{prefix}{key}");
    match t.get(key) {
        None if required => Some((path, "missing".into())),
        None => None,
        Some(v) => v
            .clone()
            .try_into::<T>()
            .err()
            .map(|e| (path, one_line(e.message()))),
    }
}

fn locate_vehicle(t: &toml::Table) -> Option<(String, String)> {
    unknown_key(t, VEHICLE_KEYS, "")
        .or_else(|| probe::<f64>(t, "mass_kg", "", true))
        .or_else(|| probe::<InertiaFile>(t, "inertia_kg_m2", "", true))
        .or_else(|| probe::<f64>(t, "arm_m", "", true))
        .or_else(|| probe::<f64>(t, "kappa_m", "", true))
        .or_else(|| probe::<f64>(t, "f_max_n", "", true))
        .or_else(|| probe::<f64>(t, "f_min_n", "", false))
        .or_else(|| probe::<f64>(t, "gravity_m_s2", "", false))
}

fn locate_structure(t: &toml::Table) -> Option<(String, String)> {
    if let Some(e) = unknown_key(t, STRUCTURE_KEYS, "")
        .or_else(|| probe::<String>(t, "class", "", false))
        .or_else(|| probe::<f64>(t, "beta", "", false))
        .or_else(|| probe::<f64>(t, "gamma", "", false))
    {
        return Some(e);
    }
    let rotors = t.get("rotors")?;
    let Some(list) = rotors.as_array() else {
        return Some(("rotors".into(), "expected an array of rotor tables".into()));
    };
    for (i, r) in list.iter().enumerate() {
        let prefix = format!("rotors[{i}].");
        let Some(rt) = r.as_table() else {
            return Some((format!("rotors[{i}]"), "expected a table".into()));
        };
        let found = unknown_key(rt, ROTOR_KEYS, &prefix)
            .or_else(|| probe::<[f64; 3]>(rt, "pos", &prefix, true))
            .or_else(|| probe::<[f64; 3]>(rt, "axis", &prefix, false))
            .or_else(|| probe::<[[f64; 3]; 3]>(rt, "rot", &prefix, false))
            .or_else(|| probe::<i8>(rt, "spin", &prefix, true))
            .or_else(|| probe::<f64>(rt, "f_min_n", &prefix, false))
            .or_else(|| probe::<f64>(rt, "f_max_n", &prefix, false));
        if found.is_some() {
            return found;
        }
    }
    None
}

/// A setting that was renamed: its old dotted key and the new one.
pub type RenamedKey = (&'static str, &'static str);

/// The first renamed key `text` (a TOML document) still uses, as `(old, new)`: a file written
/// for an older release gets an error that names the new key instead of "unknown field". A
/// text that does not parse is left to the caller's own parse error.
pub fn renamed_key(text: &str, renamed: &[RenamedKey]) -> Option<RenamedKey> {
    let table: toml::Table = toml::from_str(text).ok()?;
    renamed.iter().copied().find(|(old, _)| {
        let mut parts = old.split('.').peekable();
        let mut t = &table;
        while let Some(k) = parts.next() {
            match t.get(k) {
                Some(toml::Value::Table(inner)) if parts.peek().is_some() => t = inner,
                Some(_) => return parts.peek().is_none(),
                None => return false,
            }
        }
        false
    })
}

pub mod schema;

#[cfg(test)]
mod tests;
