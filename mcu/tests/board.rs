//! The program on an emulated Cortex-M7: `scripts/mcu-qemu.sh` builds it for
//! thumbv7em-none-eabihf, runs it under qemu-system-arm (mps2-an500) and compares it with the
//! host. Skipped when qemu-system-arm or the target is missing, unless FAHEX_REQUIRE_QEMU_SYSTEM
//! is set (CI sets it), in which case that is a failure.

use std::path::Path;
use std::process::Command;

fn available() -> bool {
    let qemu = Command::new("qemu-system-arm")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    let target = Command::new("rustup")
        .args(["target", "list", "--installed"])
        .output()
        .is_ok_and(|o| String::from_utf8_lossy(&o.stdout).contains("thumbv7em-none-eabihf"));
    qemu && target
}

#[test]
fn the_cortex_m7_run_matches_the_host_within_its_budgets() {
    if !available() {
        assert!(
            std::env::var_os("FAHEX_REQUIRE_QEMU_SYSTEM").is_none(),
            "qemu-system-arm or the thumbv7em-none-eabihf target is missing"
        );
        eprintln!("skipped: qemu-system-arm or the thumbv7em-none-eabihf target is missing");
        return;
    }
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let out = Command::new(root.join("scripts/mcu-qemu.sh"))
        .current_dir(&root)
        .output()
        .expect("scripts/mcu-qemu.sh runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    let stdout = String::from_utf8_lossy(&out.stdout);
    eprintln!("{stderr}");
    let last = stdout.lines().last().unwrap_or_default();
    let v: serde_json::Value = serde_json::from_str(last).expect("a JSON summary last");
    assert!(out.status.success(), "{last}");
    assert_eq!(v["cpu"], "cortex-m7");
    assert_eq!(v["board"], "mps2-an500");
    assert!(v["periods"].as_u64().unwrap() >= 100, "{last}");
    assert!(
        v["max_abs_diff_vs_host"].as_f64().unwrap() <= 1e-9,
        "{last}"
    );
    assert!(
        v["workspace_bytes"].as_u64().unwrap() <= 64 * 1024,
        "{last}"
    );
    assert!(v["stack_bytes"].as_u64().unwrap() <= 32 * 1024, "{last}");
    assert!(v["flash_bytes"].as_u64().unwrap() <= 256 * 1024, "{last}");
    // The SysTick calibration under -icount: a whole number of instructions per tick.
    let per_tick = v["instructions_per_tick"].as_f64().unwrap();
    assert!((per_tick - per_tick.round()).abs() < 0.01, "{per_tick}");
    assert!(v["instructions_per_period_mean"].as_f64().unwrap() > 0.0);
}
