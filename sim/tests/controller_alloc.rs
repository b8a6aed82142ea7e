//! The control cycle does not allocate while a motion runs (counting global allocator).

use sim::controller::{robot_mode, ChainKinematics, Controller, ControllerConfig};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;
static ALLOCS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
}

#[global_allocator]
static A: Counting = Counting;

const URDF: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/robots/ur_description/ur5e.urdf"
);

#[test]
fn step_is_allocation_free_during_movej() {
    let cfg = ControllerConfig {
        start_mode: robot_mode::RUNNING,
        ..Default::default()
    };
    let kin = ChainKinematics::from_urdf_file(std::path::Path::new(URDF)).unwrap();
    let mut c = Controller::new(cfg, Box::new(kin), None);
    c.submit_script("def p():\n  movej([1, -1.2, 1.2, -1.5, -1.5, 0], a=2, v=1)\n  movel(p[-0.3, -0.3, 0.4, 0, 3.14, 0], a=1, v=0.25)\nend\n").unwrap();
    for _ in 0..5 {
        c.step();
    }
    let before = ALLOCS.load(Ordering::Relaxed);
    for _ in 0..200 {
        c.step();
    }
    let during_movej = ALLOCS.load(Ordering::Relaxed) - before;
    assert_eq!(during_movej, 0, "allocations in 200 movej cycles");
}
