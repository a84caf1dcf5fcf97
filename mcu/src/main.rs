//! `fahex-mcu`: on `thumbv7em-none-eabihf` (a Cortex-M7; QEMU's `mps2-an500` in the tests) the
//! bare-metal program: it paints its stack, runs the 5B closed loop of `fahex_mcu` for
//! [`fahex_mcu::PERIODS`] periods with the workspace in a static, times each period with SysTick
//! and prints, over semihosting, every period's record and its memory figures.
//!
//! On the host the same loop is the reference: `fahex-mcu` prints the host's records, and
//! `fahex-mcu --compare BOARD.log` compares a board's output with them value by value, checks
//! the memory budgets and prints a summary (`--json`: one JSON object).

#![cfg_attr(target_os = "none", no_std)]
#![cfg_attr(target_os = "none", no_main)]

#[cfg(target_os = "none")]
mod board;

#[cfg(not(target_os = "none"))]
mod host;

#[cfg(not(target_os = "none"))]
fn main() -> std::process::ExitCode {
    host::main()
}
