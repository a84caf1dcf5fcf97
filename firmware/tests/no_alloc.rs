//! The per-period control path does not touch the heap: a counting allocator records every
//! allocation made inside `FlightLoop::step` during an in-process SIL flight (NMPC nominal,
//! a solver failure with fallback, recovery, ground-station references and telemetry).

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

use common::{seed_scenario, Sil};
use fahex_firmware::config::FirmwareConfig;
use fahex_firmware::nmpc::build_controller;

struct Counting;

static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.with(|c| c.get()) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNTING.with(|c| c.get()) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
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
