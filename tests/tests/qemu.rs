//! The one-step flight with the firmware's aarch64 build run under qemu-aarch64 (the harness
//! stays native), as the companion computer's binary would fly.
//!
//! The aarch64 binary is built outside the test run (cargo holds the build directory while
//! tests run): `scripts/e2e-qemu.sh` builds it and runs this test with
//! `FAHEX_E2E_QEMU_FIRMWARE` pointing at it. Without that variable the test is skipped, unless
//! `FAHEX_REQUIRE_QEMU_FLIGHT` is set. `FAHEX_E2E_QEMU_RUNNER` overrides the runner
//! (default `qemu-aarch64 -L /usr/aarch64-linux-gnu`).

mod common;

use std::path::PathBuf;

use common::{exclusive, one_y_step_flight};

#[test]
fn the_aarch64_firmware_under_qemu_flies_the_one_step_flight() {
    let Some(fw) = std::env::var_os("FAHEX_E2E_QEMU_FIRMWARE") else {
        assert!(
            std::env::var_os("FAHEX_REQUIRE_QEMU_FLIGHT").is_none(),
            "FAHEX_REQUIRE_QEMU_FLIGHT is set but FAHEX_E2E_QEMU_FIRMWARE does not name the aarch64 firmware"
        );
        eprintln!("skipped: set FAHEX_E2E_QEMU_FIRMWARE (scripts/e2e-qemu.sh does)");
        return;
    };
    let fw = PathBuf::from(fw);
    assert!(fw.is_file(), "{} does not exist", fw.display());
    let runner: Vec<String> = std::env::var("FAHEX_E2E_QEMU_RUNNER")
        .unwrap_or_else(|_| "qemu-aarch64 -L /usr/aarch64-linux-gnu".into())
        .split_whitespace()
        .map(str::to_string)
        .collect();
    let _one = exclusive();
    let o = one_y_step_flight("qemu_one_y_step", Some(fw), runner);
    assert!(
        o.firmware_program.starts_with("qemu-aarch64"),
        "{}",
        o.firmware_program
    );
    // The solver ran under emulation (its timing is reported, not asserted).
    let f = o.firmware.expect("firmware log");
    assert!(f.solve_ms.is_some_and(|s| s.count > 100), "{f:?}");
}
