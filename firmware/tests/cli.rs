//! The `fahex-firmware` binary: configuration errors exit with status 2 naming the file and
//! field before any link is opened; a short run over loopback UDP exits cleanly with a summary.

use std::process::Command;

/// The binary, run directly, or through qemu-user when this test itself runs under qemu (a
/// cross build: the host kernel cannot exec the target binary).
fn bin() -> Command {
    static WRAP: std::sync::OnceLock<Option<(String, String)>> = std::sync::OnceLock::new();
    let exe = env!("CARGO_BIN_EXE_fahex-firmware");
    let wrap = WRAP.get_or_init(|| {
        let direct = Command::new(exe).arg("--version").output();
        if matches!(&direct, Ok(o) if o.status.success()) {
            return None;
        }
        let (qemu, sysroot) = match std::env::consts::ARCH {
            "aarch64" => ("qemu-aarch64", "/usr/aarch64-linux-gnu"),
            "arm" => ("qemu-arm", "/usr/arm-linux-gnueabihf"),
            other => panic!("cannot run the {other} binary"),
        };
        Some((qemu.to_string(), sysroot.to_string()))
    });
    match wrap {
        None => Command::new(exe),
        Some((qemu, sysroot)) => {
            let mut c = Command::new(qemu);
            c.args(["-L", sysroot, exe]);
            c
        }
    }
}

fn temp(name: &str, text: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("fahex-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn config_errors_name_the_field_and_exit_2() {
    for (text, field) in [
        ("[controller]\nperiod_s = -1\n", "controller.period_s"),
        ("[vehicle]\nmass_kg = \"x\"\n", "vehicle.mass_kg"),
        (
            "[structure]\nclass = \"sctr\"\nbeta = 0.0\ngamma = 2.0\n",
            "structure.gamma",
        ),
        (
            "[security]\nsigning_key_file = \"missing.key\"\n",
            "security.signing_key_file",
        ),
    ] {
        let p = temp("bad.toml", text);
        let out = bin()
            .arg("--config")
            .arg(&p)
            .arg("--check-config")
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{text}: {err}");
        assert!(
            err.contains(field) && err.contains("bad.toml"),
            "{text}: {err}"
        );
    }
    let out = bin()
        .args(["--autopilot", "bogus:1", "--check-config"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("links.autopilot"));
}

#[test]
fn default_config_prints_and_checks() {
    let out = bin().arg("--print-default-config").output().unwrap();
    assert!(out.status.success());
    let p = temp("default.toml", &String::from_utf8(out.stdout).unwrap());
    let out = bin()
        .arg("--config")
        .arg(&p)
        .arg("--check-config")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let shipped = concat!(env!("CARGO_MANIFEST_DIR"), "/deploy/vehicle.toml");
    let text = std::fs::read_to_string(shipped)
        .unwrap()
        .replace("/etc/fahex/gcs.key", "gcs.key");
    let p = temp("vehicle.toml", &text);
    std::fs::write(p.with_file_name("gcs.key"), [7u8; 32]).unwrap();
    let out = bin()
        .arg("--config")
        .arg(&p)
        .arg("--check-config")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn short_run_over_loopback_exits_cleanly() {
    let port = || {
        std::net::UdpSocket::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port()
    };
    let log = std::env::temp_dir().join(format!("fahex-cli-{}.log", std::process::id()));
    let out = bin()
        .args(["--autopilot", &format!("udpout:127.0.0.1:{}", port())])
        .args(["--mocap", &format!("udpin:127.0.0.1:{}", port())])
        .args(["--gcs", &format!("udpout:127.0.0.1:{}", port())])
        .args(["--gcs", &format!("udpout:127.0.0.1:{}", port())])
        .arg("--log")
        .arg(&log)
        .args(["--duration-s", "1.0"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains("control periods"), "{err}");
    let rd = fahex_firmware::flightlog::LogReader::new(std::fs::File::open(&log).unwrap()).unwrap();
    assert_eq!(rd.header().horizon, 20);
}
