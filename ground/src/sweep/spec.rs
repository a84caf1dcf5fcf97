//! The study file of `ground sweep` and the study it describes.
//!
//! Every key takes one value or a list; the study is the Cartesian product of the lists. A
//! missing key takes `ground optimize`'s default. Vehicle and task files are named relative to
//! the study file's folder.
//!
//! ```toml
//! vehicle = ["table-3.2", "heavy.toml"]   # table-3.2, unit or vehicle files
//! class = ["pctr", "sctr"]                # pctr, sctr, gtr
//! task = ["transport"]                    # lift, transport, manipulation or task files
//! n = 10                                  # horizons N
//! t = 1.0                                 # periods T, s
//! mu = 1.0                                # input-weight scales μ
//! particles = 6
//! iterations = 3
//! seeds = [1, 2]
//! fail_safe = [false]
//! # one value each, for every job:
//! stall = 20                              # swarm stall iterations (default: none)
//! polish = true                           # Nelder–Mead polish of the swarm's best
//! polish_evaluations = 40                 # default 100 per parameter
//! beta_range = [-1.0, 1.0]                # rad
//! gamma_range = [-1.0, 1.0]               # rad
//! ```
//!
//! [`Study`] is the canonical form: lists spelled out, defaults filled in, vehicles by their
//! constants and tasks by a digest of their states, so that its hash ([`Study::hash`]) changes
//! exactly when the jobs or their inputs do.

use std::path::{Path, PathBuf};

use fahex_core::model::Vehicle;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Deserializer, Serialize};
use sha2::{Digest, Sha256};

use crate::config::{vehicle_from_spec, InputError};
use crate::optimize::design::DesignClass;
use crate::optimize::value::SUPPORTED_HORIZONS;
use crate::task::Task;

/// One value or a list of values of a study key.
#[derive(Debug, Clone, PartialEq)]
pub struct List<T>(pub Vec<T>);

impl<'de, T: DeserializeOwned> Deserialize<'de> for List<T> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let value = toml::Value::deserialize(d)?;
        let one = |v: toml::Value| T::deserialize(v).map_err(serde::de::Error::custom);
        match value {
            toml::Value::Array(items) => items.into_iter().map(one).collect::<Result<_, _>>(),
            v => one(v).map(|x| vec![x]),
        }
        .map(List)
    }
}

/// The study file as written (see the module notes).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpecFile {
    /// Vehicles: `table-3.2`, `unit` or vehicle files.
    pub vehicle: Option<List<String>>,
    /// Structure classes.
    pub class: Option<List<String>>,
    /// Tasks: `lift`, `transport`, `manipulation` or task files.
    pub task: Option<List<String>>,
    /// Horizons N.
    pub n: Option<List<usize>>,
    /// Sampling periods T, s.
    pub t: Option<List<f64>>,
    /// Input-weight scales μ.
    pub mu: Option<List<f64>>,
    /// Swarm sizes.
    pub particles: Option<List<usize>>,
    /// Swarm iterations.
    pub iterations: Option<List<usize>>,
    /// Swarm seeds.
    pub seeds: Option<List<u64>>,
    /// With the fail-safe (rotor-failure) constraint or not.
    pub fail_safe: Option<List<bool>>,
    /// Swarm stall iterations.
    pub stall: Option<usize>,
    /// Polish the swarm's best design.
    pub polish: Option<bool>,
    /// Evaluation cap of the polish.
    pub polish_evaluations: Option<usize>,
    /// β range, rad.
    pub beta_range: Option<[f64; 2]>,
    /// γ range, rad.
    pub gamma_range: Option<[f64; 2]>,
}

/// The keys of a study file.
pub const SPEC_KEYS: &[&str] = &[
    "vehicle",
    "class",
    "task",
    "n",
    "t",
    "mu",
    "particles",
    "iterations",
    "seeds",
    "fail_safe",
    "stall",
    "polish",
    "polish_evaluations",
    "beta_range",
    "gamma_range",
];

/// A vehicle of the study: as written, and its constants.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StudyVehicle {
    /// As written in the study file.
    pub spec: String,
    /// Mass, kg.
    pub mass_kg: f64,
    /// Inertia about the centre of mass, row-major, kg·m².
    pub inertia_kg_m2: [f64; 9],
    /// Arm radius, m.
    pub arm_m: f64,
    /// Counter-torque constant κ, m.
    pub kappa_m: f64,
    /// Lower thrust limit per rotor, N.
    pub f_min_n: f64,
    /// Upper thrust limit per rotor, N.
    pub f_max_n: f64,
    /// Gravitational acceleration, m/s².
    pub gravity_m_s2: f64,
}

impl StudyVehicle {
    fn new(spec: &str, v: &Vehicle) -> Self {
        StudyVehicle {
            spec: spec.to_owned(),
            mass_kg: v.mass,
            inertia_kg_m2: core::array::from_fn(|k| v.inertia[(k / 3, k % 3)]),
            arm_m: v.arm,
            kappa_m: v.kappa,
            f_min_n: v.f_min,
            f_max_n: v.f_max,
            gravity_m_s2: v.gravity,
        }
    }
}

/// A task of the study: as written, its name, and a digest of its initial states.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StudyTask {
    /// As written in the study file.
    pub spec: String,
    /// The task's name.
    pub name: String,
    /// Number of initial states.
    pub states: usize,
    /// SHA-256 of the states' numbers (hex).
    pub digest: String,
}

impl StudyTask {
    fn new(spec: &str, task: &Task) -> Self {
        let mut h = Sha256::new();
        for s in &task.states {
            for v in s
                .position
                .iter()
                .chain(s.attitude.iter())
                .chain(s.twist.iter())
            {
                h.update(v.to_bits().to_le_bytes());
            }
        }
        StudyTask {
            spec: spec.to_owned(),
            name: task.name.clone(),
            states: task.states.len(),
            digest: hex(&h.finalize()),
        }
    }
}

/// The canonical study: every list spelled out and every input pinned down.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Study {
    /// Vehicles.
    pub vehicle: Vec<StudyVehicle>,
    /// Classes (`pctr`, `sctr`, `gtr`).
    pub class: Vec<String>,
    /// Tasks.
    pub task: Vec<StudyTask>,
    /// Horizons N.
    pub n: Vec<usize>,
    /// Periods T, s.
    pub t: Vec<f64>,
    /// Input-weight scales μ.
    pub mu: Vec<f64>,
    /// Swarm sizes.
    pub particles: Vec<usize>,
    /// Swarm iterations.
    pub iterations: Vec<usize>,
    /// Seeds.
    pub seeds: Vec<u64>,
    /// Fail-safe constraint on or off.
    pub fail_safe: Vec<bool>,
    /// Swarm stall iterations.
    pub stall: Option<usize>,
    /// Polish on or off.
    pub polish: bool,
    /// Evaluation cap of the polish (`None`: 100 per parameter).
    pub polish_evaluations: Option<usize>,
    /// β range, rad.
    pub beta_range: [f64; 2],
    /// γ range, rad.
    pub gamma_range: [f64; 2],
}

/// The parameters of one job: one value of every list.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JobParams {
    /// Vehicle as written.
    pub vehicle: String,
    /// Class.
    pub class: String,
    /// Task as written.
    pub task: String,
    /// Horizon N.
    pub n: usize,
    /// Period T, s.
    pub t: f64,
    /// μ.
    pub mu: f64,
    /// Swarm size.
    pub particles: usize,
    /// Swarm iterations.
    pub iterations: usize,
    /// Seed.
    pub seed: u64,
    /// Fail-safe constraint.
    pub fail_safe: bool,
}

/// One job of a study.
#[derive(Debug, Clone, PartialEq)]
pub struct Job {
    /// Position in the study's order (0-based).
    pub index: usize,
    /// Unique, file-name safe name: the index and the job's values.
    pub name: String,
    /// The values.
    pub params: JobParams,
}

impl Study {
    /// SHA-256 of the canonical JSON form (hex, 64 digits).
    pub fn hash(&self) -> String {
        // Serialising plain data into JSON cannot fail.
        let text = serde_json::to_string(self).unwrap_or_default();
        hex(&Sha256::digest(text.as_bytes()))
    }

    fn sizes(&self) -> [usize; 10] {
        [
            self.vehicle.len(),
            self.class.len(),
            self.task.len(),
            self.n.len(),
            self.t.len(),
            self.mu.len(),
            self.particles.len(),
            self.iterations.len(),
            self.seeds.len(),
            self.fail_safe.len(),
        ]
    }

    /// Number of jobs: the product of the list lengths.
    pub fn job_count(&self) -> usize {
        self.sizes().iter().product()
    }

    /// The jobs in the study's order: nested loops over vehicle, class, task, n, t, mu,
    /// particles, iterations, seeds, fail_safe, the last varying fastest.
    pub fn jobs(&self) -> Vec<Job> {
        let sizes = self.sizes();
        (0..self.job_count())
            .map(|index| {
                let mut at = [0; 10];
                let mut rest = index;
                for k in (0..10).rev() {
                    at[k] = rest % sizes[k];
                    rest /= sizes[k];
                }
                let params = JobParams {
                    vehicle: self.vehicle[at[0]].spec.clone(),
                    class: self.class[at[1]].clone(),
                    task: self.task[at[2]].spec.clone(),
                    n: self.n[at[3]],
                    t: self.t[at[4]],
                    mu: self.mu[at[5]],
                    particles: self.particles[at[6]],
                    iterations: self.iterations[at[7]],
                    seed: self.seeds[at[8]],
                    fail_safe: self.fail_safe[at[9]],
                };
                let name = self.job_name(index, &params);
                Job {
                    index,
                    name,
                    params,
                }
            })
            .collect()
    }

    /// `0007-table-3.2-sctr-transport-s2`: the index, vehicle, class, task and seed, and the
    /// value of every other list with more than one value.
    fn job_name(&self, index: usize, p: &JobParams) -> String {
        let width = self.job_count().saturating_sub(1).to_string().len().max(4);
        let mut parts = vec![
            format!("{index:0width$}"),
            label(&p.vehicle),
            p.class.clone(),
            label(&p.task),
        ];
        let sizes = self.sizes();
        let mut extra = |k: usize, s: String| {
            if sizes[k] > 1 {
                parts.push(s);
            }
        };
        extra(3, format!("n{}", p.n));
        extra(4, format!("t{}", p.t));
        extra(5, format!("mu{}", p.mu));
        extra(6, format!("p{}", p.particles));
        extra(7, format!("i{}", p.iterations));
        parts.push(format!("s{}", p.seed));
        if p.fail_safe {
            parts.push("failsafe".into());
        }
        parts
            .join("-")
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || "._-".contains(c) {
                    c
                } else {
                    '_'
                }
            })
            .collect()
    }
}

/// A vehicle or task as written, short: a built-in name, or a file's stem.
pub fn label(spec: &str) -> String {
    match spec {
        "table-3.2" | "unit" | "lift" | "transport" | "manipulation" => spec.to_owned(),
        path => Path::new(path)
            .file_stem()
            .map_or_else(|| path.to_owned(), |s| s.to_string_lossy().into_owned()),
    }
}

/// Lower-case hex digits of `bytes`.
pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// A study file read and checked: the canonical study and where its files are.
#[derive(Debug, Clone)]
pub struct LoadedSpec {
    /// The study.
    pub study: Study,
    /// The study file's folder (vehicle and task files are relative to it).
    pub base: PathBuf,
    /// The study file.
    pub path: PathBuf,
}

impl LoadedSpec {
    /// A vehicle or task as written, resolved against the study file's folder (built-in
    /// names and absolute paths unchanged).
    pub fn resolve(&self, spec: &str) -> String {
        resolve(&self.base, spec)
    }
}

fn resolve(base: &Path, spec: &str) -> String {
    match spec {
        "table-3.2" | "unit" | "lift" | "transport" | "manipulation" => spec.to_owned(),
        path if Path::new(path).is_absolute() => path.to_owned(),
        path => base.join(path).display().to_string(),
    }
}

/// Reads and checks a study file: every error names the file and the field.
pub fn load(path: &Path) -> Result<LoadedSpec, InputError> {
    let origin = path.display().to_string();
    let src = std::fs::read_to_string(path)
        .map_err(|e| InputError::whole(&origin, format!("cannot read: {e}")))?;
    let base = path
        .parent()
        .map(|p| {
            if p.as_os_str().is_empty() {
                Path::new(".")
            } else {
                p
            }
        })
        .unwrap_or(Path::new("."))
        .to_path_buf();
    let study = parse(&src, &origin, &base)?;
    Ok(LoadedSpec {
        study,
        base,
        path: path.to_path_buf(),
    })
}

/// Parses and checks a study file's text; `origin` names it in errors, `base` is the folder
/// its vehicle and task files are relative to.
pub fn parse(src: &str, origin: &str, base: &Path) -> Result<Study, InputError> {
    let table: toml::Table = src.parse().map_err(|e: toml::de::Error| {
        let msg = one_line(e.message());
        match e.span() {
            Some(span) => {
                let line = src[..span.start.min(src.len())].matches('\n').count() + 1;
                InputError::whole(origin, format!("line {line}: {msg}"))
            }
            None => InputError::whole(origin, msg),
        }
    })?;
    if let Some(key) = table.keys().find(|k| !SPEC_KEYS.contains(&k.as_str())) {
        return Err(InputError::field(
            origin,
            key.as_str(),
            format!("unknown key; expected one of {}", SPEC_KEYS.join(", ")),
        ));
    }
    let file: SpecFile = toml::Value::Table(table.clone())
        .try_into()
        .map_err(|e: toml::de::Error| locate(&table, origin, &e))?;
    check(file, origin, base)
}

/// Names the key whose value does not deserialize.
fn locate(table: &toml::Table, origin: &str, e: &toml::de::Error) -> InputError {
    fn bad<T: DeserializeOwned>(v: &toml::Value) -> Option<String> {
        T::deserialize(v.clone())
            .err()
            .map(|e: toml::de::Error| one_line(e.message()))
    }
    for (key, v) in table {
        let reason = match key.as_str() {
            "vehicle" | "class" | "task" => bad::<List<String>>(v),
            "n" | "particles" | "iterations" => bad::<List<usize>>(v),
            "t" | "mu" => bad::<List<f64>>(v),
            "seeds" => bad::<List<u64>>(v),
            "fail_safe" => bad::<List<bool>>(v),
            "stall" | "polish_evaluations" => bad::<usize>(v),
            "polish" => bad::<bool>(v),
            "beta_range" | "gamma_range" => bad::<[f64; 2]>(v),
            _ => None,
        };
        if let Some(reason) = reason {
            return InputError::field(origin, key.as_str(), reason);
        }
    }
    InputError::whole(origin, one_line(e.message()))
}

fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// The list of `key`, or its default; empty lists and repeated values are errors.
fn list<T: PartialEq + std::fmt::Debug>(
    origin: &str,
    key: &str,
    v: Option<List<T>>,
    default: T,
) -> Result<Vec<T>, InputError> {
    let items = v.map_or_else(|| vec![default], |l| l.0);
    if items.is_empty() {
        return Err(InputError::field(
            origin,
            key,
            "empty list: a study needs at least one value of every key",
        ));
    }
    for (i, x) in items.iter().enumerate() {
        if items[..i].contains(x) {
            return Err(InputError::field(
                origin,
                format!("{key}[{i}]"),
                format!("{x:?} appears twice"),
            ));
        }
    }
    Ok(items)
}

fn check(f: SpecFile, origin: &str, base: &Path) -> Result<Study, InputError> {
    let field = |key: &str, i: usize, reason: String| {
        InputError::field(origin, format!("{key}[{i}]"), reason)
    };
    let vehicles = list(origin, "vehicle", f.vehicle, "table-3.2".to_owned())?;
    let mut vehicle = Vec::with_capacity(vehicles.len());
    for (i, spec) in vehicles.iter().enumerate() {
        let v = vehicle_from_spec(&resolve(base, spec))
            .map_err(|e| field("vehicle", i, format!("`{spec}`: {e}")))?;
        // An untilted rotor set needs m·G/6 per rotor to hover, and any tilt needs more.
        let need = v.mass * v.gravity / 6.0;
        if need > v.f_max {
            return Err(field(
                "vehicle",
                i,
                format!(
                    "`{spec}` cannot hover: it needs {need:.4} N per rotor (m·G/6) even \
                     untilted, above f_max = {} N",
                    v.f_max
                ),
            ));
        }
        vehicle.push(StudyVehicle::new(spec, &v));
    }
    let class = list(origin, "class", f.class, "pctr".to_owned())?;
    for (i, c) in class.iter().enumerate() {
        <DesignClass as clap::ValueEnum>::from_str(c, false)
            .map_err(|_| field("class", i, format!("`{c}` is not one of pctr, sctr, gtr")))?;
    }
    let tasks = list(origin, "task", f.task, "lift".to_owned())?;
    let mut task = Vec::with_capacity(tasks.len());
    for (i, spec) in tasks.iter().enumerate() {
        let t = Task::from_spec(&resolve(base, spec))
            .map_err(|e| field("task", i, format!("`{spec}`: {e}")))?;
        task.push(StudyTask::new(spec, &t));
    }
    let n = list(origin, "n", f.n, 10)?;
    for (i, &h) in n.iter().enumerate() {
        if !SUPPORTED_HORIZONS.contains(&h) {
            return Err(field(
                "n",
                i,
                format!("horizon {h} is not one of {SUPPORTED_HORIZONS:?}"),
            ));
        }
    }
    let positive = |key: &str, xs: &[f64], what: &str| {
        xs.iter()
            .position(|&x| !(x > 0.0 && x.is_finite()))
            .map_or(Ok(()), |i| Err(field(key, i, format!("must be {what}"))))
    };
    let t = list(origin, "t", f.t, 1.0)?;
    positive("t", &t, "a positive number of seconds")?;
    let mu = list(origin, "mu", f.mu, 1.0)?;
    positive("mu", &mu, "positive")?;
    let particles = list(origin, "particles", f.particles, 30)?;
    if let Some(i) = particles.iter().position(|&p| p == 0) {
        return Err(field("particles", i, "must be at least 1".into()));
    }
    let iterations = list(origin, "iterations", f.iterations, 100)?;
    let seeds = list(origin, "seeds", f.seeds, 1)?;
    let fail_safe = list(origin, "fail_safe", f.fail_safe, false)?;
    let range = |key: &str, r: Option<[f64; 2]>| -> Result<[f64; 2], InputError> {
        let r = r.unwrap_or([-1.0, 1.0]);
        let half = std::f64::consts::FRAC_PI_2;
        if r[0].is_finite() && r[1].is_finite() && r[0] < r[1] && r[0] > -half && r[1] < half {
            Ok(r)
        } else {
            Err(InputError::field(
                origin,
                key,
                format!("{r:?}: need -π/2 < LO < HI < π/2 (rad)"),
            ))
        }
    };
    let beta_range = range("beta_range", f.beta_range)?;
    let gamma_range = range("gamma_range", f.gamma_range)?;
    if f.stall == Some(0) {
        return Err(InputError::field(origin, "stall", "must be at least 1"));
    }
    if f.polish_evaluations == Some(0) {
        return Err(InputError::field(
            origin,
            "polish_evaluations",
            "must be at least 1 (set polish = false to skip the polish)",
        ));
    }
    Ok(Study {
        vehicle,
        class,
        task,
        n,
        t,
        mu,
        particles,
        iterations,
        seeds,
        fail_safe,
        stall: f.stall,
        polish: f.polish.unwrap_or(true),
        polish_evaluations: f.polish_evaluations,
        beta_range,
        gamma_range,
    })
}
