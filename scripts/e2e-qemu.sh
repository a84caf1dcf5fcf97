#!/usr/bin/env bash
# The end-to-end flight with the firmware's aarch64 build under qemu-aarch64 (the harness runs
# natively): builds the cross binary, then runs the qemu test of fahex-e2e, required to run.
# Needs gcc-aarch64-linux-gnu and qemu-user (the CI installs both).
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --target aarch64-unknown-linux-gnu -p fahex-firmware --bins
# The native harness of the test profile (a no-op after `cargo test --workspace`).
cargo build --profile test -p fahex-sim --bins
export FAHEX_E2E_QEMU_FIRMWARE="$PWD/target/aarch64-unknown-linux-gnu/release/fahex-firmware"
export FAHEX_REQUIRE_QEMU_FLIGHT=1
cargo test -p fahex-e2e --test qemu -- --nocapture
