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
    /// Refused while armed: changes the failsafe or the command limits under the controller.
    pub disarmed_only: bool,
    pub get: fn(&FirmwareConfig) -> f64,
    pub set: fn(&mut FirmwareConfig, f64),
}

impl core::fmt::Debug for ParamDef {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "{} ({})", self.name, self.field)
    }
}

macro_rules! param {
    ($name:literal, $field:literal, $disarmed:expr, $($path:tt)+) => {
        ParamDef {
            name: $name,
            field: $field,
            disarmed_only: $disarmed,
            get: |c| c.$($path)+,
            set: |c, v| c.$($path)+ = v,
        }
    };
}

/// Every parameter, in PARAM_VALUE index order.
pub const PARAMS: [ParamDef; 15] = [
    param!(
        "MIS_TAKEOFF_ALT",
        "ground_station.takeoff_height_m",
        false,
        ground_station.takeoff_height_m
    ),
    param!(
        "GS_LAND_SPEED",
        "ground_station.land_speed_m_s",
        false,
        ground_station.land_speed_m_s
    ),
    param!(
        "GS_TD_HEIGHT",
        "ground_station.touchdown_height_m",
        false,
        ground_station.touchdown_height_m
    ),
    param!(
        "GS_TD_SPEED",
        "ground_station.touchdown_speed_m_s",
        false,
        ground_station.touchdown_speed_m_s
    ),
    param!(
        "GS_TD_TIME",
        "ground_station.touchdown_time_s",
        false,
        ground_station.touchdown_time_s
    ),
    param!(
        "LIM_REF_MIN_X",
        "limits.reference_min_m[0]",
        false,
        limits.reference_min_m[0]
    ),
    param!(
        "LIM_REF_MIN_Y",
        "limits.reference_min_m[1]",
        false,
        limits.reference_min_m[1]
    ),
    param!(
        "LIM_REF_MIN_Z",
        "limits.reference_min_m[2]",
        false,
        limits.reference_min_m[2]
    ),
    param!(
        "LIM_REF_MAX_X",
        "limits.reference_max_m[0]",
        false,
        limits.reference_max_m[0]
    ),
    param!(
        "LIM_REF_MAX_Y",
        "limits.reference_max_m[1]",
        false,
        limits.reference_max_m[1]
    ),
    param!(
        "LIM_REF_MAX_Z",
        "limits.reference_max_m[2]",
        false,
        limits.reference_max_m[2]
    ),
    param!(
        "LIM_MAX_RATE",
        "limits.max_rate_rad_s",
        true,
        limits.max_rate_rad_s
    ),
    param!(
        "FS_FALLBACK_MAX",
        "failsafe.fallback_max_s",
        true,
        failsafe.fallback_max_s
    ),
    param!(
        "FS_MAX_TILT",
        "failsafe.max_tilt_rad",
        true,
        failsafe.max_tilt_rad
    ),
    param!(
        "FS_TILT_TIME",
        "failsafe.tilt_time_s",
        true,
        failsafe.tilt_time_s
    ),
];

/// The values the flight loop applies after a set: every parameter's field, by name.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tunables {
    pub ground_station: crate::config::GroundStationConfig,
    pub reference_min_m: [f64; 3],
    pub reference_max_m: [f64; 3],
    pub max_rate_rad_s: f64,
    pub fallback_max_s: f64,
    pub max_tilt_rad: f64,
    pub tilt_time_s: f64,
}

impl Tunables {
    pub fn of(cfg: &FirmwareConfig) -> Self {
        Self {
            ground_station: cfg.ground_station,
            reference_min_m: cfg.limits.reference_min_m,
            reference_max_m: cfg.limits.reference_max_m,
            max_rate_rad_s: cfg.limits.max_rate_rad_s,
            fallback_max_s: cfg.failsafe.fallback_max_s,
            max_tilt_rad: cfg.failsafe.max_tilt_rad,
            tilt_time_s: cfg.failsafe.tilt_time_s,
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
    if !value.is_finite() {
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
        }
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
}
