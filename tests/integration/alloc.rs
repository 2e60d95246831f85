//! The control path allocates nothing: a counting allocator (per thread, so that tests running
//! beside this one do not count) around steady-state steps of the closed loop.

#![allow(unsafe_code)]

use cfmmr_runtime::{ClosedLoop, Config};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

// SAFETY: every call is forwarded to the system allocator unchanged; the counter is a
// thread-local `Cell` with const initialisation, which never allocates.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations() -> u64 {
    ALLOCATIONS.with(Cell::get)
}

#[test]
fn closed_loop_steps_allocate_nothing() {
    for sets in [
        vec!["scenario.case=1".to_owned()],
        vec![
            "scenario.case=3".to_owned(),
            "robot.n_axles=4".to_owned(),
            "slip.enabled=true".to_owned(),
        ],
        // A start inside the circles: the supervisor plans and runs a manoeuvre.
        vec![
            "scenario.case=2".to_owned(),
            "scenario.start=[1.0, 0.85, 0.0]".to_owned(),
        ],
    ] {
        let config = match Config::load(&crate::scout(), &sets) {
            Ok(c) => c,
            Err(e) => panic!("{e}"),
        };
        let mut run = match ClosedLoop::new(&config) {
            Ok(r) => r,
            Err(e) => panic!("{e}"),
        };
        run.run(10);
        let before = allocations();
        run.run(20_000);
        let after = allocations();
        let report = run.report();
        assert_eq!(
            after - before,
            0,
            "{sets:?}: {} allocations in 20000 steps",
            after - before
        );
        assert!(report.summary.steps > 0);
        if sets.iter().any(|s| s.contains("start")) {
            assert!(report.manoeuvres >= 1, "{sets:?}: {report:?}");
        }
    }
}
