#!/usr/bin/env bash
# The core on an emulated Cortex-M7: builds the bare-metal program of mcu/ for
# thumbv7em-none-eabihf (double-precision FPU), runs it under qemu-system-arm on the
# mps2-an500 board with instruction counting (-icount shift=0: one nanosecond of virtual time
# per instruction), and compares its output with the same loop run on the host, value by value.
#
# Prints the comparison's summary on stderr and, as its last line on stdout, one JSON object
# with the keys cpu, board, periods, max_abs_diff_vs_host, instructions_per_period_mean,
# workspace_bytes, stack_bytes, flash_bytes (and more). Exits 1 when a check fails: fewer than
# 100 periods, a difference above 1e-9, workspace > 64 KiB, stack > 32 KiB, flash > 256 KiB.
#
# Usage: scripts/mcu-qemu.sh        (FAHEX_MCU_LOG=FILE keeps the board's output)
# Needs qemu-system-arm (Debian: qemu-system-arm) and the rustup target thumbv7em-none-eabihf.
set -euo pipefail

root="$(cd "$(dirname "$0")/.." && pwd)"
if ! command -v qemu-system-arm >/dev/null; then
    echo "error: qemu-system-arm not found (Debian: apt-get install qemu-system-arm)" >&2
    exit 2
fi
if ! rustup target list --installed 2>/dev/null | grep -qx thumbv7em-none-eabihf; then
    echo "error: the target thumbv7em-none-eabihf is not installed (rustup target add thumbv7em-none-eabihf)" >&2
    exit 2
fi
# A target folder of its own: the bare-metal build has its own flags (mcu/.cargo/config.toml),
# and this script may run while another cargo holds the workspace's folder.
target_dir="${FAHEX_MCU_TARGET_DIR:-$root/target/mcu}"
echo "building the bare-metal program (thumbv7em-none-eabihf, cortex-m7) and its host twin" >&2
(cd "$root/mcu" && CARGO_TARGET_DIR="$target_dir" cargo build --release --quiet \
    --target thumbv7em-none-eabihf --bin fahex-mcu)
(cd "$root" && CARGO_TARGET_DIR="$target_dir" cargo build --release --quiet -p fahex-mcu --bin fahex-mcu)
elf="$target_dir/thumbv7em-none-eabihf/release/fahex-mcu"
host="$target_dir/release/fahex-mcu"

log="${FAHEX_MCU_LOG:-}"
if [ -z "$log" ]; then
    work="$(mktemp -d)"
    trap 'rm -rf "$work"' EXIT
    log="$work/board.log"
fi
echo "running on qemu-system-arm -machine mps2-an500 -cpu cortex-m7" >&2
timeout 600 qemu-system-arm -machine mps2-an500 -cpu cortex-m7 -nographic -monitor none \
    -semihosting-config enable=on,target=native \
    -icount shift=0,align=off,sleep=off -kernel "$elf" >"$log"

status=0
"$host" --compare "$log" >&2 || status=$?
"$host" --compare "$log" --json || true
exit "$status"
