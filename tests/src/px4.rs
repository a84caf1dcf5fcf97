//! PX4 SITL as the low level of a flight: finding the build, its working folder with the fahex
//! airframe, and starting it headless.
//!
//! The build is an unpacked PX4 SITL folder (`bin/px4`, `etc/`): the one named by
//! `FAHEX_PX4_SITL`, or else `px4-sitl.tar.gz` from the `shared/px4-sitl/` folder beside the
//! checkout, unpacked once with its `unpack.sh` into `target/px4-sitl/`. Each flight gets a
//! working folder of its own (PX4's parameters, dataman and ULog) with a copy of `etc/` that
//! holds the airframe [`AIRFRAME_ID`] written from the firmware's structure by `ground export
//! px4` plus the SITL settings of [`SITL_PARAMETERS`].

use std::io;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use fahex_firmware::config::FirmwareConfig;
use fahex_ground::export::{px4_text, Px4Deployment, Px4Format};

use crate::procs::ChildGuard;

/// Environment variable naming an unpacked PX4 SITL folder (with `bin/px4` and `etc/`).
pub const SITL_ENV: &str = "FAHEX_PX4_SITL";
/// The airframe number (SYS_AUTOSTART) of the fahex hexarotor in the working copy of `etc/`.
pub const AIRFRAME_ID: u32 = 22001;
/// PX4 instance 0's simulator port (PX4 connects to it).
pub const SIMULATOR_PORT: u16 = 4560;
/// PX4 instance 0's onboard (companion) link: PX4 listens on 14580 and sends to 14540.
pub const ONBOARD_REMOTE_PORT: u16 = 14540;

/// Settings for SITL only, after the airframe's: the motors on the simulator's outputs 1-6,
/// and no RC, GPS or magnetometer (the lab has mocap), logging from boot to shutdown.
pub const SITL_PARAMETERS: &[(&str, &str)] = &[
    ("PWM_MAIN_FUNC1", "101"),
    ("PWM_MAIN_FUNC2", "102"),
    ("PWM_MAIN_FUNC3", "103"),
    ("PWM_MAIN_FUNC4", "104"),
    ("PWM_MAIN_FUNC5", "105"),
    ("PWM_MAIN_FUNC6", "106"),
    ("COM_RC_IN_MODE", "4"),
    ("NAV_RCL_ACT", "0"),
    ("NAV_DLL_ACT", "0"),
    ("EKF2_MAG_TYPE", "5"),
    ("SYS_HAS_MAG", "0"),
    ("EKF2_GPS_CTRL", "0"),
    ("SYS_HAS_GPS", "0"),
    ("COM_ARM_WO_GPS", "1"),
    ("CBRK_SUPPLY_CHK", "894281"),
    ("SDLOG_MODE", "2"),
];

/// Errors of finding or starting PX4 SITL.
#[derive(Debug, thiserror::Error)]
pub enum Px4Error {
    #[error(
        "no PX4 SITL build: set {SITL_ENV} to an unpacked PX4 SITL folder (with bin/px4 and etc/), \
         or put px4-sitl.tar.gz and unpack.sh in {0}"
    )]
    Missing(String),
    #[error("{SITL_ENV}={0} has no bin/px4 and etc/")]
    NotABuild(String),
    #[error("unpacking PX4 SITL failed: {0}")]
    Unpack(String),
    #[error(
        "a PX4 SITL instance {0} is already running on this machine (it holds /tmp/px4_lock-{0}): \
         stop it first (e.g. `pkill -x px4`), or it would take this flight's simulator port"
    )]
    AlreadyRunning(u32),
    #[error("the firmware configuration: {0}")]
    Config(String),
    #[error("{0}")]
    Io(#[from] io::Error),
}

/// An unpacked PX4 SITL build.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Px4Sitl {
    /// The folder with `bin/px4` and `etc/`.
    pub dir: PathBuf,
}

/// The workspace's root (this crate's parent folder).
fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map_or_else(|| PathBuf::from("."), Path::to_path_buf)
}

/// The `shared/px4-sitl/` folder beside the checkout.
pub fn bundled_folder() -> PathBuf {
    workspace_root()
        .parent()
        .map_or_else(|| PathBuf::from(".."), Path::to_path_buf)
        .join("shared")
        .join("px4-sitl")
}

impl Px4Sitl {
    fn check(dir: PathBuf) -> Result<Self, Px4Error> {
        if dir.join("bin/px4").is_file() && dir.join("etc").is_dir() {
            Ok(Self { dir })
        } else {
            Err(Px4Error::NotABuild(dir.display().to_string()))
        }
    }

    /// The build named by `FAHEX_PX4_SITL`, or the bundled archive unpacked into
    /// `target/px4-sitl/` (once).
    pub fn locate() -> Result<Self, Px4Error> {
        if let Some(d) = std::env::var_os(SITL_ENV) {
            return Self::check(PathBuf::from(d));
        }
        let bundle = bundled_folder();
        let script = bundle.join("unpack.sh");
        if !script.is_file() || !bundle.join("px4-sitl.tar.gz").is_file() {
            return Err(Px4Error::Missing(bundle.display().to_string()));
        }
        let dest = workspace_root().join("target").join("px4-sitl");
        let out = Command::new("bash")
            .arg(&script)
            .arg(&dest)
            .stderr(Stdio::piped())
            .output()?;
        if !out.status.success() {
            return Err(Px4Error::Unpack(
                String::from_utf8_lossy(&out.stderr).trim().to_string(),
            ));
        }
        let dir = String::from_utf8_lossy(&out.stdout).trim().to_string();
        Self::check(PathBuf::from(dir))
    }

    /// Whether a PX4 SITL build can be found (for tests that need one).
    pub fn available() -> bool {
        Self::locate().is_ok()
    }

    /// Makes `work` PX4's working folder: a copy of `etc/` with the airframe for `cfg`'s
    /// structure, EKF2_EV_DELAY `ev_delay_ms`.
    pub fn prepare(
        &self,
        work: &Path,
        cfg: &FirmwareConfig,
        ev_delay_ms: f64,
    ) -> Result<(), Px4Error> {
        std::fs::create_dir_all(work)?;
        let etc = work.join("etc");
        if etc.exists() {
            std::fs::remove_dir_all(&etc)?;
        }
        copy_tree(&self.dir.join("etc"), &etc)?;
        let text = airframe(cfg, ev_delay_ms)?;
        let file = etc
            .join("init.d-posix/airframes")
            .join(format!("{AIRFRAME_ID}_fahex_hexarotor"));
        std::fs::write(file, text)?;
        Ok(())
    }

    /// Starts PX4 headless (instance 0) in `work` (prepared), its console into `log`.
    pub fn spawn(&self, work: &Path, log: &Path) -> Result<ChildGuard, Px4Error> {
        let out = std::fs::File::create(log)?;
        let err = out.try_clone()?;
        let mut cmd = Command::new(self.dir.join("bin/px4"));
        cmd.arg("-d")
            .arg(work.join("etc"))
            .arg("-w")
            .arg(work)
            .current_dir(work)
            .env("PX4_SYS_AUTOSTART", AIRFRAME_ID.to_string())
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err);
        Ok(ChildGuard::spawn("px4", &mut cmd)?)
    }
}

/// Whether PX4 SITL instance `n` is running on this machine: a running PX4 holds a record lock
/// on `/tmp/px4_lock-n` (and a second one started then exits at once).
pub fn instance_running(n: u32) -> bool {
    use std::os::fd::AsRawFd;
    let Ok(f) = std::fs::File::open(format!("/tmp/px4_lock-{n}")) else {
        return false;
    };
    // SAFETY: lockf(3) on a descriptor this function owns; F_TEST only asks, it takes no lock.
    unsafe { libc::lockf(f.as_raw_fd(), libc::F_TEST, 0) != 0 }
}

/// The airframe file for `cfg`'s structure and vehicle: `ground export px4 --format airframe`
/// with EKF2_EV_DELAY `ev_delay_ms`, then [`SITL_PARAMETERS`].
pub fn airframe(cfg: &FirmwareConfig, ev_delay_ms: f64) -> Result<String, Px4Error> {
    let s = cfg
        .structure()
        .map_err(|e| Px4Error::Config(e.to_string()))?;
    let deployment = Px4Deployment {
        ev_delay_ms,
        attitude_gain_per_s: cfg.px4.attitude_gain_per_s,
        ..Px4Deployment::default()
    };
    let mut text = px4_text(
        &s,
        Some(&deployment),
        Px4Format::Airframe,
        cfg.mavlink.system_id,
        1,
        "the firmware's configuration",
    );
    text += "\n# PX4 SITL with the fahex harness as its simulator\n";
    for (name, value) in SITL_PARAMETERS {
        text += &format!("param set-default {name} {value}\n");
    }
    Ok(text)
}

/// The ULog files PX4 wrote in `work` (`log/<date>/<time>.ulg`), oldest first.
pub fn ulogs(work: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let Ok(days) = std::fs::read_dir(work.join("log")) else {
        return out;
    };
    for d in days.flatten() {
        if let Ok(files) = std::fs::read_dir(d.path()) {
            out.extend(
                files
                    .flatten()
                    .map(|f| f.path())
                    .filter(|p| p.extension().is_some_and(|e| e == "ulg")),
            );
        }
    }
    out.sort();
    out
}

fn copy_tree(from: &Path, to: &Path) -> io::Result<()> {
    std::fs::create_dir_all(to)?;
    for e in std::fs::read_dir(from)? {
        let e = e?;
        let target = to.join(e.file_name());
        if e.file_type()?.is_dir() {
            copy_tree(&e.path(), &target)?;
        } else {
            std::fs::copy(e.path(), &target)?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The airframe carries the firmware structure's geometry and every SITL setting.
    #[test]
    fn the_sitl_airframe_has_the_geometry_and_the_sitl_settings() {
        let cfg = FirmwareConfig::default();
        let a = airframe(&cfg, 150.0).unwrap();
        assert!(a.starts_with("#!/bin/sh"));
        assert!(a.contains("param set-default CA_ROTOR_COUNT 6"));
        assert!(a.contains("param set-default EKF2_EV_DELAY 150"));
        // PX4's attitude gains are the ones the firmware inverts.
        assert!(a.contains("param set-default MC_ROLL_P 12\n"), "{a}");
        assert!(a.contains("param set-default MC_YAW_P 4\n"), "{a}");
        for (n, v) in SITL_PARAMETERS {
            assert!(a.contains(&format!("param set-default {n} {v}\n")), "{n}");
        }
    }
}
