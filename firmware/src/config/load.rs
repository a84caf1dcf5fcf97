//! Loading: the TOML text and the files it names, with errors naming the field.

use std::path::Path;

use fahex_core::config::WaypointFile;
use serde::Deserialize;

use super::{ConfigError, FirmwareConfig, ScheduleEntry};

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ScheduleFile {
    schedule: Vec<ScheduleEntry>,
}

/// 64-bit FNV-1a hash (identifies the configuration in the flight log).
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= u64::from(*b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// A TOML text deserialized, the error at the field serde was reading
/// ([`fahex_core::config::from_toml`]).
fn from_toml<T: serde::de::DeserializeOwned>(text: &str) -> Result<T, ConfigError> {
    fahex_core::config::from_toml(text, "")
        .map_err(|e| ConfigError::new(e.field.as_deref().unwrap_or(""), e.reason))
}

/// Settings renamed since the first release (consistent unit suffixes: `_m_s`, `_m_s2`).
pub const RENAMED_KEYS: &[fahex_core::config::RenamedKey] = &[
    ("observer.max_accel_mps2", "observer.max_accel_m_s2"),
    ("observer.takeoff_ramp_mps3", "observer.takeoff_ramp_m_s3"),
    ("fallback.descent_accel_mps2", "fallback.descent_accel_m_s2"),
    (
        "fallback.integral_limit_mps2",
        "fallback.integral_limit_m_s2",
    ),
];

impl FirmwareConfig {
    /// Parses and validates a configuration text. Relative `schedule_file` paths are taken
    /// relative to `base_dir`.
    pub fn from_toml_str(text: &str, base_dir: Option<&Path>) -> Result<Self, ConfigError> {
        if let Some((old, new)) = fahex_core::config::renamed_key(text, RENAMED_KEYS) {
            return Err(ConfigError::new(old, format!("renamed: write `{new}`")));
        }
        let mut cfg: FirmwareConfig = from_toml(text)?;
        if let Some(f) = cfg.reference.schedule_file.clone() {
            let path = match base_dir {
                Some(b) if f.is_relative() => b.join(&f),
                _ => f,
            };
            let s = std::fs::read_to_string(&path).map_err(|e| {
                ConfigError::new(
                    "reference.schedule_file",
                    format!("cannot read {}: {e}", path.display()),
                )
            })?;
            let sf: ScheduleFile = from_toml(&s).map_err(|inner| {
                ConfigError::new(
                    "reference.schedule_file",
                    format!("{}: {} {}", path.display(), inner.field, inner.reason),
                )
            })?;
            cfg.reference.schedule.extend(sf.schedule);
        }
        if let Some(f) = cfg.reference.trajectory_file.clone() {
            let field = "reference.trajectory_file";
            if !cfg.reference.trajectory.is_empty() {
                return Err(ConfigError::new(
                    field,
                    "give the trajectory inline (reference.trajectory) or in a file, not both",
                ));
            }
            let path = match base_dir {
                Some(b) if f.is_relative() => b.join(&f),
                _ => f,
            };
            let wps = fahex_core::config::load_trajectory(&path)
                .map_err(|e| ConfigError::new(field, e.to_string()))?;
            cfg.reference.trajectory = wps.into_iter().map(WaypointFile::from).collect();
            cfg.reference.trajectory_file = None;
        }
        cfg.validate()?;
        crate::reference::plan(&cfg)?;
        Ok(cfg)
    }

    /// Reads, parses and validates a configuration file; errors carry the file name.
    pub fn load(path: &Path) -> Result<(Self, u64), ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError {
            field: String::new(),
            reason: format!("cannot read the configuration: {e}"),
            file: Some(path.to_path_buf()),
        })?;
        let mut cfg = Self::from_toml_str(&text, path.parent()).map_err(|mut e| {
            e.file = Some(path.to_path_buf());
            e
        })?;
        if let (Some(k), Some(base)) = (&cfg.security.signing_key_file, path.parent()) {
            if k.is_relative() {
                cfg.security.signing_key_file = Some(base.join(k));
            }
        }
        Ok((cfg, fnv1a64(text.as_bytes())))
    }
}

/// Reads a MAVLink 2 signing key (see [`fahex_link::key`]).
pub fn read_signing_key(path: &Path) -> Result<[u8; 32], ConfigError> {
    fahex_link::key::read_signing_key(path)
        .map_err(|e| ConfigError::new("security.signing_key_file", e.to_string()))
}

pub use fahex_link::key::parse_signing_key;
