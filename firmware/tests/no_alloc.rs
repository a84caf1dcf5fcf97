//! The per-period control path does not touch the heap: a counting allocator records every
//! allocation made inside `FlightLoop::step` during an in-process SIL flight (NMPC nominal,
//! a solver failure with fallback, recovery, ground-station references and telemetry).

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

use common::{gcs_command, seed_scenario, silent_sil, Sil};
use fahex_firmware::config::FirmwareConfig;
use fahex_firmware::nmpc::build_controller;

struct Counting;

static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    /// The same count for this thread alone (the tests run in parallel).
    static THREAD_ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

fn count_one() {
    ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
    THREAD_ALLOCATIONS.with(|n| n.set(n.get() + 1));
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.with(|c| c.get()) {
            count_one();
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNTING.with(|c| c.get()) {
            count_one();
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn flight_loop_step_does_not_allocate() {
    // The counter sees allocations when enabled.
    COUNTING.with(|c| c.set(true));
    let v: Vec<u8> = Vec::with_capacity(64);
    std::hint::black_box(&v);
    COUNTING.with(|c| c.set(false));
    assert!(ALLOCATIONS.swap(0, Ordering::Relaxed) > 0);

    let cfg = FirmwareConfig::default();
    let controller = build_controller(&cfg).unwrap();
    let mut sil = Sil::new(seed_scenario(), cfg, controller);
    sil.count_step_allocations = Some(Box::new(|on| COUNTING.with(|c| c.set(on))));
    sil.run_for(20.0);
    let n = ALLOCATIONS.load(Ordering::Relaxed);
    assert!(sil.fl.counters().control_periods > 300);
    assert_eq!(n, 0, "allocations inside FlightLoop::step");
}

/// A configured trajectory (the NMPC's tracking solve, the trajectory's sampling over the
/// horizon, its start and end events) allocates nothing inside the step.
#[test]
fn tracking_a_trajectory_does_not_allocate() {
    let mut cfg = FirmwareConfig::default();
    cfg.reference.trajectory = (0..=60)
        .map(|i| {
            let t = i as f64 * 0.1;
            let s = (std::f64::consts::PI * t / 6.0).sin().powi(2);
            fahex_core::config::WaypointFile {
                t_s: 8.0 + t,
                position_m: [0.3 * s, -0.2 * s, 0.8],
                rpy_rad: [0.0, 0.08 * s, 0.2 * s],
            }
        })
        .collect();
    let controller = build_controller(&cfg).unwrap();
    let mut sil = Sil::new(seed_scenario(), cfg, controller);
    // The operator only arms (a ground-station reference would end the trajectory).
    sil.sim.operator.config.reference.clear();
    sil.count_step_allocations = Some(Box::new(|on| COUNTING.with(|c| c.set(on))));
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    sil.run_for(18.0);
    let n = ALLOCATIONS.load(Ordering::Relaxed) - before;
    assert!(
        sil.texts.iter().any(|(_, t)| t == "trajectory done"),
        "{:?}",
        sil.texts
    );
    assert_eq!(n, 0, "allocations inside FlightLoop::step while tracking");
}

/// A ground station's whole flight (requests, intervals, arm, take-off with its formatted
/// STATUSTEXT, reposition, a refused reposition, landing, touchdown and disarm) allocates
/// nothing inside the step either.
#[test]
fn ground_station_commands_do_not_allocate() {
    use mavlink::dialects::common::MavCmd;
    let nan = f32::NAN;
    let mut sil = silent_sil();
    sil.count_step_allocations = Some(Box::new(|on| COUNTING.with(|c| c.set(on))));
    sil.run_for(1.0);
    sil.send_gcs(gcs_command(
        MavCmd::MAV_CMD_REQUEST_MESSAGE,
        [148.0, 0., 0., 0., 0., 0., 0.],
    ));
    sil.send_gcs(gcs_command(
        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        [245.0, 50_000.0, 0., 0., 0., 0., 0.],
    ));
    sil.send_gcs(gcs_command(MavCmd::MAV_CMD_NAV_TAKEOFF, [nan; 7]));
    sil.send_gcs(gcs_command(
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        [1.0, 0., 0., 0., 0., 0., 0.],
    ));
    sil.run_for(1.0);
    sil.send_gcs(gcs_command(
        MavCmd::MAV_CMD_NAV_TAKEOFF,
        [0., 0., 0., nan, nan, nan, 1.1],
    ));
    sil.run_for(5.0);
    sil.send_gcs(gcs_command(
        MavCmd::MAV_CMD_DO_REPOSITION,
        [-1.0, 0., 0., 0.5, 47.397742, 8.545594, 489.0],
    ));
    sil.send_gcs(gcs_command(
        MavCmd::MAV_CMD_DO_REPOSITION,
        [-1.0, 0., 0., nan, nan, nan, 600.0],
    ));
    sil.run_for(4.0);
    sil.send_gcs(gcs_command(MavCmd::MAV_CMD_NAV_LAND, [nan; 7]));
    sil.run_for(8.0);
    let n = THREAD_ALLOCATIONS.with(|n| n.get());
    assert!(!sil.samples.last().unwrap().armed, "landed and disarmed");
    assert!(sil.texts.iter().any(|(_, t)| t == "takeoff to 1.10 m"));
    assert!(sil.texts.iter().any(|(_, t)| t == "landed: disarming"));
    assert_eq!(n, 0, "allocations inside FlightLoop::step");
}
