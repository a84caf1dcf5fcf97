//! Where the `fahex-firmware` and `sim-harness` binaries are, and building them.
//!
//! Cargo builds a dependency's library, never its binaries, so the launcher finds them in its
//! own target directory (`target/<profile>/`, beside itself) and, when started by cargo, first
//! asks cargo to bring them up to date (`cargo build -p fahex-firmware -p fahex-sim --bins`
//! with its own profile and target directory: a no-op when nothing changed). End-to-end tests
//! cannot do that (cargo holds the build directory while tests run), so they use the binaries
//! of their own profile, which `cargo test --workspace` builds with every other target.
//! `FAHEX_E2E_BIN_DIR` overrides the directory in both cases.

use std::path::{Path, PathBuf};
use std::process::Command;

/// File name of the firmware binary.
pub const FIRMWARE_BIN: &str = "fahex-firmware";
/// File name of the harness binary.
pub const HARNESS_BIN: &str = "sim-harness";
/// Environment variable naming the directory that holds both binaries.
pub const BIN_DIR_ENV: &str = "FAHEX_E2E_BIN_DIR";

/// Errors locating or building the binaries.
#[derive(Debug, thiserror::Error)]
pub enum BinError {
    #[error(
        "{missing} not found in {dir}; build it with `cargo build{profile} -p fahex-firmware -p fahex-sim --bins` \
         (or run `cargo test --workspace`), or set {BIN_DIR_ENV}"
    )]
    Missing {
        missing: String,
        dir: String,
        profile: String,
    },
    #[error("cannot find this program's own path: {0}")]
    SelfPath(std::io::Error),
    #[error("cannot run cargo to build the binaries: {0}")]
    Cargo(std::io::Error),
    #[error("building the firmware and harness binaries failed ({0})")]
    BuildFailed(std::process::ExitStatus),
}

/// Paths of the two programs of a flight.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Binaries {
    pub firmware: PathBuf,
    pub harness: PathBuf,
}

impl Binaries {
    /// Both binaries in `dir`.
    pub fn in_dir(dir: &Path) -> Result<Self, BinError> {
        let firmware = dir.join(FIRMWARE_BIN);
        let harness = dir.join(HARNESS_BIN);
        for p in [&firmware, &harness] {
            if !p.is_file() {
                let profile = match dir.file_name().and_then(|n| n.to_str()) {
                    Some("release") => " --release".to_string(),
                    Some("debug") | None => String::new(),
                    Some(other) => format!(" --profile {other}"),
                };
                return Err(BinError::Missing {
                    missing: p
                        .file_name()
                        .map(|n| n.to_string_lossy().into_owned())
                        .unwrap_or_default(),
                    dir: dir.display().to_string(),
                    profile,
                });
            }
        }
        Ok(Self { firmware, harness })
    }

    /// For end-to-end tests: `FAHEX_E2E_BIN_DIR`, else the test executable's profile directory
    /// (`target/<profile>/deps/test-… → target/<profile>/`).
    pub fn for_tests() -> Result<Self, BinError> {
        if let Some(d) = std::env::var_os(BIN_DIR_ENV) {
            return Self::in_dir(Path::new(&d));
        }
        let exe = std::env::current_exe().map_err(BinError::SelfPath)?;
        let mut dir = exe.parent().map(Path::to_path_buf).unwrap_or_default();
        if dir.file_name().is_some_and(|n| n == "deps") {
            dir.pop();
        }
        Self::in_dir(&dir)
    }

    /// For the launcher: `FAHEX_E2E_BIN_DIR`, else the launcher's own directory.
    pub fn next_to_self() -> Result<Self, BinError> {
        if let Some(d) = std::env::var_os(BIN_DIR_ENV) {
            return Self::in_dir(Path::new(&d));
        }
        Self::in_dir(&own_dir()?)
    }
}

/// The directory of the running executable.
pub fn own_dir() -> Result<PathBuf, BinError> {
    let exe = std::env::current_exe().map_err(BinError::SelfPath)?;
    Ok(exe.parent().map(Path::to_path_buf).unwrap_or_default())
}

/// How to build into the profile directory `dir` (`<target>/<profile>` or
/// `<target>/<triple>/<profile>`): the cargo arguments naming its profile, target directory
/// and target triple. `None` when `dir` is not inside a cargo target directory.
pub fn cargo_args_for(dir: &Path) -> Option<Vec<String>> {
    let profile = dir.file_name()?.to_str()?.to_string();
    let parent = dir.parent()?;
    let is_target_root = |p: &Path| p.join("CACHEDIR.TAG").is_file();
    let (target_dir, triple) = if is_target_root(parent) {
        (parent.to_path_buf(), None)
    } else {
        let grand = parent.parent()?;
        if !is_target_root(grand) {
            return None;
        }
        (
            grand.to_path_buf(),
            parent.file_name()?.to_str().map(str::to_string),
        )
    };
    let mut args = vec![
        "--profile".to_string(),
        if profile == "debug" {
            "dev".to_string()
        } else {
            profile
        },
        "--target-dir".to_string(),
        target_dir.display().to_string(),
    ];
    if let Some(t) = triple {
        args.push("--target".to_string());
        args.push(t);
    }
    Some(args)
}

/// When this program was started by cargo (`cargo run`), builds the firmware and harness
/// binaries into its own profile directory and returns true; returns false (and does nothing)
/// otherwise. Cargo's progress goes to this process's stderr.
pub fn build_siblings_under_cargo() -> Result<bool, BinError> {
    let Some(cargo) = std::env::var_os("CARGO") else {
        return Ok(false);
    };
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR")).join("../Cargo.toml");
    if !manifest.is_file() {
        return Ok(false);
    }
    let Some(args) = cargo_args_for(&own_dir()?) else {
        return Ok(false);
    };
    let status = Command::new(cargo)
        .arg("build")
        .arg("--manifest-path")
        .arg(&manifest)
        .args(&args)
        .args(["-p", "fahex-firmware", "-p", "fahex-sim", "--bins"])
        .status()
        .map_err(BinError::Cargo)?;
    if !status.success() {
        return Err(BinError::BuildFailed(status));
    }
    Ok(true)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn profile_directories_map_to_cargo_arguments() {
        let root = std::env::temp_dir().join(format!("fahex-e2e-bins-{}", std::process::id()));
        std::fs::create_dir_all(root.join("release")).unwrap();
        std::fs::create_dir_all(root.join("aarch64-unknown-linux-gnu/debug")).unwrap();
        std::fs::write(root.join("CACHEDIR.TAG"), "").unwrap();
        let r = cargo_args_for(&root.join("release")).unwrap();
        assert_eq!(r[..2], ["--profile", "release"]);
        assert_eq!(r[3], root.display().to_string());
        assert_eq!(r.len(), 4);
        let c = cargo_args_for(&root.join("aarch64-unknown-linux-gnu/debug")).unwrap();
        assert_eq!(c[..2], ["--profile", "dev"]);
        assert_eq!(c[4..], ["--target", "aarch64-unknown-linux-gnu"]);
        assert!(cargo_args_for(&std::env::temp_dir()).is_none());
        let e = Binaries::in_dir(&root.join("release"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("fahex-firmware") && e.contains("--release"),
            "{e}"
        );
        std::fs::remove_dir_all(&root).unwrap();
    }
}
