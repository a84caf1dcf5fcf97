//! The parameters ground stations read and set (PARAM_REQUEST_LIST, PARAM_REQUEST_READ,
//! PARAM_SET, PARAM_VALUE): the configuration fields the firmware can change while it runs,
//! each named in at most 16 characters, with its TOML field. A set is checked by the same
//! validation as the TOML file (`FirmwareConfig::validate`) off the control thread; the flight
//! loop then applies it ([`crate::flight::Input::Tune`]). Fields marked `disarmed_only` are
//! refused while armed (docs/ground-station.md lists them all).

use crate::config::FirmwareConfig;

/// One parameter.
#[derive(Clone, Copy)]
pub struct ParamDef {
    /// The MAVLink name (at most 16 characters).
    pub name: &'static str,
    /// The configuration field it is (`section.key`, with `[i]` for an array element).
    pub field: &'static str,
    /// Refused while armed: changes the failsafe, the command limits, the controller or the
    /// observers under the flight.
    pub disarmed_only: bool,
    pub get: fn(&FirmwareConfig) -> f64,
    pub set: fn(&mut FirmwareConfig, f64),
}

impl ParamDef {
    /// The field's unit ("1": none), from its declaration.
    pub fn unit(&self) -> String {
        fahex_core::config::schema::unit_at(crate::config::schema(), self.field)
            .unwrap_or_else(|| "1".into())
    }

    /// Whether `±inf` is a value of the field (an input bound that is off), so that PARAM_SET
    /// may send one.
    pub fn infinite_ok(&self) -> bool {
        fahex_core::config::schema::infinite_ok(crate::config::schema(), self.field)
    }
}

impl core::fmt::Debug for ParamDef {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "{} ({})", self.name, self.field)
    }
}

/// The table below, one line per parameter or per axis family: name, `flight` or `disarmed`,
/// and the field's path in [`FirmwareConfig`], which is also its TOML key. `xyz` stands for
/// the three elements of a world-axis array (`_X`, `_Y`, `_Z`), `xyz_rpy` for the six of a
/// body wrench-shaped one (`_X` … `_RZ`). The unit, the range and whether an infinity is a
/// value are the field's declaration ([`crate::config::schema`]).
macro_rules! params {
    (@one $name:expr, $when:ident, $($path:tt)+) => {
        ParamDef {
            name: $name,
            field: stringify!($($path)+),
            disarmed_only: params!(@when $when),
            get: |c| c.$($path)+,
            set: |c, v| c.$($path)+ = v,
        }
    };
    (@when flight) => { false };
    (@when disarmed) => { true };
    (@acc [$($done:expr,)*]) => { [$($done,)*] };
    (@acc [$($done:expr,)*] $name:literal $when:ident xyz ($($path:tt)+); $($rest:tt)*) => {
        params!(@acc [$($done,)*
            params!(@one concat!($name, "_X"), $when, $($path)+[0]),
            params!(@one concat!($name, "_Y"), $when, $($path)+[1]),
            params!(@one concat!($name, "_Z"), $when, $($path)+[2]),
        ] $($rest)*)
    };
    (@acc [$($done:expr,)*] $name:literal $when:ident xyz_rpy ($($path:tt)+); $($rest:tt)*) => {
        params!(@acc [$($done,)*] $name $when xyz ($($path)+); $name $when rpy ($($path)+);
            $($rest)*)
    };
    (@acc [$($done:expr,)*] $name:literal $when:ident rpy ($($path:tt)+); $($rest:tt)*) => {
        params!(@acc [$($done,)*
            params!(@one concat!($name, "_RX"), $when, $($path)+[3]),
            params!(@one concat!($name, "_RY"), $when, $($path)+[4]),
            params!(@one concat!($name, "_RZ"), $when, $($path)+[5]),
        ] $($rest)*)
    };
    (@acc [$($done:expr,)*] $name:literal $when:ident ($($path:tt)+); $($rest:tt)*) => {
        params!(@acc [$($done,)* params!(@one $name, $when, $($path)+),] $($rest)*)
    };
    ($($table:tt)*) => { params!(@acc [] $($table)*) };
}

/// Every parameter, in PARAM_VALUE index order (new ones are appended, so indices stay).
#[rustfmt::skip]
pub const PARAMS: [ParamDef; 55] = params! {
    "MIS_TAKEOFF_ALT" flight (ground_station.takeoff_height_m);
    "GS_LAND_SPEED" flight (ground_station.land_speed_m_s);
    "GS_TD_HEIGHT" flight (ground_station.touchdown_height_m);
    "GS_TD_SPEED" flight (ground_station.touchdown_speed_m_s);
    "GS_TD_TIME" flight (ground_station.touchdown_time_s);
    "LIM_REF_MIN" flight xyz (limits.reference_min_m);
    "LIM_REF_MAX" flight xyz (limits.reference_max_m);
    "LIM_MAX_RATE" disarmed (limits.max_rate_rad_s);
    "FS_FALLBACK_MAX" disarmed (failsafe.fallback_max_s);
    "FS_MAX_TILT" disarmed (failsafe.max_tilt_rad);
    "FS_TILT_TIME" disarmed (failsafe.tilt_time_s);
    "FS_MOCAP_TO" disarmed (failsafe.mocap_timeout_s);
    "FS_LL_TO" disarmed (failsafe.low_level_timeout_s);
    "FS_ARM_CONF_TO" disarmed (failsafe.arm_confirm_timeout_s);
    "FS_RECOVER_T" disarmed (failsafe.recover_after_s);
    "NMPC_QP" disarmed xyz_rpy (controller.q_pose);
    "NMPC_QV" disarmed xyz_rpy (controller.q_twist);
    "NMPC_QU" disarmed xyz_rpy (controller.q_input);
    "NMPC_ULO" disarmed xyz_rpy (controller.input_lower);
    "NMPC_UHI" disarmed xyz_rpy (controller.input_upper);
    "OBS_BW" disarmed (observer.bandwidth_rad_s);
    "OBS_MAX_ACC" disarmed (observer.max_accel_m_s2);
    "OBS_IMU_TAU" disarmed (observer.imu_time_constant_s);
    "OBS_IMU_BIAS_BW" disarmed (observer.imu_bias_bandwidth_rad_s);
    "OBS_ANG_BW" disarmed (observer.angular_bandwidth_rad_s);
    "OBS_MAX_ANG_ACC" disarmed (observer.max_angular_accel_rad_s2);
};

/// What the flight loop applies after a set: the values now in force of every section a
/// parameter belongs to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tunables {
    pub ground_station: crate::config::GroundStationConfig,
    pub limits: crate::config::LimitsConfig,
    /// The core's failsafe settings (`FirmwareConfig::failsafe_config`).
    pub failsafe: fahex_core::failsafe::FailsafeConfig,
    pub controller: crate::config::ControllerConfig,
    pub observer: fahex_core::observer::ObserverConfig,
}

impl Tunables {
    pub fn of(cfg: &FirmwareConfig) -> Self {
        Self {
            ground_station: cfg.ground_station,
            limits: cfg.limits,
            failsafe: cfg.failsafe_config(),
            controller: cfg.controller,
            observer: cfg.observer,
        }
    }
}

/// The index of a parameter by its MAVLink name (the NUL padding of the wire field removed).
pub fn index_of(name: &str) -> Option<usize> {
    let name = name.trim_end_matches('\0');
    PARAMS.iter().position(|p| p.name == name)
}

/// Why a set was refused.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SetError {
    Unknown,
    /// The value fails the configuration's validation: the reason (with the field when it is
    /// another one than the parameter's, e.g. a reference outside a shrunk box).
    Invalid(String),
    /// The parameter cannot change while armed.
    Armed,
}

/// Sets parameter `index` to `value` in `cfg` if the result validates; `cfg` is unchanged
/// otherwise.
pub fn set(
    cfg: &mut FirmwareConfig,
    index: usize,
    value: f64,
    armed: bool,
) -> Result<(), SetError> {
    let p = PARAMS.get(index).ok_or(SetError::Unknown)?;
    if p.disarmed_only && armed {
        return Err(SetError::Armed);
    }
    if value.is_nan() || (value.is_infinite() && !p.infinite_ok()) {
        return Err(SetError::Invalid("must be finite".into()));
    }
    let mut next = cfg.clone();
    (p.set)(&mut next, value);
    next.validate().map_err(|e| {
        SetError::Invalid(if e.field == p.field {
            e.reason
        } else {
            format!("{} {}", e.field, e.reason)
        })
    })?;
    *cfg = next;
    Ok(())
}

/// Parameter values kept across restarts (`links.param_file`, `--param-file`): a TOML table of
/// `NAME = value`, the values set by ground stations on top of the configuration file, read
/// at start and rewritten after every accepted set (as PX4 saves its parameters). Delete the
/// file to go back to the configuration file's values.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamStore {
    path: std::path::PathBuf,
    values: std::collections::BTreeMap<String, f64>,
}

impl ParamStore {
    /// The store at `path`; a file that does not exist yet is an empty store. An unreadable or
    /// malformed file, or an unknown name, is an error naming the file.
    pub fn open(path: &std::path::Path) -> Result<Self, crate::config::ConfigError> {
        use crate::config::ConfigError;
        let at = |mut e: ConfigError| {
            e.file = Some(path.to_path_buf());
            e
        };
        let values = match std::fs::read_to_string(path) {
            Ok(text) => {
                toml::from_str::<std::collections::BTreeMap<String, f64>>(&text).map_err(|e| {
                    at(ConfigError::new(
                        "",
                        format!("not a table of NAME = number: {e}"),
                    ))
                })?
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Default::default(),
            Err(e) => return Err(at(ConfigError::new("", format!("cannot read: {e}")))),
        };
        if let Some(name) = values.keys().find(|n| index_of(n).is_none()) {
            return Err(at(ConfigError::new(name, "no such parameter")));
        }
        Ok(Self {
            path: path.to_path_buf(),
            values,
        })
    }

    pub fn path(&self) -> &std::path::Path {
        &self.path
    }

    /// The stored values, by name.
    pub fn values(&self) -> impl Iterator<Item = (&str, f64)> {
        self.values.iter().map(|(k, v)| (k.as_str(), *v))
    }

    /// Sets every stored value in `cfg` (disarmed), each checked as a PARAM_SET is; the first
    /// one refused is an error naming the file and the parameter, and `cfg` is then unchanged.
    pub fn apply(&self, cfg: &mut FirmwareConfig) -> Result<(), crate::config::ConfigError> {
        let mut next = cfg.clone();
        for (name, v) in self.values() {
            let i = index_of(name).expect("names checked at open");
            set(&mut next, i, v, false).map_err(|e| {
                let why = match e {
                    SetError::Invalid(why) => why,
                    e => format!("{e:?}"),
                };
                let mut e = crate::config::ConfigError::new(name, why);
                e.file = Some(self.path.clone());
                e
            })?;
        }
        *cfg = next;
        Ok(())
    }

    /// Records `name = value` and rewrites the file (a temporary beside it, then renamed, so a
    /// power cut leaves the old file or the new one).
    pub fn record(&mut self, name: &str, value: f64) -> std::io::Result<()> {
        self.values.insert(name.to_string(), value);
        let text = toml::to_string(&self.values).map_err(std::io::Error::other)?;
        let mut tmp = self.path.clone().into_os_string();
        tmp.push(".tmp");
        std::fs::write(&tmp, text)?;
        std::fs::rename(&tmp, &self.path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_fit_mavlink_and_are_unique() {
        for (i, p) in PARAMS.iter().enumerate() {
            assert!(!p.name.is_empty() && p.name.len() <= 16, "{p:?}");
            assert_eq!(index_of(p.name), Some(i), "{p:?}");
        }
        assert_eq!(index_of("MIS_TAKEOFF_ALT\0\0"), Some(0));
        // Indices are on the wire (PARAM_VALUE.param_index): the axis families expand in place.
        for (name, index) in [
            ("LIM_REF_MIN_X", 5),
            ("LIM_REF_MAX_Z", 10),
            ("LIM_MAX_RATE", 11),
            ("NMPC_QP_X", 19),
            ("NMPC_QP_RZ", 24),
            ("NMPC_UHI_RZ", 48),
            ("OBS_MAX_ANG_ACC", 54),
        ] {
            assert_eq!(index_of(name), Some(index), "{name}");
        }
        assert_eq!(PARAMS[10].field, "limits.reference_max_m[2]");
        assert_eq!(PARAMS[24].field, "controller.q_pose[5]");
        assert_eq!(index_of("NOPE"), None);
    }

    /// Each parameter reads its TOML field: set through the table, read back from the field.
    #[test]
    fn each_parameter_is_its_field() {
        for (i, p) in PARAMS.iter().enumerate() {
            let mut c = FirmwareConfig::default();
            let v = (p.get)(&c);
            // A valid nearby value: 90 % of the default (the box's minima are negative or 0).
            let want = if v == 0.0 { -0.5 } else { 0.9 * v };
            set(&mut c, i, want, false).unwrap_or_else(|e| panic!("{p:?}: {e:?}"));
            assert_eq!((p.get)(&c), want, "{p:?}");
            let text = toml::to_string(&c).unwrap();
            let back = FirmwareConfig::from_toml_str(&text, None).unwrap();
            assert_eq!((p.get)(&back), want, "{p:?}");
            // `field` is the key of the TOML file: the value stands there.
            let table: toml::Value = toml::from_str(&text).unwrap();
            assert_eq!(toml_at(&table, p.field), Some(want), "{p:?}");
        }
    }

    /// The number at a `section.key` or `section.key[i]` path of a TOML document.
    fn toml_at(doc: &toml::Value, path: &str) -> Option<f64> {
        let mut v = doc;
        for (key, index) in fahex_core::config::schema::path_parts(path) {
            v = v.get(key)?;
            if let Some(i) = index {
                v = v.get(i)?;
            }
        }
        v.as_float().or_else(|| v.as_integer().map(|i| i as f64))
    }

    /// Invalid values are refused with the validation's field and leave the configuration as
    /// it was; limits and failsafe values are refused while armed.
    #[test]
    fn refusals_name_the_field_and_change_nothing() {
        let mut c = FirmwareConfig::default();
        let before = c.clone();
        let i = index_of("GS_LAND_SPEED").unwrap();
        let e = set(&mut c, i, -1.0, false).unwrap_err();
        assert_eq!(e, SetError::Invalid("must be positive and finite".into()));
        let i = index_of("MIS_TAKEOFF_ALT").unwrap();
        match set(&mut c, i, 50.0, false).unwrap_err() {
            SetError::Invalid(s) => {
                assert!(s.starts_with("must be inside"), "{s}")
            }
            e => panic!("{e:?}"),
        }
        assert!(matches!(
            set(&mut c, i, f64::NAN, false),
            Err(SetError::Invalid(_))
        ));
        let i = index_of("LIM_MAX_RATE").unwrap();
        assert_eq!(set(&mut c, i, 3.0, true), Err(SetError::Armed));
        assert_eq!(c, before);
        assert_eq!(set(&mut c, 99, 1.0, false), Err(SetError::Unknown));
        // Safe in flight: accepted while armed.
        let i = index_of("MIS_TAKEOFF_ALT").unwrap();
        set(&mut c, i, 1.5, true).unwrap();
        assert_eq!(c.ground_station.takeoff_height_m, 1.5);
    }

    /// The controller's and the observers' parameters go through the same checks as the file:
    /// a zero input weight, bounds that exclude the hover input, a negative bandwidth are
    /// refused; an input bound may be switched off with an infinity, other fields may not.
    #[test]
    fn controller_and_observer_values_are_validated() {
        let mut c = FirmwareConfig::default();
        let before = c.clone();
        let refused = |c: &mut FirmwareConfig, name: &str, v: f64| {
            let i = index_of(name).unwrap();
            match set(c, i, v, false) {
                Err(SetError::Invalid(why)) => why,
                r => panic!("{name} = {v}: {r:?}"),
            }
        };
        assert!(refused(&mut c, "NMPC_QU_X", 0.0).contains("must be positive"));
        assert!(refused(&mut c, "NMPC_QP_RZ", -1.0).contains("non-negative"));
        let why = refused(&mut c, "NMPC_UHI_Z", 1.0);
        assert!(why.contains("hover input"), "{why}");
        let why = refused(&mut c, "OBS_BW", -2.0);
        assert!(why.contains("positive"), "{why}");
        assert!(refused(&mut c, "FS_MOCAP_TO", f64::INFINITY).contains("finite"));
        assert!(refused(&mut c, "NMPC_ULO_X", f64::NAN).contains("finite"));
        assert_eq!(c, before);
        let i = index_of("NMPC_ULO_X").unwrap();
        set(&mut c, i, f64::NEG_INFINITY, false).unwrap();
        assert_eq!(c.controller.input_lower[0], f64::NEG_INFINITY);
        // Every one of them waits for the vehicle to be disarmed.
        for p in PARAMS.iter() {
            if ["controller.", "observer.", "failsafe."]
                .iter()
                .any(|s| p.field.starts_with(s))
            {
                assert!(p.disarmed_only, "{p:?}");
            }
        }
    }

    /// Stored values survive a restart: recorded, read back by a new store, applied as the
    /// same sets; a value the configuration refuses or an unknown name stops the start with the
    /// file and the parameter named.
    #[test]
    fn stored_values_are_read_back_and_checked() {
        let dir = std::env::temp_dir().join(format!("fahex-params-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("params.toml");
        let _ = std::fs::remove_file(&path);
        let mut store = ParamStore::open(&path).unwrap();
        assert_eq!(store.values().count(), 0);
        store.record("NMPC_QP_Z", 12.5).unwrap();
        store.record("NMPC_UHI_RZ", f64::INFINITY).unwrap();
        store.record("GS_LAND_SPEED", 0.2).unwrap();
        let back = ParamStore::open(&path).unwrap();
        assert_eq!(back, store);
        let mut c = FirmwareConfig::default();
        back.apply(&mut c).unwrap();
        assert_eq!(c.controller.q_pose[2], 12.5);
        assert_eq!(c.controller.input_upper[5], f64::INFINITY);
        assert_eq!(c.ground_station.land_speed_m_s, 0.2);
        let mut expected = FirmwareConfig::default();
        for (n, v) in [("NMPC_QP_Z", 12.5), ("GS_LAND_SPEED", 0.2)] {
            set(&mut expected, index_of(n).unwrap(), v, false).unwrap();
        }
        assert_eq!(c, expected);

        std::fs::write(&path, "GS_LAND_SPEED = -1.0\n").unwrap();
        let mut c = FirmwareConfig::default();
        let e = ParamStore::open(&path).unwrap().apply(&mut c).unwrap_err();
        assert_eq!(e.field, "GS_LAND_SPEED");
        assert_eq!(e.file.as_deref(), Some(path.as_path()));
        assert_eq!(c, FirmwareConfig::default());
        std::fs::write(&path, "NOPE = 1.0\n").unwrap();
        assert_eq!(ParamStore::open(&path).unwrap_err().field, "NOPE");
        std::fs::write(&path, "GS_LAND_SPEED = \"fast\"\n").unwrap();
        assert!(ParamStore::open(&path).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// docs/ground-station.md lists every parameter (an axis family such as `NMPC_QP_X … _RZ`
    /// by its first member).
    #[test]
    fn the_guide_lists_every_parameter() {
        let doc = include_str!("../../docs/ground-station.md");
        for p in PARAMS.iter() {
            let family = ["_X", "_Y", "_Z", "_RX", "_RY", "_RZ"]
                .iter()
                .find_map(|a| p.name.strip_suffix(a))
                .map(|f| format!("{f}_X"));
            assert!(
                doc.contains(&format!("| {} |", p.name))
                    || family.is_some_and(|f| doc.contains(&format!("| {f}"))),
                "{p:?}"
            );
        }
    }

    /// Units and infinities come from the fields' declarations: by the key's suffix, by an
    /// explicit unit (one per element for the input bounds), dimensionless otherwise. The
    /// expected values are the units of the guide's parameter table.
    #[test]
    fn units_are_the_fields_declarations() {
        for (name, unit, inf) in [
            ("MIS_TAKEOFF_ALT", "m", false),
            ("GS_LAND_SPEED", "m/s", false),
            ("GS_TD_TIME", "s", false),
            ("LIM_MAX_RATE", "rad/s", false),
            ("FS_MAX_TILT", "rad", false),
            ("NMPC_QP_X", "1", false),
            ("NMPC_ULO_Z", "m/s²", true),
            ("NMPC_ULO_RX", "rad/s²", true),
            ("NMPC_UHI_RZ", "rad/s²", true),
            ("OBS_BW", "rad/s", false),
            ("OBS_MAX_ACC", "m/s²", false),
            ("OBS_MAX_ANG_ACC", "rad/s²", false),
        ] {
            let p = &PARAMS[index_of(name).unwrap()];
            assert_eq!((p.unit().as_str(), p.infinite_ok()), (unit, inf), "{name}");
        }
    }
}
